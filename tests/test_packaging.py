"""A non-editable install works: the wheel built from the tree carries the data files (the landing page and its
styles in ``frontend_assets/``, the shipped statistics in ``backend/library/defaults/``), and, installed into a fresh
venv and imported from another directory, the app serves the landing page and a fresh data dir gets the default
statistics. The venv sees the system's site-packages (the dependencies are not downloaded again) and the test checks
that the installed copy, not the source tree, is what gets imported."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import textwrap
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
DATA_FILES = ("frontend_assets/index.html", "frontend_assets/style.css", "backend/library/defaults/norm_stats.json",
              "backend/library/defaults/workspace.json")
SKIP = shutil.ignore_patterns(".git", "data", "results", "tests", "build", "*.egg-info", "__pycache__", ".pytest_cache",
                              ".venv")


def run(cmd, cwd, env=None, timeout=120) -> str:
    r = subprocess.run(cmd, cwd=cwd, env=env, capture_output=True, text=True, timeout=timeout)
    assert r.returncode == 0, f"{cmd} failed ({r.returncode}):\n{r.stdout[-3000:]}\n{r.stderr[-3000:]}"
    return r.stdout


@pytest.fixture(scope="module")
def wheel(tmp_path_factory) -> Path:
    """The wheel of a copy of the tree (building in place would leave build/ and egg-info in the checkout)."""
    src = tmp_path_factory.mktemp("src") / "icivla"
    shutil.copytree(ROOT, src, ignore=SKIP)
    out = tmp_path_factory.mktemp("wheel")
    run([sys.executable, "-m", "pip", "wheel", ".", "--no-deps", "--no-build-isolation", "-q", "-w", str(out)], src)
    [whl] = out.glob("icivla-*.whl")
    return whl


def test_the_wheel_carries_the_data_files(wheel):
    names = set(zipfile.ZipFile(wheel).namelist())
    missing = [f for f in DATA_FILES if f not in names]
    assert not missing, f"the wheel lacks {missing}"
    assert "backend/api/app.py" in names and "backend/runtime/worker.py" in names


def test_an_installed_workbench_serves_its_page_and_finds_its_statistics(wheel, tmp_path):
    venv = tmp_path / "venv"
    run([sys.executable, "-m", "venv", "--system-site-packages", str(venv)], tmp_path)
    py = venv / "bin" / "python"
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "PYTHONHOME")}
    run([str(py), "-m", "pip", "install", "--no-deps", "--no-index", "-q", str(wheel)], tmp_path, env)
    elsewhere = tmp_path / "cwd"
    elsewhere.mkdir()
    check = textwrap.dedent(f"""
        import sys
        from pathlib import Path
        from fastapi.testclient import TestClient
        import backend
        from backend.api.app import assets_dir, create_app
        from backend.library.build import DEFAULTS_DIR, ensure_stats

        venv = Path({str(venv)!r}).resolve()
        for p in (Path(backend.__file__), assets_dir(), DEFAULTS_DIR):
            assert venv in p.resolve().parents, f"{{p}} is not the installed copy"
        client = TestClient(create_app(viser_url="http://127.0.0.1:1/", data_dir="data"),
                            base_url="http://127.0.0.1")
        page = client.get("/")
        assert page.status_code == 200 and 'href="http://127.0.0.1:1/"' in page.text, page.text[:300]
        assert client.get("/static/style.css").status_code == 200
        assert ensure_stats("data") and sorted(p.name for p in Path("data/library").iterdir()) == [
            "norm_stats.json", "workspace.json"]
        print("ok")
    """)
    assert run([str(py), "-c", check], elsewhere, env).strip().endswith("ok")
    assert (venv / "bin" / "icivla").is_file()
    assert "serve" in run([str(venv / "bin" / "icivla"), "--help"], elsewhere, env)
