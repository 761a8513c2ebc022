"""Camera faults with numbers: noise sigma, blur length from the camera's motion, JPEG
PSNR, exposure and white-balance drift statistics; the ground truth stays clean."""

from __future__ import annotations

import math

import numpy as np
import pytest

from fan_core.types import CameraIntrinsics
from fan_sim.realism.camera import (
    CameraFaults,
    CameraMotion,
    PhotometricDrift,
    blur_kernel,
    camera_motion,
    image_motion_px,
    jpeg,
)
from fan_sim.realism.config import CameraFaultsSection
from fan_sim.scenario import load_scenario
from fan_sim.vehicle.params import VEHICLE_BODY
from fan_sim.world import World

K = CameraIntrinsics.from_fovy(60.0, 320, 240)
PERIOD = 1.0 / 30.0


def faults(**fields: object) -> CameraFaults:
    return CameraFaults(CameraFaultsSection(**fields), K, PERIOD, np.random.default_rng(1),
                        np.random.default_rng(2))


@pytest.fixture(scope="module")
def world() -> World:
    w = World(load_scenario("rc_car"))
    yield w
    w.close()


@pytest.mark.parametrize("read,full_well,level", [
    (3.0, None, 100.0), (3.0, 5000.0, 100.0), (3.0, 5000.0, 200.0), (0.0, 2000.0, 50.0)])
def test_noise_sigma(read: float, full_well: float | None, level: float) -> None:
    """sigma^2 = read^2 + level / (full_well / 255), plus 1/12 for the 8-bit rounding."""
    model = faults(read_noise_dn=read, full_well_e=full_well)
    flat = np.full((240, 320, 3), level, dtype=np.uint8)
    shot = 0.0 if full_well is None else level * 255.0 / full_well
    expected = math.sqrt(read ** 2 + shot + 1 / 12)
    frames = [model.apply(flat, k, None).astype(float) for k in range(4)]
    for frame in frames:
        assert frame.mean() == pytest.approx(level, abs=0.05)
        assert frame.std() == pytest.approx(expected, rel=0.03)
    # Each frame its own noise; pixels and frames uncorrelated.
    a, b = (f - level for f in frames[:2])
    assert abs(np.corrcoef(a.ravel(), b.ravel())[0, 1]) < 0.02
    assert abs(np.corrcoef(a[:, :-1].ravel(), a[:, 1:].ravel())[0, 1]) < 0.02


@pytest.mark.parametrize("dx,dy", [(3.0, 0.0), (0.0, 6.0), (8.0, 6.0), (-12.5, 4.0)])
def test_blur_kernel_length_is_the_image_motion(dx: float, dy: float) -> None:
    """A uniform line of length L has variance L^2 / 12 along it: the kernel's spread
    along the motion gives back L (the bilinear splat adds at most 1/4 px^2 on each
    axis), and it is thin across."""
    kernel = blur_kernel(np.array([dx, dy]))
    assert kernel is not None and kernel.sum() == pytest.approx(1.0)
    ys, xs = np.mgrid[:kernel.shape[0], :kernel.shape[1]]
    cx, cy = (kernel * xs).sum(), (kernel * ys).sum()
    length = math.hypot(dx, dy)
    ux, uy = dx / length, dy / length
    along = (xs - cx) * ux + (ys - cy) * uy
    across = -(xs - cx) * uy + (ys - cy) * ux
    measured = math.sqrt(12 * (kernel * along ** 2).sum())
    assert length - 0.05 <= measured <= math.sqrt(length ** 2 + 12 * 0.25)
    assert math.sqrt((kernel * across ** 2).sum()) < 0.5
    assert (cx, cy) == pytest.approx((kernel.shape[1] // 2, kernel.shape[0] // 2), abs=1e-6)


def test_no_kernel_under_half_a_pixel() -> None:
    assert blur_kernel(np.array([0.3, 0.3])) is None


@pytest.mark.parametrize("linear,angular,expected", [
    ((1.0, 0.0, 0.0), (0.0, 0.0, 0.0), (-207.846 / 4.0, 0.0)),  # translation: f v / Z
    ((0.0, 0.0, 0.0), (0.0, 2.0, 0.0), (-2.0 * 207.846, 0.0)),  # pan: f w
    ((0.0, -0.5, 0.0), (0.3, 0.0, 0.0), (0.0, 207.846 * (0.5 / 4.0 + 0.3))),
])
def test_image_motion_of_the_image_centre(linear: tuple, angular: tuple,
                                          expected: tuple) -> None:
    motion = CameraMotion(np.array(linear), np.array(angular), 4.0)
    assert image_motion_px(motion, K) == pytest.approx(expected, abs=1e-3)


def test_camera_motion_from_the_world(world: World) -> None:
    """Level at 4 m facing east, flying north at 1 m/s and pitching at 1 rad/s: in the
    camera's axes (x = body right = south, y = body back = west, z = down) that is
    v = (-1, 0, 0) and w = (-1, 0, 0), with the ground 3.96 m below the camera."""
    world.place_vehicle((0.0, 0.0, 4.0), yaw=0.0)
    va = int(world.model.jnt_dofadr[world.model.body(VEHICLE_BODY).jntadr[0]])
    world.data.qvel[va:va + 3] = (0.0, 1.0, 0.0)  # world: north
    world.data.qvel[va + 3:va + 6] = (0.0, 1.0, 0.0)  # body: about body y (left)
    motion = camera_motion(world)
    assert motion.depth_m == pytest.approx(3.96, abs=1e-9)
    # The lever arm adds w x r = (0,1,0) x (0,0,-0.04) = 0.04 m/s west (camera +y).
    assert motion.linear == pytest.approx([-1.0, 0.04, 0.0], abs=1e-9)
    assert motion.angular == pytest.approx([-1.0, 0.0, 0.0], abs=1e-9)
    px = image_motion_px(motion, world.intrinsics) * 0.01
    f = world.intrinsics.fx
    assert px == pytest.approx([f / 3.96 * 0.01, -f * (1 + 0.04 / 3.96) * 0.01], abs=1e-9)
    kernel = blur_kernel(px)
    assert kernel is not None and kernel.shape[0] >= 3


@pytest.mark.parametrize("time_constant,low,high", [(0.0, 0.0, 1e-6), (0.05, 0.9, 1.0)])
def test_a_gimbal_takes_the_body_rate_off_the_camera(time_constant: float, low: float,
                                                      high: float) -> None:
    """Pitching at 1 rad/s: a lag-free gimbal keeps the camera still (only its joints
    turn); a lagging one (50 ms), settled, lets the body's rate through at first (its
    joints have not started to follow)."""
    from fan_sim.scenario import MountSection

    sc = load_scenario("rc_car")
    sc = sc.model_copy(update={"camera": sc.camera.model_copy(update={"mount": MountSection(
        type="gimbal", time_constant_s=time_constant)})})
    with World(sc) as world:
        world.place_vehicle((0.0, 0.0, 4.0), yaw=0.0)
        va = int(world.model.jnt_dofadr[world.model.body(VEHICLE_BODY).jntadr[0]])
        world.data.qvel[va + 3:va + 6] = (0.0, 1.0, 0.0)
        rate = float(np.linalg.norm(camera_motion(world).angular))
    assert low <= rate <= high


def test_jpeg_psnr_grows_with_quality(world: World) -> None:
    world.place_vehicle((1.5, 0.3, 4.0), yaw=math.pi / 2)
    image = world.render(segmentation=False).frame.image

    def psnr(quality: int) -> float:
        error = jpeg(image, quality).astype(float) - image
        return 10 * math.log10(255 ** 2 / (error ** 2).mean())

    low, mid, high = psnr(10), psnr(50), psnr(95)
    assert 27.0 <= low < mid < high
    assert low <= 34.0 and high >= 38.0


def _moving_view(world: World, frames: int) -> list[np.ndarray]:
    """The rendered scene while the vehicle drifts 0.5 m/s over it (so that P-frames code
    motion, not a still image)."""
    images = []
    for k in range(frames):
        world.place_vehicle((1.5 + 0.5 * k * PERIOD, 0.3, 4.0), yaw=math.pi / 2)
        images.append(world.render(segmentation=False).frame.image)
    return images


def test_h264_spends_its_bitrate_and_psnr_grows_with_it(world: World) -> None:
    pytest.importorskip("av")
    from fan_sim.realism.camera import H264Codec

    images = _moving_view(world, 60)  # 2 s at 30 Hz

    def run(kbps: int) -> tuple[float, float]:
        codec = H264Codec(320, 240, kbps, 15, 30.0)
        errors = [codec.apply(img, k).astype(float) - img for k, img in enumerate(images)]
        psnr = float(np.mean([10 * math.log10(255 ** 2 / (e ** 2).mean()) for e in errors]))
        return psnr, codec.bytes * 8 / 2.0 / 1000  # dB, kbit/s

    (low, low_rate), (high, high_rate) = run(60), run(1500)
    assert 40 <= low_rate <= 80 and 1000 <= high_rate <= 1500 * 1.3  # the link's rate
    assert 20.0 <= low < high and high - low >= 4.0


def test_h264_gives_the_same_bits_on_every_run(world: World) -> None:
    pytest.importorskip("av")
    from fan_sim.realism.camera import H264Codec

    images = _moving_view(world, 20)
    a, b = H264Codec(320, 240, 200, 15, 30.0), H264Codec(320, 240, 200, 15, 30.0)
    for k, img in enumerate(images):
        assert np.array_equal(a.apply(img, k), b.apply(img, k))


def test_one_codec_per_camera_link() -> None:
    with pytest.raises(ValueError, match="not both"):
        CameraFaultsSection(jpeg_quality=50, h264_bitrate_kbps=500)


def test_exposure_drift_is_mean_reverting_with_its_std_and_time() -> None:
    """Ornstein-Uhlenbeck in stops: stationary std as set, autocorrelation e^-1 after tau."""
    cfg = CameraFaultsSection(exposure_std_ev=0.3, exposure_tau_s=0.3, white_balance_std=0.05,
                              white_balance_tau_s=0.6)
    drift = PhotometricDrift(cfg, PERIOD, np.random.default_rng(4))
    ev, red = np.empty(20000), np.empty(20000)
    for k in range(len(ev)):
        gain, balance = drift.at(k)
        ev[k], red[k] = math.log2(gain), math.log(balance[0])
        assert balance[1] == 1.0  # green is the reference
    assert ev.std() == pytest.approx(0.3, rel=0.08)
    assert red.std() == pytest.approx(0.05, rel=0.12)
    lag = 9  # frames in tau = 0.3 s
    corr = np.corrcoef(ev[:-lag], ev[lag:])[0, 1]
    assert corr == pytest.approx(math.exp(-1.0), abs=0.05)


def test_exposure_steps_come_at_their_rate() -> None:
    cfg = CameraFaultsSection(exposure_step_ev=1.0, exposure_step_rate_hz=1.5,
                              exposure_tau_s=5.0)
    drift = PhotometricDrift(cfg, PERIOD, np.random.default_rng(5))
    ev = np.array([math.log2(drift.at(k)[0]) for k in range(10000)])  # 333 s
    jumps = int((np.abs(np.diff(ev)) > 0.5).sum())
    assert jumps == pytest.approx(1.5 * 10000 / 30, rel=0.15)


def test_exposure_of_a_frame_depends_on_its_index_alone() -> None:
    cfg = CameraFaultsSection(exposure_std_ev=0.3)
    every = PhotometricDrift(cfg, PERIOD, np.random.default_rng(6))
    some = PhotometricDrift(cfg, PERIOD, np.random.default_rng(6))
    values = [every.at(k)[0] for k in range(40)]
    assert [some.at(k)[0] for k in (0, 7, 8, 39)] == [values[k] for k in (0, 7, 8, 39)]


def test_faults_change_the_image_not_the_ground_truth(world: World) -> None:
    from fan_sim.realism.latency import PerceptionLatency, PerceptionTimer
    from fan_sim.realism.link import FrameArrivals
    from fan_sim.realism.source import RealismFrameSource
    from fan_sim.realism.timeline import Timeline

    world.reset()
    world.place_vehicle((1.5, 0.3, 4.0), yaw=math.pi / 2)
    clean = world.render()
    model = faults(read_noise_dn=4.0, full_well_e=2000.0, exposure_std_ev=0.5,
                   white_balance_std=0.1, jpeg_quality=30)
    source = RealismFrameSource(world, Timeline(world), PerceptionTimer(PerceptionLatency(0.0)),
                                FrameArrivals(world.frame_period), model)
    frame = source.next_frame(until=1.0)
    assert frame is not None and source.last is not None
    assert np.array_equal(source.last.segmentation, clean.segmentation)
    assert [t.center_px for t in source.last.truth] == [t.center_px for t in clean.truth]
    difference = np.abs(frame.image.astype(float) - clean.frame.image)
    assert difference.mean() > 2.0
