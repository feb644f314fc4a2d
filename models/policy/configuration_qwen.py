"""``QwenBackendConfig``: where and how the Qwen3-VL backend of the text-action policy loads and runs.

    backend = QwenBackendConfig(path="/models/Qwen3-VL-4B-Instruct", dtype="bfloat16", device="cuda")
    policy = QwenTextActionPolicy.from_base(backend, PolicyConfig(), stats, instructions)   # start fine-tuning
    policy = QwenTextActionPolicy.from_checkpoint(QwenBackendConfig(path="runs/qwen/checkpoint"))  # a saved policy

The prompt, codec, cameras, image sizes and masking settings stay in ``PolicyConfig`` (shared with the small
backend); this config only says which weights, in what precision, on which device. No torch or transformers here.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

DTYPES = ("float32", "bfloat16", "float16")
ATTENTION = ("sdpa", "eager", "flash_attention_2")


@dataclass
class QwenBackendConfig:
    """Args:
    path: a local directory, never a hub id (nothing is downloaded: ``local_files_only``). Either a checkpoint this
        backend saved (Hugging Face files + ``icivla_policy.json``) for ``from_checkpoint``, or a base Qwen3-VL
        checkpoint (``config.json``, ``*.safetensors``, tokenizer files) for ``from_base``. None for a model built
        in memory (tests, ``QwenTextActionPolicy.create``).
    dtype: parameter dtype. "float32" on CPU (tests: exact save/load comparisons); "bfloat16" on a GPU (a 4B model
        is ~8 GB of weights in bf16). The loss and the decoding probabilities are always computed in float32.
    device: torch device string ("cpu", "cuda", "cuda:1").
    attn_implementation: the transformers attention kernel; "flash_attention_2" needs the flash-attn package.
    verify_weights: hash the safetensors files against ``icivla_policy.json`` before loading a saved checkpoint,
        so a corrupt file is named instead of loading garbage (SHA-256 reads ~0.5-1 GB/s: ~10-20 s for a 4B model).
    threads: torch intra-op threads on CPU (None: leave torch's setting; NOTES: under load 2 threads slow 3-10x).
    """

    path: str | None = None
    dtype: str = "float32"
    device: str = "cpu"
    attn_implementation: str = "sdpa"
    verify_weights: bool = True
    threads: int | None = None

    def __post_init__(self):
        if self.path is not None:
            self.path = str(self.path)
            if "://" in self.path:
                raise ValueError(f"path must be a local directory, got a URL {self.path!r}")
        if self.dtype not in DTYPES:
            raise ValueError(f"dtype must be one of {DTYPES}, got {self.dtype!r}")
        if self.attn_implementation not in ATTENTION:
            raise ValueError(f"attn_implementation must be one of {ATTENTION}, got {self.attn_implementation!r}")
        if not (self.device == "cpu" or self.device == "mps" or self.device.startswith("cuda")):
            raise ValueError(f"device must be 'cpu', 'mps' or 'cuda[:N]', got {self.device!r}")
        if self.device == "cpu" and self.attn_implementation == "flash_attention_2":
            raise ValueError("flash_attention_2 needs a CUDA device")
        if self.threads is not None and self.threads < 1:
            raise ValueError(f"threads must be >= 1, got {self.threads}")

    def to_dict(self) -> dict:
        return asdict(self)


__all__ = ["ATTENTION", "DTYPES", "QwenBackendConfig"]
