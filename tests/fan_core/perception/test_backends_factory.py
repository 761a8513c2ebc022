"""The open-set backends selected from PerceptionConfig, run through the whole pipeline."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from fan_core.config import PerceptionConfig, QuerySpec
from fan_core.perception.factory import build_pipeline
from fan_core.types import CameraIntrinsics, Frame
from fan_testing.random_checkpoints import write_random_checkpoint


@pytest.fixture(autouse=True)
def _offline(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("HF_HUB_OFFLINE", "1")


@pytest.fixture(scope="module")
def ckpt(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    root = tmp_path_factory.mktemp("factory")
    return {k: write_random_checkpoint(k, root / k) for k in ("dino", "dinov2", "clip", "sam")}


def _image() -> np.ndarray:
    img = np.full((120, 160, 3), 110, dtype=np.uint8)
    img[30:70, 50:100] = (220, 40, 40)
    return img


def _frame(t: float = 0.0) -> Frame:
    return Frame(_image(), t, CameraIntrinsics.from_fovy(60.0, 160, 120), index=int(t * 10))


CLICKS = (QuerySpec(label="target", kind="click", pixel=(75.0, 50.0)),
          QuerySpec(label="ground", kind="click", pixel=(10.0, 110.0)))


@pytest.mark.parametrize("descriptor", ["dino", "dinov2"])
def test_dino_solo_from_config(ckpt: dict[str, Path], descriptor: str) -> None:
    cfg = PerceptionConfig(descriptor=descriptor, detector="pixel", checkpoint=ckpt[descriptor],
                           queries=CLICKS, alpha=0.5)
    pipe = build_pipeline(cfg, _image())
    assert pipe.backend.name == descriptor
    out = pipe.process(_frame())
    assert out.descriptors.dim == 32 and out.descriptors.image_size == (120, 160)
    assert len(out.target) == 1  # the clicked object's own cells match its query
    assert out.target.masks[0][50, 75] and out.target.masks.shape == (1, 120, 160)


@pytest.mark.parametrize("detector", ["mask", "majority", "kmeans"])
def test_sam_detectors_from_config(ckpt: dict[str, Path], detector: str) -> None:
    """SAM+DINO and the paper's voting variants; SAM also turns the click queries into
    masks. Random SAM weights give few masks, so only the plumbing is checked here."""
    cfg = PerceptionConfig(descriptor="dino", detector=detector, segmenter="sam",
                           checkpoint=ckpt["dino"], segmenter_checkpoint=ckpt["sam"],
                           queries=CLICKS, alpha=0.5)
    pipe = build_pipeline(cfg, _image())
    assert type(pipe.detector).__name__ == {"mask": "MaskDetector",
                                            "majority": "MajorityVotingDetector",
                                            "kmeans": "KMeansDetector"}[detector]
    assert type(pipe.detector.segmenter).__name__ == "SamSegmenter"
    for t in (0.0, 0.1):
        out = pipe.process(_frame(t))
        assert out.candidates.masks.shape[1:] == (120, 160)
        assert out.candidates.label_names == ("target", "ground")


def test_sam_clip_with_text_queries_from_config(ckpt: dict[str, Path]) -> None:
    queries = (QuerySpec(label="target", kind="text", text="a red car"),
               QuerySpec(label="ground", kind="text", text="grey ground"))
    cfg = PerceptionConfig(descriptor="clip", detector="mask", segmenter="sam",
                           checkpoint=ckpt["clip"], segmenter_checkpoint=ckpt["sam"],
                           queries=queries, alpha=-1.0)
    pipe = build_pipeline(cfg, None)
    assert pipe.backend.segmenter is pipe.detector.segmenter  # one SAM, shared
    out = pipe.process(_frame())
    assert out.descriptors.dim == 16
    assert out.descriptors.grid_size == (30, 40)  # region map, 4-pixel cells


def test_missing_checkpoint_from_config_is_a_checkpoint_error(tmp_path: Path) -> None:
    from fan_core.perception.checkpoints import CheckpointError

    cfg = PerceptionConfig(descriptor="dino", checkpoint=tmp_path / "absent")
    with pytest.raises(CheckpointError, match=str(tmp_path / "absent")):
        build_pipeline(cfg, _image(), queries=())


def test_weights_free_and_voting_paths_never_import_torch() -> None:
    code = (
        "import sys\n"
        "from fan_core.config import PerceptionConfig\n"
        "from fan_core.perception.factory import build_pipeline\n"
        "for det in ('pixel', 'majority', 'kmeans'):\n"
        "    build_pipeline(PerceptionConfig(detector=det), None, queries=())\n"
        "bad = [m for m in ('torch', 'transformers') if m in sys.modules]\n"
        "assert not bad, bad\n"
    )
    root = Path(__file__).resolve().parents[3]
    res = subprocess.run([sys.executable, "-c", code], cwd=root, capture_output=True, text=True,
                         timeout=120, env={"PYTHONPATH": str(root), "PATH": ""})
    assert res.returncode == 0, res.stderr
