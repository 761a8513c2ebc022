"""The rerun recording holds what docs/recording.md promises, opens with its layout, and
reads back without error."""

from __future__ import annotations

import subprocess
import sys
import uuid
from collections import defaultdict
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import rerun.chunk as rrc

from fan_core.types import CameraIntrinsics, Detections, Frame, Pose
from fan_sim.recording import (
    GROUND_TRUTH_CLASS,
    PREDICTED_CLASS,
    Recorder,
    TimelineEvents,
    series_entity,
)
from fan_sim.runner import RunOptions, run_scenario
from fan_sim.scenario import load_scenario

K = CameraIntrinsics.from_fovy(60.0, 64, 48)
DOWN = np.array([0.0, 1.0, 0.0, 0.0])  # camera looking straight down


def _rerun(*args: str) -> str:
    out = subprocess.run([sys.executable, "-m", "rerun", "rrd", *args], check=True,
                         capture_output=True, text=True, timeout=60)
    return out.stdout + out.stderr


def _columns(path: Path, blueprint: bool = False) -> dict[str, dict[str, list[Any]]]:
    """entity path -> column name -> values (all rows of all its chunks, in file order)."""
    reader = rrc.RrdReader(str(path))
    stores = reader.blueprints() if blueprint else reader.recordings()
    assert len(stores) == 1, stores
    assert stores[0].application_id == "fan"
    out: dict[str, dict[str, list[Any]]] = defaultdict(lambda: defaultdict(list))
    for chunk in reader.stream(store=stores[0]).to_chunks():
        batch = chunk.to_record_batch()
        for name in batch.schema.names:
            out[chunk.entity_path][name] += batch.column(name).to_pylist()
    return out


def _rgba(packed: int) -> tuple[int, int, int, int]:
    return (packed >> 24) & 255, (packed >> 16) & 255, (packed >> 8) & 255, packed & 255


def _rotate_z(wxyz: np.ndarray) -> np.ndarray:
    """The unit z axis turned by a quaternion (w, x, y, z)."""
    w, x, y, z = wxyz
    return np.array([2 * (x * z + w * y), 2 * (y * z - w * x), 1 - 2 * (x * x + y * y)])


def _view_areas(bp: dict[str, dict[str, list[Any]]]) -> dict[str, float]:
    """Share of the viewport each view gets, from the blueprint's container tree."""
    def area(node: str, share: float, out: dict[str, float]) -> None:
        cols = bp[f"/{node}"]
        if node.startswith("view/"):
            out[cols["ViewBlueprint:display_name"][0][0]] = share
            return
        children = cols["ContainerBlueprint:contents"][0]
        weights = (cols.get("ContainerBlueprint:row_shares")
                   or cols.get("ContainerBlueprint:col_shares") or [[1.0] * len(children)])[0]
        for child, w in zip(children, weights, strict=True):
            area(child, share * w / sum(weights), out)

    out: dict[str, float] = {}
    root = uuid.UUID(bytes=bytes(bp["/viewport"]["ViewportBlueprint:root_container"][0][0]))
    area(f"container/{root}", 1.0, out)
    return out


def test_recording_has_trajectories_frames_masks_and_series(tmp_path: Path) -> None:
    path = tmp_path / "run.rrd"
    rec = Recorder(path, "test", image_every=2)
    rec.log_intrinsics(K)
    mask = np.zeros((1, 48, 64), bool)
    mask[0, 10:20, 10:30] = True
    target = Detections.from_masks(mask, np.array([0.9]), np.array([0]), ("car",))
    image = np.zeros((48, 64, 3), np.uint8)
    for k in range(10):
        frame = Frame(image, k / 30, K, Pose(np.array([0.0, 0.0, 4.0]), DOWN), k)
        rec.log_step(frame, np.array([0.1 * k, 0.0, 4.0]), {"car": np.array([0.1 * k, 0, 0])},
                     "follow" if k < 5 else "lost", {"tracking_error_m": 0.5},
                     target if k < 5 else None, mask[0])
    rec.close()
    assert "verified without error" in _rerun("verify", str(path))
    cols = _columns(path)
    entities = set(cols)
    for name in ("/world/follower", "/world/target/car", "/world/trajectories/follower",
                 "/world/camera", "/world/camera/image", "/world/camera/image/predicted",
                 "/world/camera/image/ground_truth", "/world/camera/image/box",
                 "/series/errors/tracking_error_m", "/log/state", "/state/follower"):
        assert name in entities, (name, sorted(entities))
    # The follower's state strip: one change per transition, not one row per frame.
    assert cols["/state/follower"]["StateChange:state"] == [["follow"], ["lost"]]
    # Five frames with a target, every second frame imaged: 3 masks, then cleared.
    assert len(cols["/world/camera/image/box"]["Boxes2D:labels"]) == 3
    assert cols["/world/camera/image/box"]["Boxes2D:labels"][0] == ["car 0.90"]


def test_frames_go_in_column_chunks_and_a_lost_target_is_cleared(tmp_path: Path) -> None:
    """100 frames, the target lost in frames 40-59: every image entity gets one chunk per
    IMAGE_BATCH_FRAMES frames (plus one of clears), not one per frame (rerun keeps memory
    for every chunk: a long run grew ~100 KB a simulated second); the predicted mask and
    box are cleared exactly at the lost frames, and the masks read back pixel for pixel."""
    from fan_sim.recording import IMAGE_BATCH_FRAMES

    path = tmp_path / "run.rrd"
    rec = Recorder(path, "test")
    mask = np.zeros((1, 48, 64), bool)
    mask[0, 10:20, 10:30] = True
    target = Detections.from_masks(mask, np.array([0.9]), np.array([0]), ("car",))
    image = np.zeros((48, 64, 3), np.uint8)
    lost = range(40, 60)
    for k in range(100):
        frame = Frame(image, k / 30, K, Pose(np.array([0.0, 0.0, 4.0]), DOWN), k)
        rec.log_step(frame, np.zeros(3), {}, "follow", {},
                     None if k in lost else target, mask[0])
    rec.close()
    assert "verified without error" in _rerun("verify", str(path))
    reader = rrc.RrdReader(str(path))
    chunks: dict[str, int] = defaultdict(int)  # temporal chunks (the static ones aside)
    for chunk in reader.stream(store=reader.recordings()[0]).to_chunks():
        if "sim_time" in chunk.to_record_batch().schema.names:
            chunks[chunk.entity_path] += 1
    batches = -(-100 // IMAGE_BATCH_FRAMES)
    assert chunks["/world/camera/image"] == batches
    assert chunks["/world/camera/image/ground_truth"] == batches
    assert chunks["/world/camera/image/predicted"] <= 2 * batches
    cols = _columns(path)
    assert sum(1 for v in cols["/world/camera/image/box"]["Boxes2D:labels"] if v) == 80
    cleared: dict[str, list[int]] = defaultdict(list)  # entity -> frames of its clears
    for chunk in reader.stream(store=reader.recordings()[0]).to_chunks():
        batch = chunk.to_record_batch()
        if "Clear:is_recursive" in batch.schema.names:
            frames = [round(t.total_seconds() * 30) for t in batch.column("sim_time").to_pylist()]
            cleared[chunk.entity_path] += frames
    assert sorted(cleared["/world/camera/image/box"]) == list(lost)
    assert sorted(cleared["/world/camera/image/predicted"]) == list(lost)
    buffers = [b for b in cols["/world/camera/image/ground_truth"]["SegmentationImage:buffer"]
               if b]
    assert len(buffers) == 100
    np.testing.assert_array_equal(np.array(buffers[0][0], np.uint8).reshape(48, 64),
                                  mask[0] * GROUND_TRUTH_CLASS)


def _image_chunks(path: Path, entity: str) -> int:
    reader = rrc.RrdReader(str(path))
    return sum(1 for chunk in reader.stream(store=reader.recordings()[0]).to_chunks()
               if chunk.entity_path == entity
               and "sim_time" in chunk.to_record_batch().schema.names)


def test_an_image_batch_is_bounded_in_bytes_too(tmp_path: Path,
                                                monkeypatch: pytest.MonkeyPatch) -> None:
    """A large camera fills a batch's bytes before its frames: 20 frames of two 48x64
    masks (6.1 KB, and the JPEG) under a 20 KB budget go in chunks of 3 frames."""
    import fan_sim.recording as recording

    monkeypatch.setattr(recording, "IMAGE_BATCH_BYTES", 20_000)
    path = tmp_path / "run.rrd"
    rec = Recorder(path, "test")
    mask = np.zeros((1, 48, 64), bool)
    mask[0, 10:20, 10:30] = True
    target = Detections.from_masks(mask, np.array([0.9]), np.array([0]), ("car",))
    for k in range(20):
        frame = Frame(np.zeros((48, 64, 3), np.uint8), k / 30, K,
                      Pose(np.array([0.0, 0.0, 4.0]), DOWN), k)
        rec.log_step(frame, np.zeros(3), {}, "follow", {}, target, mask[0])
    rec.close()
    assert _image_chunks(path, "/world/camera/image/ground_truth") == 7  # 6 x 3 + 2
    assert len(_columns(path)["/world/camera/image/ground_truth"]
               ["SegmentationImage:buffer"]) == 20


@pytest.mark.parametrize(("offered", "limit"), [(5, 100), (100, 100), (101, 100),
                                                (10_000, 100), (12_345, 64)])
def test_a_path_keeps_bounded_evenly_spaced_points_and_its_ends(offered: int,
                                                                limit: int) -> None:
    from fan_sim.recording import _Path

    path = _Path(max_points=limit)
    for i in range(offered):
        path.add(np.array([float(i), 0.0, 0.0]))
    xs = path.points()[:, 0]
    assert len(xs) <= limit + 1  # the kept ones and the last
    assert xs[0] == 0.0 and xs[-1] == offered - 1
    steps = np.diff(xs[:-1]) if len(xs) > 2 else np.array([1.0])
    assert np.all(steps == path.stride)  # evenly spaced before the last
    assert len(xs) >= min(offered, limit // 2)


@pytest.mark.parametrize("argument,expected_z", [(True, 7.0), (False, 4.0)])
def test_camera_pose_argument_comes_before_the_frames(tmp_path: Path, argument: bool,
                                                      expected_z: float) -> None:
    """The runner gives the camera pose explicitly (frames may carry none); the frame's
    own pose is the fallback."""
    path = tmp_path / "run.rrd"
    rec = Recorder(path, "test")
    for k in range(3):
        frame = Frame(np.zeros((48, 64, 3), np.uint8), k / 30, K,
                      Pose(np.array([0.0, 0.0, 4.0]), DOWN), k)
        explicit = Pose(np.array([1.0, 2.0, 7.0]), DOWN) if argument else None
        rec.log_step(frame, np.zeros(3), {}, "follow", {}, camera_pose=explicit)
    rec.close()
    translations = _columns(path)["/world/camera"]["Transform3D:translation"]
    assert len(translations) == 3
    assert all(abs(t[0][2] - expected_z) < 1e-6 for t in translations), translations


# Columns that differ between two recordings of the same frames: row ids, wall-clock
# log times and the recording's start time.
_VOLATILE = ("rerun.controls.RowId", "log_time", "RecordingInfo:start_time")


def _feed(path: Path, frames: int, flush_every_s: float) -> tuple[Recorder, list[int]]:
    """`frames` frames at 30 Hz with every kind of per-frame column (poses with turns,
    a camera, scalars with gaps, lanes that change, images every 4th frame); returns the
    closed recorder and its pending frames after each step."""
    rec = Recorder(path, "test", image_every=4, flush_every_s=flush_every_s)
    rec.log_intrinsics(K)
    mask = np.zeros((1, 48, 64), bool)
    mask[0, 10:20, 10:30] = True
    target = Detections.from_masks(mask, np.array([0.9]), np.array([0]), ("car",))
    image = np.zeros((48, 64, 3), np.uint8)
    pending = []
    for k in range(frames):
        turn = np.array([np.cos(k / 50), 0.0, 0.0, np.sin(k / 50)])
        frame = Frame(image, k / 30, K, Pose(np.array([0.1 * k, 0.0, 4.0]), DOWN), k)
        rec.log_step(frame, Pose(np.array([0.1 * k, 0.2, 4.0]), turn),
                     {"car": Pose(np.array([0.1 * k, 0.0, 0.0]), turn)},
                     "follow" if k % 40 < 25 else "lost",
                     {"tracking_error_m": 0.01 * k, "mask_iou": 0.8 if k % 3 else np.nan},
                     target if k % 40 < 25 else None, mask[0],
                     lanes={"target": "visible" if k % 70 < 50 else "occluded"})
        pending.append(rec.pending_frames)
    rec.close()
    return rec, pending


def _in_time_order(columns: dict[str, dict[str, list[Any]]]) -> dict[str, dict[str, list[Any]]]:
    """Each entity's rows sorted by simulated time (stable; static rows have none)."""
    out: dict[str, dict[str, list[Any]]] = {}
    for entity, cols in columns.items():
        times = cols.get("sim_time")
        if times is None or any(t is None for t in times):
            out[entity] = cols
            continue
        order = sorted(range(len(times)), key=lambda i: times[i])
        out[entity] = {name: [values[i] for i in order] if len(values) == len(times)
                       else values for name, values in cols.items()}
    return out


def _chunks(path: Path, entity: str) -> int:
    reader = rrc.RrdReader(str(path))
    return sum(c.entity_path == entity
               for c in reader.stream(store=reader.recordings()[0]).to_chunks())


def test_columns_are_written_in_chunks_with_the_same_content(tmp_path: Path) -> None:
    """Issue 9: per-frame columns go out every flush_every_s of simulated time, so the
    recorder holds at most one chunk; the file reads back row for row as one written
    at close() in one piece, and the layout's eye (from the extent of every pose) is the
    same."""
    frames = 600  # 20 s at 30 Hz
    _, whole_pending = _feed(tmp_path / "whole.rrd", frames, flush_every_s=1e9)
    _, pending = _feed(tmp_path / "chunked.rrd", frames, flush_every_s=1.0)
    assert max(whole_pending) == frames  # everything held to the end
    assert max(pending) == 30  # one simulated second at 30 Hz
    # Besides the static marker: 20 chunks of one second, or one of the whole run.
    assert _chunks(tmp_path / "chunked.rrd", "/world/follower") == 1 + 20
    assert _chunks(tmp_path / "whole.rrd", "/world/follower") == 1 + 1
    for path in ("whole.rrd", "chunked.rrd"):
        assert "verified without error" in _rerun("verify", str(tmp_path / path))
    # Rows in time order: rerun's batcher cuts the images' chunks by wall-clock time, so
    # their order in the file varies from run to run.
    whole = _in_time_order(_columns(tmp_path / "whole.rrd"))
    chunked = _in_time_order(_columns(tmp_path / "chunked.rrd"))
    assert set(whole) == set(chunked)
    compared = 0
    for entity, cols in whole.items():
        for name, values in cols.items():
            if name not in _VOLATILE:
                assert chunked[entity][name] == values, (entity, name)
                compared += 1
    assert compared > 60
    assert len(chunked["/world/follower"]["Transform3D:translation"]) == frames
    assert len(chunked["/world/trajectories/follower"]["LineStrips3D:strips"][0][0]) == frames
    eyes = [[v for cols in _columns(tmp_path / path, blueprint=True).values()
             for k, v in cols.items() if k.startswith("EyeControls3D:")]
            for path in ("whole.rrd", "chunked.rrd")]
    assert eyes[0] == eyes[1] and len(eyes[0]) == 4


@pytest.mark.parametrize("flush_every_s", [0.0, -1.0, float("nan")])
def test_a_flush_period_that_is_not_positive_is_refused(tmp_path: Path,
                                                        flush_every_s: float) -> None:
    with pytest.raises(ValueError, match="flush_every_s must be > 0"):
        Recorder(tmp_path / "run.rrd", "test", flush_every_s=flush_every_s)


def test_timeline_events_mark_losses_false_locks_and_occlusions() -> None:
    events = TimelineEvents()
    frames = [  # t, follower state, occluded, visible, reported, on target
        (0.0, "follow", False, True, True, True),
        (1.0, "follow", False, True, True, False),  # false lock begins
        (1.5, "follow", True, False, True, False),  # occluded too
        (2.0, "lost", True, False, False, False),   # lost; false lock ends after 1 s
        (3.5, "lost", False, True, False, False),   # occlusion ends after 2 s
        (4.0, "follow", False, True, True, True),   # found again after 2 s
    ]
    seen = []
    for t, *facts in frames:
        lanes, new = events.update(t, *facts)  # type: ignore[arg-type]
        seen += [(t, kind, text) for kind, text in new]
    assert lanes == {"follower": "follow", "tracking": "on target", "target": "visible"}
    assert seen == [
        (1.0, "false_lock", "false lock: the mask lies off the target"),
        (1.5, "occlusion", "target occluded"),
        (2.0, "lost", "target lost"),
        (2.0, "false_lock", "false lock ended after 1.00 s"),
        (3.5, "occlusion", "occlusion ended after 2.00 s"),
        (4.0, "lost", "target found again after 2.00 s"),
    ]


@pytest.mark.parametrize("key,entity", [
    ("tracking_error_m", "series/errors/tracking_error_m"),
    ("command/vx", "series/command/vx"),
    ("mask_iou", "series/detection/mask_iou"),
    ("lost_time_s", "series/other/lost_time_s"),
    ("robustness/false_lock", "series/robustness/false_lock"),
])
def test_series_are_grouped_for_the_plots(key: str, entity: str) -> None:
    assert series_entity(key) == entity


@pytest.fixture(scope="module")
def short_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A real closed loop, briefly: take-off, a second and a half of following."""
    out = tmp_path_factory.mktemp("distractors")
    run_scenario(load_scenario("distractors"), out,
                 RunOptions(duration_s=1.5, progress=False, land=False, image_every=3))
    return out / "recording.rrd"


def test_short_run_recording_verifies(short_run: Path) -> None:
    assert "verified without error" in _rerun("verify", str(short_run))


def test_short_run_opens_with_the_layout(short_run: Path) -> None:
    bp = _columns(short_run, blueprint=True)
    views = {cols["ViewBlueprint:display_name"][0][0]: (
        cols["ViewBlueprint:class_identifier"][0][0], cols["ViewBlueprint:space_origin"][0][0])
        for path, cols in bp.items() if "ViewBlueprint:class_identifier" in cols}
    kinds = sorted(kind for kind, _ in views.values())
    assert kinds == ["2D", "3D", "StateTimeline", "TextLog", "TimeSeries", "TimeSeries",
                     "TimeSeries"], views
    assert views["camera: predicted (magenta), ground truth (cyan)"][1] == "world/camera/image"
    plots = {name: origin for name, (kind, origin) in views.items() if kind == "TimeSeries"}
    assert plots == {"errors (m)": "series/errors", "velocity command (m/s)": "series/command",
                     "detection quality": "series/detection"}
    # Plots and the strip show the whole run: unbounded visible time ranges.
    ranges = [cols["VisibleTimeRanges:ranges"][0] for path, cols in bp.items()
              if "VisibleTimeRanges:ranges" in cols]
    assert len(ranges) == 4
    assert all(r == [{"timeline": "sim_time", "range": {"start": None, "end": None}}]
               for r in ranges), ranges
    areas = _view_areas(bp)
    assert abs(sum(areas.values()) - 1.0) < 1e-6
    name_3d = next(n for n, (kind, _) in views.items() if kind == "3D")
    assert areas[name_3d] == max(areas.values()) and areas[name_3d] > 0.3
    assert areas["camera: predicted (magenta), ground truth (cyan)"] > 0.2
    strip = next(n for n, (kind, _) in views.items() if kind == "StateTimeline")
    assert areas[strip] < 0.15


def test_short_run_masks_tint_only_mask_pixels(short_run: Path) -> None:
    cols = _columns(short_run)
    context = cols["/world/camera/image"]["AnnotationContext:context"][0][0]
    colors = {c["class_id"]: _rgba(c["class_description"]["info"]["color"]) for c in context}
    assert colors[0][3] == 0  # background: fully transparent
    predicted, truth = colors[PREDICTED_CLASS], colors[GROUND_TRUTH_CLASS]
    for rgba in (predicted, truth):
        assert 60 <= rgba[3] <= 200  # partly transparent
    paints = [(217, 20, 20), (26, 51, 217), (242, 242, 242), (250, 217, 25), (51, 153, 77)]
    for a in (predicted, truth):  # far from each other and from the targets' paint
        for b in [truth if a is predicted else predicted, *paints]:
            assert np.linalg.norm(np.subtract(a[:3], b[:3])) > 150, (a, b)
    for entity, cls in (("predicted", PREDICTED_CLASS), ("ground_truth", GROUND_TRUTH_CLASS)):
        images = cols[f"/world/camera/image/{entity}"]
        buffers = [b for b in images["SegmentationImage:buffer"] if b is not None]
        assert len(buffers) >= 10
        values = np.unique(np.concatenate([np.array(b[0], np.uint8) for b in buffers]))
        assert values.tolist() == [0, cls]
        nonzero = np.mean([np.count_nonzero(b[0]) / len(b[0]) for b in buffers])
        assert 0.001 < nonzero < 0.2  # the car, not the frame
    outlines = cols["/world/camera/image/ground_truth/outline"]["LineStrips2D:strips"]
    assert len(outlines) >= 10 and all(len(o) >= 1 for o in outlines if o is not None)


def test_short_run_draws_the_scene_and_its_events(short_run: Path) -> None:
    cols = _columns(short_run)
    scenario = load_scenario("distractors")
    for d in scenario.distractors:
        shapes = [e for e in cols if e.startswith(f"/world/distractors/{d.name}/shape/")]
        assert shapes, (d.name, sorted(cols))
    # Geometry in metres, as the scenario gives it: the red box, 0.3 x 0.3 x 0.2 at
    # (3.8, 0.9) on the ground; the parked drone's arms, capsules from (-0.11, -0.11, 0)
    # to (0.11, 0.11, 0) and from (-0.11, 0.11, 0) to (0.11, -0.11, 0) in its frame.
    box = cols["/world/distractors/red_box"]["Transform3D:translation"][0][0]
    assert np.allclose(box, [3.8, 0.9, 0.1], atol=1e-6)
    assert np.allclose(cols["/world/distractors/red_box/shape/boxes"]["Boxes3D:half_sizes"][0],
                       [[0.15, 0.15, 0.1]], atol=1e-6)
    arms = cols["/world/distractors/parked_drone/shape/capsules"]
    for start, length, (x, y, z, w) in zip(arms["Capsules3D:translations"][0],
                                           arms["Capsules3D:lengths"][0],
                                           arms["Capsules3D:quaternions"][0], strict=True):
        axis = _rotate_z(np.array([w, x, y, z])) * length
        ends = sorted([tuple(np.round(start, 3)), tuple(np.round(np.add(start, axis), 3))])
        assert np.allclose(np.abs(ends), 0.11 * np.array([[1, 1, 0], [1, 1, 0]]), atol=1e-3)
        assert np.allclose(np.sum(ends, axis=0), 0.0, atol=1e-3)  # centred on the drone
    tunnel = cols["/world/tunnels/tunnel/shape/boxes"]
    assert len(tunnel["Boxes3D:half_sizes"][0]) == 3  # two walls and a roof
    assert "Transform3D:translation" in cols["/world/target/car"]
    assert cols["/world/target/car/shape/boxes"]["Boxes3D:half_sizes"]
    assert cols["/world/follower/shape/cylinders"]["Cylinders3D:lengths"][0]  # rotors
    lanes = {lane: cols[f"/state/{lane}"]["StateChange:state"]
             for lane in ("follower", "tracking", "target")}
    assert lanes["target"][0] == ["visible"]
    assert lanes["tracking"][-1] == ["on target"]


def test_closing_twice_changes_nothing(tmp_path: Path) -> None:
    path = tmp_path / "run.rrd"
    rec = Recorder(path, "test")
    rec.log_step(Frame(np.zeros((48, 64, 3), np.uint8), 0.0, K), np.zeros(3), {}, "follow", {})
    rec.close()
    size = path.stat().st_size
    rec.close()  # the runner's clean-up may reach it twice (an error, then a stop)
    assert size > 0 and path.stat().st_size == size
