#!/usr/bin/env bash
# Can a real LeRobot installation open what `icivla data generate` writes?
#
# Builds a throwaway venv with lerobot (dataset code unmodified), loads every partition of a generated dataset with
# `LeRobotDataset(repo_id, root=...)` offline, reads the first and last frame of every episode (video decoded by
# LeRobot's default decoder, torchcodec) and compares them with our own reader. Writes results/lerobot_compat.json.
# Not part of the test suite: it downloads ~3 GB the first time.
#
# Why this venv looks the way it does:
#  - lerobot 0.4.4 pins torch<2.11 (and av<16, torchvision<0.26, torchcodec<0.11); we install it with --no-deps next to
#    torch 2.13 and the few pure-Python packages its dataset module imports, and it runs.
#  - The PyPI wheels of torchvision and torchcodec are CUDA builds (they link libc10_cuda.so); the CPU torch wheel of
#    this machine cannot load them, so the venv takes torch 2.13.0 from PyPI (the CUDA build, ~3 GB). No GPU is needed.
#  - torchvision 0.28 no longer has io.VideoReader, so LeRobot's "pyav" video backend cannot run; its default
#    "torchcodec" backend does, with Debian's FFmpeg 5 libraries (libavcodec59 ...).
#
# Usage: bash scripts/check_lerobot_compat.sh [GENERATED_DIR]    (default: generate a tiny dataset into a temp dir)
# Env:   LEROBOT_VENV (default /tmp/icivla-lerobot-venv), LEROBOT_VERSION (default 0.4.4), PYTHON (project python)
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-python3}
VENV=${LEROBOT_VENV:-/tmp/icivla-lerobot-venv}
LEROBOT_VERSION=${LEROBOT_VERSION:-0.4.4}
WORK=$(mktemp -d /tmp/icivla-lerobot-check.XXXXXX)
trap 'rm -rf "$WORK"' EXIT

# 1. FFmpeg shared libraries for torchcodec (Debian 12: FFmpeg 5.1).
if ! ldconfig -p | grep -q 'libavcodec.so.59'; then
  apt-get install -y -q libavcodec59 libavformat59 libavdevice59 libavfilter8 libswscale6 libswresample4 >/dev/null
fi

# 2. The venv. PIP_CONFIG_FILE=/dev/null and no find-links: take torch from PyPI, not this machine's CPU wheel.
if [ ! -x "$VENV/bin/python" ] || ! "$VENV/bin/python" -c "import lerobot, torchcodec" 2>/dev/null; then
  python3 -m venv "$VENV"
  PIPV=(env -u PIP_FIND_LINKS PIP_CONFIG_FILE=/dev/null "$VENV/bin/pip" install -q --progress-bar off)
  "${PIPV[@]}" "torch==2.13.0"
  "${PIPV[@]}" --no-deps "lerobot==$LEROBOT_VERSION" "torchvision==0.28.0" "torchcodec==1.0.0" \
    "accelerate>=1.10,<2" psutil safetensors pyyaml
  "${PIPV[@]}" "datasets>=4,<5" "huggingface-hub>=0.34.2,<0.36" av "draccus==0.10.0" jsonlines termcolor \
    "deepdiff<9" "packaging<26" pillow einops gymnasium
fi

# 3. A generated dataset, and reference frames from our own reader.
SRC=${1:-}
if [ -z "$SRC" ]; then
  SRC="$WORK/gen"
  "$PY" -m app.cli data generate --config tiny --out "$SRC" --workers 2 --json >/dev/null
fi
"$PY" - "$SRC" "$WORK/ref.npz" <<'EOF'
import sys
import numpy as np
from backend.library.generate import read_manifest
from backend.library.lerobot import iter_episodes, read_info

src, out = sys.argv[1], sys.argv[2]
ref = {}
for part, p in read_manifest(src)["partitions"].items():
    if not p["dataset"]:
        continue
    root = f"{src}/{p['dataset']}"
    for ep_index, ep in enumerate(iter_episodes(root)):
        for which, t in (("first", 0), ("last", ep.length - 1)):
            k = f"{part}/{ep_index}/{which}"
            ref[k + "/t"] = np.array(t)
            ref[k + "/state"], ref[k + "/action"] = ep.proprio[t], ep.actions[t]
            for cam, frames in ep.images.items():
                ref[f"{k}/img/observation.images.{cam}"] = frames[t]
    ref[f"{part}/total_frames"] = np.array(read_info(root)["total_frames"])
np.savez(out, **ref)
EOF

# 4. Open every partition with LeRobot and compare.
status=0
"$VENV/bin/python" - "$SRC" "$WORK/ref.npz" "$WORK/outcome.json" <<'EOF' || status=$?
import json, os, sys, traceback
os.environ["HF_HUB_OFFLINE"] = "1"
os.environ["HF_DATASETS_OFFLINE"] = "1"
import numpy as np

src, ref_path, out = sys.argv[1:]
ref = np.load(ref_path)
outcome = {"ok": False, "partitions": {}}
try:
    import lerobot, torch, torchcodec, torchvision
    from importlib.metadata import version
    from lerobot.datasets.lerobot_dataset import LeRobotDataset
    outcome["versions"] = {k: version(k) for k in ("lerobot", "torch", "torchvision", "torchcodec", "datasets", "av")}
    manifest = json.load(open(f"{src}/manifest.json"))
    for part, p in manifest["partitions"].items():
        if not p["dataset"]:
            continue
        ds = LeRobotDataset(f"icivla/{part}", root=f"{src}/{p['dataset']}")
        r = {"episodes": ds.num_episodes, "frames": ds.num_frames, "fps": ds.fps, "video_backend": ds.video_backend,
             "tasks": list(ds.meta.tasks.index), "image_abs_diff_vs_our_reader": {"max": 0.0, "mean": 0.0}}
        diffs = []
        assert ds.num_frames == int(ref[f"{part}/total_frames"]) == len(ds)
        assert ds.meta.stats is not None and "action" in ds.meta.stats
        for e in range(ds.num_episodes):
            ep = ds.meta.episodes[e]
            for which in ("first", "last"):
                k = f"{part}/{e}/{which}"
                item = ds[ep["dataset_from_index"] + int(ref[k + "/t"])]
                assert int(item["episode_index"]) == e and int(item["frame_index"]) == int(ref[k + "/t"])
                assert np.array_equal(item["observation.state"].numpy(), ref[k + "/state"])
                assert np.array_equal(item["action"].numpy(), ref[k + "/action"])
                assert item["task"] == ep["tasks"][0] and isinstance(item.get("subtask"), str)
                for key in ds.meta.video_keys:
                    got = (item[key].permute(1, 2, 0).numpy() * 255).round()
                    assert got.shape == ref[f"{k}/img/{key}"].shape
                    diffs.append(np.abs(got - ref[f"{k}/img/{key}"].astype(np.float64)))
        # an action chunk across the episode end: LeRobot pads with is_pad
        chunk = LeRobotDataset(f"icivla/{part}", root=f"{src}/{p['dataset']}",
                               delta_timestamps={"action": [i / ds.fps for i in range(10)]})
        last = chunk[ds.meta.episodes[0]["dataset_to_index"] - 1]
        r["action_chunk_shape"] = list(last["action"].shape)
        r["action_chunk_pads_past_episode_end"] = bool(last["action_is_pad"][1:].all())
        r["image_abs_diff_vs_our_reader"] = {"max": float(max(d.max() for d in diffs)),
                                             "mean": float(np.mean([d.mean() for d in diffs]))}
        # the same frame decoded by two FFmpeg builds differs by at most rounding in the YUV->RGB conversion; a
        # wrong frame (off by one in time) differs by far more
        assert r["image_abs_diff_vs_our_reader"]["mean"] <= 1.0, "LeRobot decoded other frames than our reader"
        outcome["partitions"][part] = r
    outcome["ok"] = True
except Exception as e:
    outcome["error"] = f"{type(e).__name__}: {e}"
    outcome["traceback"] = traceback.format_exc()[-3000:]
json.dump(outcome, open(out, "w"), indent=2)
print(json.dumps({k: v for k, v in outcome.items() if k != "traceback"}, indent=2))
sys.exit(0 if outcome["ok"] else 1)
EOF

# 5. Record the outcome with provenance.
"$PY" - "$WORK/outcome.json" "$SRC" "${1:-}" <<'EOF'
import json, sys
from app.commands.provenance import write_result
outcome = json.load(open(sys.argv[1]))
sys.argv = ["bash", "scripts/check_lerobot_compat.sh"] + [a for a in sys.argv[3:] if a]  # the command, for provenance
from backend.library.generate import read_manifest
outcome["dataset"] = {"config": read_manifest(sys.argv[2])["config"]["name"],
                      "path": sys.argv[2] if "/icivla-lerobot-check." not in sys.argv[2] else "(a temp dir)"}
outcome["how"] = ("LeRobotDataset(repo_id, root=<partition dir>) offline from a throwaway venv; first and last frame "
                  "of every episode read through LeRobot (video via torchcodec) and compared with "
                  "backend.library.lerobot.read_episode; an action chunk via delta_timestamps")
write_result("results/lerobot_compat.json", outcome)
print("wrote results/lerobot_compat.json")
EOF
exit $status
