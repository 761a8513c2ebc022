"""Finding, checking and safely loading the open-set models' checkpoints.

Checkpoints are transformers directories (config.json + model.safetensors), given as a
local path or as a hub repo id that must already be in the local Hugging Face cache:
nothing is ever downloaded at run time. Only safetensors weights are loaded, so no
pickle is ever executed; a directory that holds only pytorch_model.bin is refused
with the command that converts it (`python -m fan_core.perception.checkpoints convert
DIR`, which reads the pickle with torch.load(weights_only=True): tensors only, no code).

Every problem surfaces as a `BackendError` (a `CheckpointError` for the checkpoint
itself) whose message names the input, the problem and the fix, so a CLI can print
it without a traceback.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import re
import sys
import warnings
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np
import torch

from fan_core.perception.errors import BackendError, CheckpointError

DTypeName = Literal["float32", "float16", "bfloat16"]
Accelerate = Literal["none", "trace", "compile"]

SAFETENSORS = "model.safetensors"
SAFETENSORS_INDEX = "model.safetensors.index.json"
PICKLE_WEIGHTS = ("pytorch_model.bin", "pytorch_model.bin.index.json")
_REPO_ID = re.compile(r"^[A-Za-z0-9][\w.-]*/[\w.-]+$")
_DTYPES = {"float32": torch.float32, "float16": torch.float16, "bfloat16": torch.bfloat16}
# The image normalisation of ImageNet-trained towers (DINO, SAM), when a checkpoint's
# preprocessor_config.json does not give its own.
IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)


@dataclass(frozen=True)
class Runtime:
    """Where and how a model runs: device, precision and graph optimisation."""

    device: str = "cpu"
    dtype: DTypeName = "float32"
    accelerate: Accelerate = "none"

    def torch_device(self) -> torch.device:
        return resolve_device(self.device)

    def torch_dtype(self) -> torch.dtype:
        if self.dtype not in _DTYPES:
            raise BackendError(
                f"dtype {self.dtype!r} is not supported; use one of {sorted(_DTYPES)}"
            )
        return _DTYPES[self.dtype]


def resolve_device(device: str) -> torch.device:
    """'cpu', 'cuda' or 'cuda:N' -> torch.device; cuda without a GPU is an error, not a
    silent fall-back, so a benchmark never reports CPU speed as GPU speed."""
    try:
        dev = torch.device(device)
    except RuntimeError as exc:
        raise BackendError(f"device {device!r} is not a torch device; use 'cpu' or 'cuda'") from exc
    if dev.type == "cuda":
        if not torch.cuda.is_available():
            raise BackendError(
                f"device {device!r} was asked for but this torch ({torch.__version__}) sees no "
                "CUDA GPU; set device = \"cpu\" (or --device cpu), or install a CUDA build of torch"
            )
        if dev.index is not None and dev.index >= torch.cuda.device_count():
            raise BackendError(
                f"device {device!r}: only {torch.cuda.device_count()} CUDA device(s) visible"
            )
    elif dev.type != "cpu":
        raise BackendError(f"device {device!r} is not supported; use 'cpu' or 'cuda'")
    return dev


def resolve_checkpoint(
    checkpoint: str | Path | None, default_repo: str, what: str, cache_dir: Path | None = None
) -> Path:
    """A checkpoint directory from a local path, or a repo id found in the local HF cache.

    `checkpoint` None means `default_repo` (the public checkpoint named in
    docs/backends.md). The cache is only read (local_files_only), never fetched from.
    """
    given = default_repo if checkpoint is None else str(checkpoint)
    path = Path(given).expanduser()
    if path.is_dir():
        return path
    if path.exists():
        raise CheckpointError(
            f"{what} checkpoint {given!r} is a file; give the directory that holds "
            f"config.json and {SAFETENSORS}"
        )
    if not _REPO_ID.match(given):
        raise CheckpointError(
            f"{what} checkpoint directory {given!r} does not exist; give a directory with "
            f"config.json and {SAFETENSORS}, or a hub repo id (e.g. {default_repo!r}) that is "
            "in the local Hugging Face cache (see docs/backends.md)"
        )
    return _from_hf_cache(given, what, cache_dir)


def _from_hf_cache(repo_id: str, what: str, cache_dir: Path | None) -> Path:
    from huggingface_hub import snapshot_download
    from huggingface_hub.errors import LocalEntryNotFoundError

    try:
        return Path(snapshot_download(repo_id, cache_dir=cache_dir, local_files_only=True))
    except (LocalEntryNotFoundError, FileNotFoundError, OSError, ValueError) as exc:
        where = cache_dir if cache_dir is not None else "the Hugging Face cache (HF_HUB_CACHE)"
        raise CheckpointError(
            f"{what} checkpoint {repo_id!r} is neither a local directory nor in {where}; "
            "fan never downloads at run time: download it once on a connected machine "
            f"(`hf download {repo_id}`) or give a local directory with config.json and "
            f"{SAFETENSORS} (see docs/backends.md)"
        ) from exc


def check_checkpoint(path: Path, model_types: tuple[str, ...], what: str) -> dict[str, Any]:
    """Check a checkpoint directory before loading it; returns its parsed config.json.

    Fails on: no config.json, unreadable JSON, a model_type other than `model_types`,
    pickle-only weights (refused: they could execute code), no weights, or a
    safetensors file whose header does not cover the file (truncated / corrupt).
    """
    config = _read_config(path, what)
    model_type = config.get("model_type")
    if model_type not in model_types:
        raise CheckpointError(
            f"{what} checkpoint {str(path)!r} holds a {model_type!r} model; expected "
            f"model_type {' or '.join(repr(t) for t in model_types)} (see docs/backends.md)"
        )
    for weights in _weight_files(path, what):
        _check_safetensors(weights, what)
    return config


def _read_config(path: Path, what: str) -> dict[str, Any]:
    cfg = path / "config.json"
    if not cfg.is_file():
        raise CheckpointError(
            f"{what} checkpoint {str(path)!r} has no config.json; expected a transformers "
            f"directory with config.json and {SAFETENSORS} (save_pretrained's layout)"
        )
    try:
        config = json.loads(cfg.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise CheckpointError(
            f"{what} checkpoint config {str(cfg)!r} is not valid JSON ({exc}); "
            "re-download or re-save the checkpoint"
        ) from exc
    if not isinstance(config, dict):
        raise CheckpointError(f"{what} checkpoint config {str(cfg)!r} is not a JSON object")
    return config


def _weight_files(path: Path, what: str) -> list[Path]:
    single = path / SAFETENSORS
    if single.is_file():
        return [single]
    index = path / SAFETENSORS_INDEX
    if index.is_file():
        try:
            shards = sorted(set(json.loads(index.read_text())["weight_map"].values()))
        except (OSError, ValueError, KeyError, AttributeError) as exc:
            raise CheckpointError(
                f"{what} checkpoint index {str(index)!r} is unreadable ({exc}); re-download it"
            ) from exc
        missing = [s for s in shards if not (path / s).is_file()]
        if missing:
            raise CheckpointError(
                f"{what} checkpoint {str(path)!r} lacks shard(s) {missing} listed in "
                f"{SAFETENSORS_INDEX}; re-download the checkpoint"
            )
        return [path / s for s in shards]
    if any((path / p).is_file() for p in PICKLE_WEIGHTS):
        raise CheckpointError(
            f"{what} checkpoint {str(path)!r} holds only pickle weights (pytorch_model.bin), "
            "which fan refuses to load because unpickling can run code; convert them once with "
            f"`python -m fan_core.perception.checkpoints convert {path}` (reads tensors only, "
            f"torch.load(weights_only=True), and writes {SAFETENSORS})"
        )
    raise CheckpointError(
        f"{what} checkpoint {str(path)!r} has no {SAFETENSORS}; expected config.json and "
        f"{SAFETENSORS} (save_pretrained's layout, see docs/backends.md)"
    )


def _check_safetensors(weights: Path, what: str) -> None:
    from safetensors import SafetensorError, safe_open

    try:
        with safe_open(str(weights), framework="pt") as f:
            if not list(f.keys()):
                raise CheckpointError(f"{what} weights {str(weights)!r} hold no tensors")
    except SafetensorError as exc:
        raise CheckpointError(
            f"{what} weights {str(weights)!r} are corrupt or truncated ({exc}); "
            "re-download the checkpoint"
        ) from exc


def read_preprocessor(path: Path) -> dict[str, Any]:
    """preprocessor_config.json of a checkpoint, or {} when it has none."""
    pre = path / "preprocessor_config.json"
    if not pre.is_file():
        return {}
    try:
        data = json.loads(pre.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise CheckpointError(f"{str(pre)!r} is not valid JSON ({exc}); re-download it") from exc
    return data if isinstance(data, dict) else {}


@contextlib.contextmanager
def quiet_transformers() -> Iterator[None]:
    """Silence transformers' load report and progress bars, restoring them afterwards."""
    from transformers.utils import logging as hf_logging

    level = hf_logging.get_verbosity()
    bars = hf_logging.is_progress_bar_enabled()
    hf_logging.set_verbosity_error()
    hf_logging.disable_progress_bar()
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            yield
    finally:
        hf_logging.set_verbosity(level)
        if bars:
            hf_logging.enable_progress_bar()


def load_model(model_cls: Any, path: Path, what: str, runtime: Runtime, **kwargs: Any) -> Any:
    """`model_cls.from_pretrained` offline, safetensors only, SDPA attention, eval mode,
    on the runtime's device and dtype. Load failures become CheckpointError."""
    device, dtype = runtime.torch_device(), runtime.torch_dtype()
    try:
        with quiet_transformers():
            model = model_cls.from_pretrained(
                str(path), local_files_only=True, use_safetensors=True,
                attn_implementation="sdpa", **kwargs,
            )
    except (OSError, ValueError, KeyError, RuntimeError, TypeError) as exc:
        raise CheckpointError(
            f"{what} checkpoint {str(path)!r} could not be loaded as {model_cls.__name__} "
            f"({type(exc).__name__}: {exc}); check it is the right model and complete"
        ) from exc
    model = model.to(device=device, dtype=dtype).eval()
    for p in model.parameters():
        p.requires_grad_(False)
    return model


@dataclass(frozen=True)
class Checkpoint:
    """A checked checkpoint directory, its model loaded, and its preprocessing settings
    (preprocessor_config.json, {} without one)."""

    path: Path
    model: Any
    preprocessor: dict[str, Any]

    def normalization(self, mean: tuple[float, ...], std: tuple[float, ...]
                      ) -> tuple[tuple[float, ...], tuple[float, ...]]:
        """The per-channel image mean and std the model expects: the preprocessor's,
        else `mean` and `std` (the model family's published values)."""
        pre = self.preprocessor
        return tuple(pre.get("image_mean", mean)), tuple(pre.get("image_std", std))


def open_checkpoint(
    checkpoint: str | Path | None, *, what: str, default_repo: str,
    model_types: tuple[str, ...], model_class: str, runtime: Runtime,
    cache_dir: Path | None = None, **kwargs: Any,
) -> Checkpoint:
    """Find (resolve_checkpoint), check (check_checkpoint) and load (load_model) the
    checkpoint of a backend: transformers' `model_class` (e.g. "SamModel"), with
    `kwargs` for its from_pretrained. `what` names the model in every error."""
    path = resolve_checkpoint(checkpoint, default_repo, what, cache_dir)
    check_checkpoint(path, model_types, what)
    import transformers

    model = load_model(getattr(transformers, model_class), path, what, runtime, **kwargs)
    return Checkpoint(path, model, read_preprocessor(path))


def channel_tensor(values: tuple[float, ...]) -> torch.Tensor:
    """Per-channel values (R, G, B) as a (1, 3, 1, 1) float32 tensor for NCHW images."""
    return torch.tensor(values, dtype=torch.float32).view(1, 3, 1, 1)


def accelerate(
    module: torch.nn.Module, example: torch.Tensor, mode: Accelerate
) -> torch.nn.Module | torch.jit.ScriptModule:
    """Trace (the paper's speed-up) or torch.compile `module`; 'none' returns it as is.

    A traced module is specialised to `example`'s shape: callers keep one per input size.
    """
    if mode == "none":
        return module
    if mode == "trace":
        # TracerWarnings are expected: shapes are fixed on purpose, one trace per size
        with torch.no_grad(), quiet_transformers():
            return torch.jit.trace(module, example, check_trace=False)
    if mode == "compile":
        return torch.compile(module)  # type: ignore[return-value]
    raise BackendError(f"accelerate {mode!r} is not supported; use 'none', 'trace' or 'compile'")


def check_rgb(image: np.ndarray, who: str) -> None:
    """Backends take RGB uint8 (H, W, 3) frames, as fan_core.types.Frame carries them."""
    if image.ndim != 3 or image.shape[2] != 3 or image.dtype != np.uint8:
        raise ValueError(
            f"{who} expects an RGB uint8 (H, W, 3) image, got {image.dtype} {image.shape}"
        )


def convert_to_safetensors(path: Path) -> Path:
    """Rewrite a pytorch_model.bin checkpoint as model.safetensors, loading the pickle with
    torch.load(weights_only=True) (tensors only: no code can run). Returns the new file."""
    from safetensors.torch import save_file

    src = path / "pytorch_model.bin"
    if not src.is_file():
        raise CheckpointError(f"{str(src)!r} does not exist; nothing to convert")
    try:
        state = torch.load(src, map_location="cpu", weights_only=True)
    except Exception as exc:  # the unpickler raises many types; all mean "not plain tensors"
        raise CheckpointError(
            f"{str(src)!r} is not a plain tensor checkpoint ({type(exc).__name__}: {exc}); "
            "refusing to unpickle it with code execution enabled"
        ) from exc
    if not isinstance(state, dict) or not all(isinstance(v, torch.Tensor) for v in state.values()):
        raise CheckpointError(f"{str(src)!r} does not hold a flat name -> tensor state dict")
    # Tied weights share storage; safetensors wants each tensor stored once and contiguous.
    tensors = {k: v.detach().clone().contiguous() for k, v in state.items()}
    out = path / SAFETENSORS
    save_file(tensors, str(out), metadata={"format": "pt"})
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m fan_core.perception.checkpoints",
        description="Check or convert open-set model checkpoints (see docs/backends.md).",
    )
    sub = parser.add_subparsers(dest="command", required=True)
    conv = sub.add_parser("convert", help="pytorch_model.bin -> model.safetensors (weights only)")
    conv.add_argument("directory", type=Path)
    args = parser.parse_args(argv)
    try:
        out = convert_to_safetensors(args.directory)
    except BackendError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
