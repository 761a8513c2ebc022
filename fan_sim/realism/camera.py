"""Camera faults on the images the follower sees (never on the ground truth).

The rendered image stands for the scene's light on the sensor; a frame goes through:

1. motion blur: the camera moves during the exposure. The image-plane motion of the
   image centre (the interaction matrix of a point at the ground's depth) over the
   exposure is the length and direction of a line kernel, applied to the whole frame.
   Approximation: one kernel per frame (no roll or zoom blur, the depth of the image
   centre for every pixel); exact for a level camera translating and pitching/rolling.
2. exposure: a gain 2^e, e in stops a mean-reverting random walk (Ornstein-Uhlenbeck,
   sampled exactly per frame) plus sudden steps (a Poisson process), as auto-exposure
   hunts and jumps.
3. sensor noise: shot noise (Poisson, variance = signal / gain, its normal approximation)
   and Gaussian read noise, in 8-bit levels. The noise fields are random shifts of a
   seeded bank of pre-drawn normal fields (drawing a fresh field costs more than the
   rest of the models together); each frame's pixels are independent.
4. white balance: gains of red and blue against green, exp of a mean-reverting walk.
   Applied with the exposure gain, before the noise (a camera applies it after; the
   noise's scaling by a few per cent of colour gain is neglected). The gains and the blur
   commute (a per-channel scale and a spatial filter), so the code scales first.
5. 8-bit quantisation (rounding, saturating), then JPEG at a quality (OpenCV), or H.264
   at a bitrate (libx264 through PyAV, with the camera stream's settings: ultrafast,
   zerolatency, no B-frames, a key frame every `h264_gop` frames) and decoding. The
   encoder sees the frames that are rendered, stamped with their camera frame index, so
   its rate control spends the bitrate over the camera's time; when the latest-frame
   reader drops frames (latency), those are not rendered and each P-frame predicts across
   the gap: more residual in the same bits, i.e. somewhat worse artefacts than the
   camera's own stream (a conservative approximation; exact with every frame rendered).

Every random draw is seeded from the scenario's seed: the processes advance once per
camera frame (whether it is rendered or not), so a frame's exposure depends on its
index alone.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from fractions import Fraction

import cv2
import numpy as np
import numpy.typing as npt

from fan_core.geometry import quat_multiply
from fan_core.types import CameraIntrinsics, FloatArray, ImageU8, quat_to_matrix
from fan_sim.realism.config import CameraFaultsSection
from fan_sim.realism.processes import OrnsteinUhlenbeck, rotation_vector_quat
from fan_sim.world import World

Float32Image = npt.NDArray[np.float32]

# Noise bank: fields of normal draws this much larger than the frame, shifted per frame.
NOISE_FIELDS = 4
NOISE_MARGIN = 64
MIN_BLUR_PX = 0.5  # below this the kernel is a single pixel: no blur


@dataclass(frozen=True)
class CameraMotion:
    """The camera's velocity in its own frame (OpenCV axes) and the depth along its
    optical axis of the ground at the image centre (inf when it looks above it)."""

    linear: FloatArray  # m/s
    angular: FloatArray  # rad/s
    depth_m: float


def camera_motion(world: World) -> CameraMotion:
    """The camera's motion now, from the vehicle's velocity and body rates (and, on a
    gimbal, its joints' motion)."""
    body = world.vehicle_pose()
    cam = world.camera_pose()
    r_wc = quat_to_matrix(cam.quaternion)
    gyro = world.imu().gyro
    omega_w = camera_rate(world, body.quaternion, gyro)
    # The camera's own velocity: the body's plus its rotation about the lever arm.
    v_w = world.vehicle_velocity() + np.cross(quat_to_matrix(body.quaternion) @ gyro,
                                              cam.position - body.position)
    axis_z = float(r_wc[2, 2])  # world z of the optical axis
    height = float(cam.position[2])  # the ground is the plane z = 0
    depth = height / -axis_z if axis_z < -1e-6 and height > 0 else math.inf
    return CameraMotion(r_wc.T @ v_w, r_wc.T @ omega_w, depth)


def camera_rate(world: World, quaternion: FloatArray, gyro: FloatArray) -> FloatArray:
    """The camera's angular velocity (rad/s, world frame). Rigid: the body's (MuJoCo's free
    joint gives its rates in the body frame). On a gimbal the joints turn too, by their
    lag law: the camera's rotation now and a millisecond on (the body turning at its rates,
    the joints following their command) give the rate."""
    r_wb = quat_to_matrix(quaternion)
    mount, angles = world.mount, world.gimbal_angles()
    if mount.gimbal is None or angles is None:
        return r_wb @ gyro
    h = 1e-3
    q_next = quat_multiply(quaternion, rotation_vector_quat(gyro * h))
    target = mount.gimbal.command(q_next)
    tau = mount.gimbal.time_constant_s
    alpha = 1.0 if tau <= 0.0 else 1.0 - math.exp(-h / tau)
    ahead = (angles[0] + alpha * (target[0] - angles[0]),
             angles[1] + alpha * (target[1] - angles[1]))
    r_now = r_wb @ mount.rotation_in_body(quaternion, angles)
    r_next = quat_to_matrix(q_next) @ mount.rotation_in_body(q_next, ahead)
    d = r_next @ r_now.T
    return np.array([d[2, 1] - d[1, 2], d[0, 2] - d[2, 0], d[1, 0] - d[0, 1]]) / (2 * h)


def image_motion_px(motion: CameraMotion, intrinsics: CameraIntrinsics) -> FloatArray:
    """Pixel velocity (u, v per second) of the scene point at the image centre:
    x' = -vx / Z - wy, y' = -vy / Z + wx (normalised coordinates), times the focal
    length."""
    v, w, z = motion.linear, motion.angular, motion.depth_m
    inv_z = 0.0 if not math.isfinite(z) else 1.0 / z
    return np.array([intrinsics.fx * (-v[0] * inv_z - w[1]),
                     intrinsics.fy * (-v[1] * inv_z + w[0])])


def blur_kernel(displacement_px: FloatArray) -> Float32Image | None:
    """A normalised line kernel along `displacement_px` (the image motion during the
    exposure), anti-aliased by splatting points along the line bilinearly; None when the
    motion is under half a pixel."""
    length = float(np.hypot(*displacement_px))
    if length < MIN_BLUR_PX:
        return None
    half = math.ceil((length + 1) / 2)  # the splat of the line's ends stays inside
    size = 2 * half + 1
    kernel = np.zeros((size, size), dtype=np.float32)
    n = max(int(math.ceil(length * 4)), 2)
    for s in (np.arange(n) + 0.5) / n - 0.5:  # midpoints of n equal pieces of the line
        x, y = half + s * displacement_px[0], half + s * displacement_px[1]
        x0, y0 = int(math.floor(x)), int(math.floor(y))
        fx, fy = x - x0, y - y0
        kernel[y0, x0] += (1 - fx) * (1 - fy)
        kernel[y0, x0 + 1] += fx * (1 - fy)
        kernel[y0 + 1, x0] += (1 - fx) * fy
        kernel[y0 + 1, x0 + 1] += fx * fy
    kernel /= kernel.sum()
    return kernel


class PhotometricDrift:
    """Exposure (stops) and white balance (log gains of red and blue) per camera frame."""

    def __init__(self, cfg: CameraFaultsSection, period_s: float,
                 rng: np.random.Generator) -> None:
        self.cfg = cfg
        self._exposure = OrnsteinUhlenbeck(cfg.exposure_std_ev, cfg.exposure_tau_s,
                                           period_s, rng)
        self._balance = OrnsteinUhlenbeck(cfg.white_balance_std, cfg.white_balance_tau_s,
                                          period_s, rng, size=2)
        self._step_p = 1.0 - math.exp(-cfg.exposure_step_rate_hz * period_s)
        self._rng = rng
        self._steps_ev = 0.0
        self._frame = -1
        self._gains = np.ones(3, dtype=np.float32)
        self._exposure_gain = 1.0

    def at(self, k: int) -> tuple[float, Float32Image]:
        """(exposure gain, white-balance gains RGB) of camera frame k (k never goes back)."""
        if self._frame < 0:
            self._frame = k - 1
        while self._frame < k:
            self._frame += 1
            ev = float(self._exposure.step()[0])
            if self._step_p > 0.0 and self._rng.random() < self._step_p:
                # Steps keep their own sum, pulled back like the drift: auto-exposure
                # settles after a jump rather than wandering off.
                self._steps_ev += self.cfg.exposure_step_ev * (1 if self._rng.random() < 0.5
                                                               else -1)
            self._steps_ev *= self._exposure.a
            red, blue = np.exp(self._balance.step())
            self._exposure_gain = 2.0 ** (ev + self._steps_ev)
            self._gains = np.array([red, 1.0, blue], dtype=np.float32)
        return self._exposure_gain, self._gains


class SensorNoise:
    """Shot and read noise in 8-bit levels: sigma^2 = read^2 + signal / gain."""

    def __init__(self, read_dn: float, full_well_e: float | None, height: int, width: int,
                 rng: np.random.Generator) -> None:
        self.read_dn = read_dn
        # Electrons per 8-bit level: a signal of x levels holds x * gain electrons, whose
        # Poisson spread is sqrt(x * gain) electrons = sqrt(x / gain) levels.
        self.gain_e_per_dn = None if full_well_e is None else full_well_e / 255.0
        self._rng = rng
        self._bank = rng.standard_normal(
            (NOISE_FIELDS, height + NOISE_MARGIN, width + NOISE_MARGIN, 3), dtype=np.float32)
        self._shape = (height, width)

    @property
    def on(self) -> bool:
        return self.read_dn > 0.0 or self.gain_e_per_dn is not None

    def field(self) -> Float32Image:
        """A (H, W, 3) field of independent standard normal values."""
        i, dy, dx = (int(v) for v in self._rng.integers(
            (0, 0, 0), (NOISE_FIELDS, NOISE_MARGIN + 1, NOISE_MARGIN + 1)))
        h, w = self._shape
        return self._bank[i, dy:dy + h, dx:dx + w]

    def add(self, signal: Float32Image) -> ImageU8:
        """`signal` (float levels, >= 0) with its noise, rounded to 8 bits. OpenCV's
        arithmetic: one pass per step, the last one rounding and saturating."""
        field = self.field()
        if self.gain_e_per_dn is None:
            return np.asarray(cv2.addWeighted(field, self.read_dn, signal, 1.0, 0.0,
                                              dtype=cv2.CV_8U), dtype=np.uint8)
        # Shot variance signal / gain plus read variance; the signal is >= 0 (levels of a
        # uint8 image, blurred by a non-negative kernel, scaled by positive gains).
        sigma = cv2.addWeighted(signal, 1.0 / self.gain_e_per_dn, signal, 0.0,
                                self.read_dn ** 2)
        cv2.sqrt(sigma, sigma)
        cv2.multiply(sigma, field, dst=sigma)
        return np.asarray(cv2.add(signal, sigma, dtype=cv2.CV_8U), dtype=np.uint8)


def jpeg(image: ImageU8, quality: int) -> ImageU8:
    """`image` (RGB) after JPEG compression at `quality` (1-100) and decoding."""
    ok, data = cv2.imencode(".jpg", cv2.cvtColor(image, cv2.COLOR_RGB2BGR),
                            [cv2.IMWRITE_JPEG_QUALITY, int(quality)])
    if not ok:
        raise RuntimeError("OpenCV could not JPEG-encode the frame")
    decoded = cv2.imdecode(data, cv2.IMREAD_COLOR)
    if decoded is None:
        raise RuntimeError("OpenCV could not decode the JPEG it encoded")
    return np.ascontiguousarray(cv2.cvtColor(decoded, cv2.COLOR_BGR2RGB), dtype=np.uint8)


class H264Codec:
    """Frames through an H.264 encoder and decoder, as a camera link would carry them."""

    def __init__(self, width: int, height: int, bitrate_kbps: int, gop: int,
                 rate_hz: float) -> None:
        from fan_core.io.stream import open_h264_encoder, require_av

        self._av = av = require_av()
        # pts counts camera frames; a one-second VBV buffer: the rate a link of that
        # bitrate sustains.
        framerate = Fraction(rate_hz).limit_denominator(1001)
        self._encoder = open_h264_encoder(
            av, width, height, rate_hz, gop, 1 / framerate, {},
            f"min-keyint={gop}:vbv-maxrate={bitrate_kbps}:vbv-bufsize={bitrate_kbps}",
            bit_rate=bitrate_kbps * 1000)
        self._decoder = av.CodecContext.create("h264", "r")
        self._decoder.thread_count = 1
        self._last_k = -1
        self.bytes = 0  # encoded bytes so far

    def apply(self, image: ImageU8, k: int) -> ImageU8:
        """Camera frame k (RGB) after encoding and decoding."""
        frame = self._av.VideoFrame.from_ndarray(np.ascontiguousarray(image), format="rgb24")
        frame.pts = k if k > self._last_k else self._last_k + 1  # pts must increase
        self._last_k = frame.pts
        decoded = None
        for packet in self._encoder.encode(frame):
            self.bytes += packet.size
            for out in self._decoder.decode(packet):
                decoded = out
        if decoded is None:  # zerolatency, no B-frames: every frame comes out at once
            raise RuntimeError("the H.264 encoder held a frame back; it should not with "
                               "tune=zerolatency and no B-frames")
        return np.ascontiguousarray(decoded.to_ndarray(format="rgb24"), dtype=np.uint8)


class CameraFaults:
    """Every fault of `[realism.camera]` on one frame (`apply`); None when all are off
    (see `needed`)."""

    def __init__(self, cfg: CameraFaultsSection, intrinsics: CameraIntrinsics,
                 period_s: float, drift_rng: np.random.Generator,
                 noise_rng: np.random.Generator) -> None:
        self.cfg = cfg
        self.intrinsics = intrinsics
        self.exposure_s = min(cfg.exposure_s, period_s)  # cannot outlast the frame
        self.drift = PhotometricDrift(cfg, period_s, drift_rng) if self._drifts(cfg) else None
        self.noise = SensorNoise(cfg.read_noise_dn, cfg.full_well_e, intrinsics.height,
                                 intrinsics.width, noise_rng)
        self.blurred = 0  # frames that got a blur kernel
        self.h264 = (H264Codec(intrinsics.width, intrinsics.height, cfg.h264_bitrate_kbps,
                               cfg.h264_gop, 1.0 / period_s)
                     if cfg.h264_bitrate_kbps is not None else None)

    @staticmethod
    def _drifts(cfg: CameraFaultsSection) -> bool:
        return (cfg.exposure_std_ev > 0 or cfg.white_balance_std > 0
                or (cfg.exposure_step_ev > 0 and cfg.exposure_step_rate_hz > 0))

    @staticmethod
    def needed(cfg: CameraFaultsSection) -> bool:
        return (cfg.exposure_s > 0 or CameraFaults._drifts(cfg) or cfg.read_noise_dn > 0
                or cfg.full_well_e is not None or cfg.jpeg_quality is not None
                or cfg.h264_bitrate_kbps is not None)

    @property
    def wants_motion(self) -> bool:
        return self.exposure_s > 0.0

    def apply(self, image: ImageU8, k: int, motion: CameraMotion | None) -> ImageU8:
        """Camera frame k as the camera delivers it; `motion` for the blur."""
        exposure, balance = self.drift.at(k) if self.drift is not None else (1.0, None)
        gains = exposure * (balance if balance is not None else np.ones(3, np.float32))
        out = image.astype(np.float32)
        if not np.all(gains == 1.0):  # (OpenCV's float-by-scalar is 20x numpy's broadcast)
            cv2.multiply(out, (*(float(g) for g in gains), 0.0), dst=out)
        if motion is not None and self.exposure_s > 0.0:
            # After the gains: per-channel gains and a spatial filter commute.
            kernel = blur_kernel(image_motion_px(motion, self.intrinsics) * self.exposure_s)
            if kernel is not None:
                out = np.asarray(cv2.filter2D(out, -1, kernel, borderType=cv2.BORDER_REFLECT),
                                 dtype=np.float32)
                self.blurred += 1
        if self.noise.on:
            result = self.noise.add(out)
        else:
            result = np.asarray(cv2.convertScaleAbs(out), dtype=np.uint8)  # >= 0: rounds
        if self.cfg.jpeg_quality is not None:
            result = jpeg(result, self.cfg.jpeg_quality)
        if self.h264 is not None:
            result = self.h264.apply(result, k)
        return result
