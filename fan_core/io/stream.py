"""A live camera as H.264 over RTP/UDP: the convention of PX4's Gazebo cameras and of
QGroundControl (UDP port 5600, RTP payload type 96, H264/90000, RFC 6184).

Both ends live here so that they cannot drift apart:

- `StreamSender` encodes RGB frames with libx264 (ultrafast, zerolatency: no B-frames,
  no look-ahead, one frame in, one access unit out; an IDR with SPS/PPS every `gop`
  frames, so a receiver that joins late or loses a packet recovers within a GOP) and
  sends them as RTP packets (single NAL units, FU-A fragments under `mtu`).
- `StreamReader` is a `LatestFrameReader` (the newest frame, a buffer of one) on such a
  stream: it binds the UDP port, reassembles access units at the RTP marker bit and
  decodes each one as soon as it is complete (no parser that waits for the next frame,
  so no frame of added latency), with single-threaded decoding for the same reason.
- `write_sdp` / `read_sdp` and `write_intrinsics` / `read_intrinsics`: the session
  description that other players (ffplay, VLC, GStreamer, QGroundControl) open, and the
  camera's intrinsics in a JSON file next to it (`camera.sdp` -> `camera.json`).

The packetising is written here rather than left to FFmpeg's RTP muxer and SDP demuxer:
FFmpeg's receiver probes the stream (losing the first GOP) and parses access units by
waiting for the next one's start, one frame period of latency; both ends written
against the RFC keep the stream standard and the latency at encode + decode time.

PyAV (`pip install fan[stream]`) brings FFmpeg with libx264; it is imported only when a
stream is opened.
"""

from __future__ import annotations

import json
import random
import select
import socket
import struct
import time
from collections.abc import Callable, Iterator
from dataclasses import asdict, dataclass
from fractions import Fraction
from pathlib import Path
from typing import Any
from urllib.parse import urlparse

import numpy as np

from fan_core.io.video import Capture, LatestFrameReader, Source, VideoSourceError
from fan_core.types import CameraIntrinsics

DEFAULT_HOST = "127.0.0.1"
DEFAULT_PORT = 5600  # PX4 / Gazebo / QGroundControl's video port
PAYLOAD_TYPE = 96  # the first dynamic RTP payload type, as Gazebo's camera plugin uses
CLOCK_RATE = 90_000  # RTP clock of video (RFC 3551)
_RTP_HEADER = struct.Struct("!BBHII")
_NAL_FU_A = 28
_NAL_STAP_A = 24
_NAL_IDR = 5
_NAL_SPS = 7
_RECV_BUFFER = 4 << 20  # an IDR of 640x480 is tens of packets: room for several


class StreamError(VideoSourceError):
    """The stream cannot be opened, or its settings or description are invalid."""


def require_av() -> Any:
    """PyAV, or a StreamError saying how to install it."""
    try:
        import av
    except ImportError as exc:
        raise StreamError("the RTP camera stream needs PyAV: pip install 'fan[stream]' "
                          "(or pip install av)") from exc
    return av


# ---------------------------------------------------------------------- settings, SDP


@dataclass(frozen=True)
class StreamSettings:
    """Where and how to stream. `crf`: x264's constant quality (lower: better, bigger);
    `gop`: frames between IDRs (recovery after a loss takes at most this many)."""

    host: str = DEFAULT_HOST
    port: int = DEFAULT_PORT
    fps: float = 30.0
    gop: int = 15
    crf: int = 23
    mtu: int = 1200  # RTP payload bytes; well under Ethernet/Wi-Fi's 1500 with headers

    def __post_init__(self) -> None:
        if not 1 <= self.port <= 65535:
            raise StreamError(f"stream port {self.port} is not in 1..65535")
        if not (self.fps > 0 and np.isfinite(self.fps)):
            raise StreamError(f"stream fps {self.fps} must be a positive number")
        if self.gop < 1:
            raise StreamError(f"stream gop {self.gop} must be >= 1 frame")
        if not 0 <= self.crf <= 51:
            raise StreamError(f"stream crf {self.crf} is not in x264's 0..51")
        if not 100 <= self.mtu <= 65000:
            raise StreamError(f"stream mtu {self.mtu} is not in 100..65000 bytes")

    @property
    def url(self) -> str:
        return f"udp://{self.host}:{self.port}"


def sdp_text(host: str = DEFAULT_HOST, port: int = DEFAULT_PORT) -> str:
    """The session description of a stream sent to host:port."""
    return (f"v=0\no=- 0 0 IN IP4 {host}\ns=fan camera\nc=IN IP4 {host}\nt=0 0\n"
            f"m=video {port} RTP/AVP {PAYLOAD_TYPE}\n"
            f"a=rtpmap:{PAYLOAD_TYPE} H264/{CLOCK_RATE}\n"
            f"a=fmtp:{PAYLOAD_TYPE} packetization-mode=1\n")


def write_sdp(path: Path, host: str = DEFAULT_HOST, port: int = DEFAULT_PORT) -> Path:
    path.write_text(sdp_text(host, port))
    return path


def read_sdp(path: Path) -> tuple[str, int]:
    """(host, port) of an SDP file's video stream (raises StreamError)."""
    try:
        text = path.read_text()
    except OSError as exc:
        raise StreamError(f"cannot read the stream description {path}: {exc}") from exc
    host, port = DEFAULT_HOST, None
    for line in text.splitlines():
        if line.startswith("c=IN IP4 "):
            host = line.split()[2].split("/")[0]
        elif line.startswith("m=video "):
            try:
                port = int(line.split()[1])
            except (IndexError, ValueError):
                port = None
    if port is None:
        raise StreamError(f"stream description {path} has no valid `m=video PORT ...` line; "
                          f"write it with `fan sim` or fan_core.io.stream.write_sdp")
    return host, port


def write_intrinsics(path: Path, intrinsics: CameraIntrinsics, **extra: Any) -> Path:
    """The camera's intrinsics as JSON (pixels; no distortion: a pinhole camera)."""
    path.write_text(json.dumps({**asdict(intrinsics), "distortion": [], **extra}, indent=2)
                    + "\n")
    return path


def read_intrinsics(path: Path) -> CameraIntrinsics:
    try:
        data = json.loads(path.read_text())
        return CameraIntrinsics(fx=float(data["fx"]), fy=float(data["fy"]),
                                cx=float(data["cx"]), cy=float(data["cy"]),
                                width=int(data["width"]), height=int(data["height"]))
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise StreamError(f"camera intrinsics {path}: {exc}; expected JSON with fx, fy, "
                          f"cx, cy, width, height (as `fan sim` writes)") from exc


def is_stream_source(source: Source) -> bool:
    """An RTP H.264 stream: udp://HOST:PORT, rtp://HOST:PORT or an .sdp file."""
    if isinstance(source, int):
        return False
    text = str(source)
    return text.startswith(("udp://", "rtp://")) or text.endswith(".sdp")


def stream_address(source: Source) -> tuple[str, int]:
    """(host, port) to bind for a stream source (see `is_stream_source`)."""
    text = str(source)
    if text.endswith(".sdp"):
        return read_sdp(Path(text))
    url = urlparse(text)
    try:
        port = url.port
    except ValueError:
        port = None
    if not url.hostname or port is None:
        raise StreamError(f"camera stream {text!r}: give udp://HOST:PORT (e.g. "
                          f"udp://127.0.0.1:{DEFAULT_PORT}) or the stream's .sdp file")
    return url.hostname, port


# ---------------------------------------------------------------------- RTP (RFC 6184)


def split_annexb(data: bytes) -> list[bytes]:
    """NAL units of an Annex B byte stream (start codes 00 00 01 / 00 00 00 01)."""
    nals: list[bytes] = []
    starts: list[int] = []
    i = data.find(b"\x00\x00\x01")
    while i >= 0:
        starts.append(i + 3)
        i = data.find(b"\x00\x00\x01", i + 3)
    for k, start in enumerate(starts):
        end = starts[k + 1] - 3 if k + 1 < len(starts) else len(data)
        nal = data[start:end]
        if k + 1 < len(starts) and nal.endswith(b"\x00"):
            nal = nal[:-1]  # the leading zero of the next 4-byte start code
        if nal:
            nals.append(nal)
    return nals


class RtpPacketizer:
    """Access units (lists of NAL units) -> RTP packets: single NAL unit packets, FU-A
    fragments for NALs over `mtu`; the marker bit on an access unit's last packet."""

    def __init__(self, mtu: int = 1200, ssrc: int | None = None, seq: int | None = None
                 ) -> None:
        self.mtu = mtu
        self.ssrc = random.getrandbits(32) if ssrc is None else ssrc
        self.seq = random.getrandbits(16) if seq is None else seq

    def _packet(self, payload: bytes, timestamp: int, marker: bool) -> bytes:
        header = _RTP_HEADER.pack(0x80, (0x80 if marker else 0) | PAYLOAD_TYPE,
                                  self.seq, timestamp & 0xFFFFFFFF, self.ssrc)
        self.seq = (self.seq + 1) & 0xFFFF
        return header + payload

    def packets(self, nals: list[bytes], timestamp: int) -> list[bytes]:
        out: list[bytes] = []
        for k, nal in enumerate(nals):
            last_nal = k == len(nals) - 1
            if len(nal) <= self.mtu:
                out.append(self._packet(nal, timestamp, last_nal))
                continue
            indicator = (nal[0] & 0xE0) | _NAL_FU_A
            kind = nal[0] & 0x1F
            body = nal[1:]
            step = self.mtu - 2
            for start in range(0, len(body), step):
                first, last = start == 0, start + step >= len(body)
                fu_header = (0x80 if first else 0) | (0x40 if last else 0) | kind
                out.append(self._packet(bytes((indicator, fu_header)) + body[start:start + step],
                                        timestamp, last_nal and last))
        return out


@dataclass
class AccessUnit:
    data: bytes  # Annex B: what the decoder takes as one packet
    timestamp: int  # RTP, 90 kHz
    keyframe: bool


class RtpDepacketizer:
    """RTP packets -> complete access units (at the marker bit, or when the timestamp
    changes). After a lost packet the access unit is dropped and so is everything up to
    the next IDR: the decoder never sees a picture with missing references."""

    def __init__(self) -> None:
        self._nals: list[bytes] = []
        self._fu: bytearray | None = None
        self._timestamp: int | None = None
        self._seq: int | None = None
        self._broken = False
        self._need_keyframe = True  # joined mid-stream: wait for an IDR
        self.packets = 0
        self.lost = 0
        self.dropped_units = 0

    def push(self, packet: bytes) -> AccessUnit | None:
        if len(packet) < _RTP_HEADER.size:
            return None
        flags, marker_pt, seq, timestamp, _ = _RTP_HEADER.unpack_from(packet)
        if flags >> 6 != 2 or marker_pt & 0x7F != PAYLOAD_TYPE:
            return None  # not RTP version 2 of our payload type
        offset = _RTP_HEADER.size + 4 * (flags & 0x0F)
        if flags & 0x10:  # a header extension: skip it
            if len(packet) < offset + 4:
                return None
            offset += 4 + 4 * struct.unpack_from("!H", packet, offset + 2)[0]
        payload = packet[offset:]
        if flags & 0x20 and payload:  # padding
            payload = payload[:-payload[-1]]
        self.packets += 1
        done: AccessUnit | None = None
        if self._timestamp is not None and timestamp != self._timestamp and self._nals:
            done = self._finish()  # the previous unit's marker packet was lost
        if self._seq is not None and seq != (self._seq + 1) & 0xFFFF:
            self.lost += (seq - self._seq - 1) & 0xFFFF
            self._broken = True
        self._seq = seq
        self._timestamp = timestamp
        self._add(payload)
        if marker_pt & 0x80:
            unit = self._finish()
            return unit if unit is not None else done
        return done

    def _add(self, payload: bytes) -> None:
        if not payload:
            return
        kind = payload[0] & 0x1F
        if kind == _NAL_FU_A and len(payload) > 2:
            start, end = payload[1] & 0x80, payload[1] & 0x40
            if start:
                self._fu = bytearray(((payload[0] & 0xE0) | (payload[1] & 0x1F),))
            if self._fu is None:
                self._broken = True  # a fragment without its start
                return
            self._fu += payload[2:]
            if end:
                self._nals.append(bytes(self._fu))
                self._fu = None
        elif kind == _NAL_STAP_A:
            i = 1
            while i + 2 <= len(payload):
                size = struct.unpack_from("!H", payload, i)[0]
                self._nals.append(payload[i + 2:i + 2 + size])
                i += 2 + size
        elif 1 <= kind <= 23:
            self._nals.append(payload)

    def _finish(self) -> AccessUnit | None:
        nals, broken, timestamp = self._nals, self._broken or self._fu is not None, \
            self._timestamp or 0
        self._nals, self._fu, self._broken = [], None, False
        keyframe = any(n[0] & 0x1F in (_NAL_IDR, _NAL_SPS) for n in nals)
        if broken:
            self._need_keyframe = True
        if broken or (self._need_keyframe and not keyframe):
            self.dropped_units += 1
            return None
        self._need_keyframe = False
        return AccessUnit(b"".join(b"\x00\x00\x00\x01" + n for n in nals), timestamp, keyframe)


# ---------------------------------------------------------------------- sender


def open_h264_encoder(av: Any, width: int, height: int, fps: float, gop: int,
                      time_base: Fraction, rate: dict[str, str], x264_params: str = "",
                      bit_rate: int | None = None) -> Any:
    """An open libx264 encoder as a camera link runs it: ultrafast, zerolatency, no
    B-frames (every frame comes out at once), a key frame every `gop` frames, one thread
    (sliced or frame threads add latency, and one thread gives the same bits on every
    run). The rate control: `rate` options (`crf`), or `bit_rate` (bit/s) with the VBV
    settings in `x264_params`."""
    if width % 2 or height % 2 or width < 16 or height < 16:
        raise StreamError(f"H.264 (yuv420p) needs an even frame size of at least 16x16; "
                          f"the camera is {width}x{height}: change [camera] width/height")
    ctx = av.CodecContext.create("libx264", "w")
    ctx.width, ctx.height, ctx.pix_fmt = width, height, "yuv420p"
    ctx.time_base = time_base
    ctx.framerate = Fraction(fps).limit_denominator(1001)
    if bit_rate is not None:
        ctx.bit_rate = bit_rate
    ctx.thread_count = 1
    params = f"keyint={gop}" + (f":{x264_params}" if x264_params else "")
    ctx.options = {"preset": "ultrafast", "tune": "zerolatency", "g": str(gop), "bf": "0",
                   **rate, "x264-params": params}
    ctx.open()
    return ctx


class StreamSender:
    """Encodes RGB frames (H, W, 3 uint8) and sends them to `settings.host:port`.

        with StreamSender(StreamSettings(), 320, 240) as sender:
            sender.send(image, t)        # t: the frame's time, s (sets its RTP timestamp)
    """

    def __init__(self, settings: StreamSettings, width: int, height: int) -> None:
        self.settings = settings
        self.width, self.height = width, height
        self.frames = 0
        self.bytes_sent = 0
        self.packets_sent = 0
        self.encode_s = 0.0  # CPU time spent encoding (process time, all threads)
        self._av = require_av()
        self._ctx = open_h264_encoder(self._av, width, height, settings.fps, settings.gop,
                                      Fraction(1, CLOCK_RATE), {"crf": str(settings.crf)},
                                      "repeat-headers=1")
        self._packetizer = RtpPacketizer(settings.mtu)
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._dest = (settings.host, settings.port)
        self._t0: float | None = None
        self._last_pts: int | None = None

    def send(self, image: np.ndarray, t: float) -> int:
        """Encode and send one frame taken at time `t` (s); returns the bytes sent."""
        if image.shape != (self.height, self.width, 3) or image.dtype != np.uint8:
            raise StreamError(f"frame of shape {image.shape} {image.dtype}; the stream is "
                              f"{self.width}x{self.height} RGB uint8")
        if self._t0 is None:
            self._t0 = t
        pts = int(round((t - self._t0) * CLOCK_RATE))
        if self._last_pts is not None and pts <= self._last_pts:
            # The source's clock went back (a world reset): the stream's goes on.
            pts = self._last_pts + int(round(CLOCK_RATE / self.settings.fps))
            self._t0 = t - pts / CLOCK_RATE
        self._last_pts = pts
        cpu = time.process_time()
        frame = self._av.VideoFrame.from_ndarray(np.ascontiguousarray(image), format="rgb24")
        frame.pts = pts
        frame.time_base = Fraction(1, CLOCK_RATE)
        packets = self._ctx.encode(frame)
        self.encode_s += time.process_time() - cpu
        sent = 0
        for packet in packets:
            for rtp in self._packetizer.packets(split_annexb(bytes(packet)), pts):
                try:
                    sent += self._sock.sendto(rtp, self._dest)
                except OSError:
                    pass  # nobody listening (ICMP refused) or a full buffer: UDP drops
                self.packets_sent += 1
        self.frames += 1
        self.bytes_sent += sent
        return sent

    def close(self) -> None:
        self._sock.close()

    def __enter__(self) -> StreamSender:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


# ---------------------------------------------------------------------- receiver


class StreamCapture(Capture):
    """Receives and decodes an RTP H.264 stream on a bound UDP socket (the `Capture` a
    `StreamReader` grabs from). `grab()` returns False once `should_stop()` is true."""

    def __init__(self, host: str, port: int, should_stop: Callable[[], bool],
                 poll_s: float = 0.1) -> None:
        av = require_av()
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self._sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, _RECV_BUFFER)
            self._sock.bind((host, port))
        except OSError as exc:
            self._sock.close()
            raise StreamError(f"cannot receive the camera stream on UDP {host}:{port} ({exc}); "
                              f"is another player or fan run already listening there?") from exc
        self._sock.setblocking(False)
        self.port: int = self._sock.getsockname()[1]  # the one bound (port 0: a free one)
        self._decoder = av.CodecContext.create("h264", "r")
        self._decoder.thread_count = 1  # frame threads would hold frames back
        self._depacketizer = RtpDepacketizer()
        self._should_stop = should_stop
        self._poll_s = poll_s
        self._pending: list[tuple[np.ndarray, int]] = []
        self._image: np.ndarray | None = None
        self._timestamp = 0
        self.decode_errors = 0
        self._unit_stream = self._units()

    @property
    def depacketizer(self) -> RtpDepacketizer:
        return self._depacketizer

    def _units(self) -> Iterator[AccessUnit]:
        while not self._should_stop():
            ready, _, _ = select.select([self._sock], [], [], self._poll_s)
            if not ready:
                continue
            while True:
                try:
                    packet = self._sock.recv(65536)
                except BlockingIOError:
                    break
                unit = self._depacketizer.push(packet)
                if unit is not None:
                    yield unit

    def grab(self) -> bool:
        av = require_av()
        while not self._pending:
            unit = next(self._unit_stream, None)
            if unit is None:
                return False
            try:
                frames = self._decoder.decode(av.Packet(unit.data))
            except av.error.FFmpegError:
                self.decode_errors += 1
                continue
            self._pending.extend((f.to_ndarray(format="bgr24"), unit.timestamp) for f in frames)
        self._image, self._timestamp = self._pending.pop(0)
        return True

    def retrieve(self) -> tuple[bool, np.ndarray | None]:
        return self._image is not None, self._image

    def get(self, prop: int) -> float:
        return 1000.0 * self._timestamp / CLOCK_RATE  # CAP_PROP_POS_MSEC: the RTP time

    def release(self) -> None:
        self._sock.close()


class StreamReader(LatestFrameReader):
    """`LatestFrameReader` on an RTP H.264 stream: `udp://HOST:PORT` (bind that address),
    `rtp://HOST:PORT` or a `.sdp` file. Frames are stamped with `clock()` on arrival.
    With an .sdp whose `.json` intrinsics sit beside it, those must match `intrinsics`."""

    def __init__(self, source: Source, intrinsics: CameraIntrinsics, **kwargs: Any) -> None:
        super().__init__(source, intrinsics, **kwargs)
        self.host, self.port = stream_address(source)
        self.capture: StreamCapture | None = None
        published = Path(str(source)).with_suffix(".json") if str(source).endswith(".sdp") \
            else None
        if published is not None and published.is_file():
            check_intrinsics(read_intrinsics(published), intrinsics, str(published))

    def _open_capture(self) -> Capture:
        self.capture = StreamCapture(self.host, self.port, self._stop.is_set)
        self.port = self.capture.port
        return self.capture


def check_intrinsics(published: CameraIntrinsics, configured: CameraIntrinsics,
                     where: str) -> None:
    """The stream's published intrinsics agree with the configured ones (1 % / 1 px)."""
    if (published.width, published.height) != (configured.width, configured.height) \
            or abs(published.fx - configured.fx) > 0.01 * configured.fx \
            or abs(published.cx - configured.cx) > 1.0 or abs(published.cy - configured.cy) > 1.0:
        raise StreamError(
            f"the stream's intrinsics ({where}: {published.width}x{published.height}, "
            f"fx {published.fx:.1f}) differ from the scenario's [camera] "
            f"({configured.width}x{configured.height}, fx {configured.fx:.1f}); use the "
            f"scenario the simulator runs, or set [camera] to the published values")


def open_camera(source: Source, intrinsics: CameraIntrinsics, **kwargs: Any
                ) -> LatestFrameReader:
    """The reader for a camera source: a `StreamReader` for RTP streams, else OpenCV's."""
    if is_stream_source(source):
        return StreamReader(source, intrinsics, **kwargs)
    return LatestFrameReader(source, intrinsics, **kwargs)
