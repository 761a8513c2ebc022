"""Checkpoint resolution, validation and safe loading of the open-set backends."""

from __future__ import annotations

import json
import pickle
import shutil
from pathlib import Path

import numpy as np
import pytest
import torch

from fan_core.perception.checkpoints import (
    IMAGENET_MEAN,
    IMAGENET_STD,
    BackendError,
    CheckpointError,
    Runtime,
    channel_tensor,
    check_checkpoint,
    convert_to_safetensors,
    main,
    open_checkpoint,
    resolve_checkpoint,
    resolve_device,
)
from fan_core.perception.descriptors.dino import DinoBackend
from fan_testing.random_checkpoints import write_random_checkpoint


@pytest.fixture(autouse=True)
def _offline(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("HF_HUB_OFFLINE", "1")


@pytest.fixture(scope="module")
def tiny(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    root = tmp_path_factory.mktemp("ckpt")
    return {k: write_random_checkpoint(k, root / k) for k in ("dino", "clip")}


def _copy(src: Path, dst: Path) -> Path:
    shutil.copytree(src, dst)
    return dst


def _fake_hf_cache(cache: Path, repo_id: str, src: Path) -> None:
    """The layout huggingface_hub writes: models--org--name/{refs/main, snapshots/<sha>/}."""
    repo = cache / ("models--" + repo_id.replace("/", "--"))
    sha = "0123456789abcdef0123456789abcdef01234567"
    (repo / "refs").mkdir(parents=True)
    (repo / "refs" / "main").write_text(sha)
    shutil.copytree(src, repo / "snapshots" / sha)


def test_local_directory_resolves_to_itself(tiny: dict[str, Path]) -> None:
    assert resolve_checkpoint(tiny["dino"], "facebook/dino-vits8", "DINO") == tiny["dino"]


def test_repo_id_resolves_from_the_offline_cache(tiny: dict[str, Path], tmp_path: Path) -> None:
    _fake_hf_cache(tmp_path, "facebook/dino-vits8", tiny["dino"])
    path = resolve_checkpoint(None, "facebook/dino-vits8", "DINO", cache_dir=tmp_path)
    assert (path / "model.safetensors").is_file()
    backend = DinoBackend(cache_dir=tmp_path)  # default repo id, found in the cache
    assert backend.dim == 32


def test_repo_id_missing_from_cache_is_a_clear_error(tmp_path: Path) -> None:
    with pytest.raises(CheckpointError, match="never downloads") as err:
        resolve_checkpoint("facebook/dino-vits8", "facebook/dino-vits8", "DINO", cache_dir=tmp_path)
    assert "facebook/dino-vits8" in str(err.value)


def test_missing_directory_names_the_path(tmp_path: Path) -> None:
    missing = tmp_path / "nowhere" / "dino"
    with pytest.raises(CheckpointError, match="does not exist") as err:
        DinoBackend(missing)
    assert str(missing) in str(err.value)
    assert "config.json" in str(err.value)


def test_a_file_is_not_a_checkpoint(tiny: dict[str, Path]) -> None:
    with pytest.raises(CheckpointError, match="is a file"):
        DinoBackend(tiny["dino"] / "config.json")


def test_missing_config(tiny: dict[str, Path], tmp_path: Path) -> None:
    bad = _copy(tiny["dino"], tmp_path / "d")
    (bad / "config.json").unlink()
    with pytest.raises(CheckpointError, match="no config.json"):
        DinoBackend(bad)


def test_invalid_config_json(tiny: dict[str, Path], tmp_path: Path) -> None:
    bad = _copy(tiny["dino"], tmp_path / "d")
    (bad / "config.json").write_text("{not json")
    with pytest.raises(CheckpointError, match="not valid JSON"):
        DinoBackend(bad)


def test_wrong_model_type_is_refused(tiny: dict[str, Path]) -> None:
    with pytest.raises(CheckpointError, match="holds a 'clip' model; expected model_type 'vit'"):
        DinoBackend(tiny["clip"])


def test_open_checkpoint_finds_checks_and_loads_in_one_place(tiny: dict[str, Path],
                                                             tmp_path: Path) -> None:
    """The path every backend (DINO, CLIP, SAM) loads its weights by."""
    ckpt = _copy(tiny["dino"], tmp_path / "dino")
    loaded = open_checkpoint(ckpt, what="DINO", default_repo="facebook/dino-vits8",
                             model_types=("vit",), model_class="ViTModel",
                             runtime=Runtime(), add_pooling_layer=False)
    assert loaded.path == ckpt and type(loaded.model).__name__ == "ViTModel"
    assert loaded.model.pooler is None  # the kwargs reached from_pretrained
    assert not loaded.model.training
    assert not any(p.requires_grad for p in loaded.model.parameters())
    # No preprocessor_config.json: the family's published normalisation.
    assert loaded.preprocessor == {}
    assert loaded.normalization(IMAGENET_MEAN, IMAGENET_STD) == (IMAGENET_MEAN, IMAGENET_STD)
    (ckpt / "preprocessor_config.json").write_text(json.dumps(
        {"image_mean": [0.5, 0.5, 0.5], "image_std": [0.25, 0.5, 1.0]}))
    again = open_checkpoint(ckpt, what="DINO", default_repo="facebook/dino-vits8",
                            model_types=("vit",), model_class="ViTModel", runtime=Runtime())
    assert again.normalization(IMAGENET_MEAN, IMAGENET_STD) == ((0.5, 0.5, 0.5),
                                                                 (0.25, 0.5, 1.0))
    t = channel_tensor((0.25, 0.5, 1.0))
    assert t.shape == (1, 3, 1, 1) and t.dtype == torch.float32
    assert t.flatten().tolist() == [0.25, 0.5, 1.0]
    with pytest.raises(CheckpointError, match="SAM checkpoint .* holds a 'vit' model"):
        open_checkpoint(ckpt, what="SAM", default_repo="facebook/sam-vit-base",
                        model_types=("sam",), model_class="SamModel", runtime=Runtime())


def test_truncated_weights_are_reported_as_corrupt(tiny: dict[str, Path], tmp_path: Path) -> None:
    bad = _copy(tiny["dino"], tmp_path / "d")
    weights = bad / "model.safetensors"
    data = weights.read_bytes()
    weights.write_bytes(data[: len(data) // 2])
    with pytest.raises(CheckpointError, match="corrupt or truncated") as err:
        DinoBackend(bad)
    assert str(weights) in str(err.value)


def test_no_weights_at_all(tiny: dict[str, Path], tmp_path: Path) -> None:
    bad = _copy(tiny["dino"], tmp_path / "d")
    (bad / "model.safetensors").unlink()
    with pytest.raises(CheckpointError, match="has no model.safetensors"):
        DinoBackend(bad)


def test_missing_shard_is_named(tiny: dict[str, Path], tmp_path: Path) -> None:
    bad = _copy(tiny["dino"], tmp_path / "d")
    (bad / "model.safetensors").unlink()
    index = {"metadata": {}, "weight_map": {"a": "model-00001-of-00002.safetensors"}}
    (bad / "model.safetensors.index.json").write_text(json.dumps(index))
    with pytest.raises(CheckpointError, match="model-00001-of-00002.safetensors"):
        check_checkpoint(bad, ("vit",), "DINO")


class _Exploit:
    """A pickle payload that would create a file if unpickled with code execution."""

    def __init__(self, target: Path) -> None:
        self.target = target

    def __reduce__(self) -> tuple[object, tuple[str]]:
        return (exec, (f"open({str(self.target)!r}, 'w').write('pwned')",))


def test_pickle_weights_are_refused_with_the_fix(tiny: dict[str, Path], tmp_path: Path) -> None:
    bad = _copy(tiny["dino"], tmp_path / "d")
    (bad / "model.safetensors").unlink()
    torch.save({"w": torch.zeros(2)}, bad / "pytorch_model.bin")
    with pytest.raises(CheckpointError, match="refuses to load") as err:
        DinoBackend(bad)
    assert "python -m fan_core.perception.checkpoints convert" in str(err.value)


def test_convert_loads_tensors_only_and_never_runs_pickled_code(tmp_path: Path) -> None:
    target = tmp_path / "side_effect.txt"
    ckpt = tmp_path / "evil"
    ckpt.mkdir()
    with open(ckpt / "pytorch_model.bin", "wb") as f:
        pickle.dump({"w": _Exploit(target)}, f, protocol=2)
    with pytest.raises(CheckpointError, match="not a plain tensor checkpoint"):
        convert_to_safetensors(ckpt)
    assert not target.exists()
    assert not (ckpt / "model.safetensors").exists()


def test_converted_checkpoint_gives_the_same_descriptors(
    tiny: dict[str, Path], tmp_path: Path
) -> None:
    from safetensors.torch import load_file

    conv = _copy(tiny["dino"], tmp_path / "d")
    state = load_file(str(conv / "model.safetensors"))
    (conv / "model.safetensors").unlink()
    torch.save(state, conv / "pytorch_model.bin")
    assert main(["convert", str(conv)]) == 0
    image = np.random.default_rng(0).integers(0, 256, (40, 48, 3), dtype=np.uint8)
    ref = DinoBackend(tiny["dino"], load_size=None).describe(image).features
    got = DinoBackend(conv, load_size=None).describe(image).features
    np.testing.assert_allclose(got, ref, atol=1e-6)


def test_convert_cli_reports_errors_without_traceback(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["convert", str(tmp_path)]) == 2
    assert "error:" in capsys.readouterr().err


@pytest.mark.skipif(torch.cuda.is_available(), reason="needs a machine without CUDA")
def test_cuda_without_a_gpu_is_a_clear_error(tiny: dict[str, Path]) -> None:
    with pytest.raises(BackendError, match="sees no CUDA GPU"):
        resolve_device("cuda")
    with pytest.raises(BackendError, match="device = \"cpu\""):
        DinoBackend(tiny["dino"], device="cuda")


def test_bad_device_and_dtype() -> None:
    with pytest.raises(BackendError, match="not supported"):
        resolve_device("mps")
    with pytest.raises(BackendError, match="dtype 'float8'"):
        Runtime(dtype="float8").torch_dtype()  # type: ignore[arg-type]


def test_checkpoint_error_is_a_backend_error() -> None:
    assert issubclass(CheckpointError, BackendError)
