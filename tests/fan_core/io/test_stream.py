"""The RTP H.264 camera stream: packetising (RFC 6184) without sockets, then encode ->
send -> receive -> decode on localhost: frames arrive, the image survives (PSNR), and
latency and frame rate stay within loose bounds (a loaded 2-core CI machine)."""

from __future__ import annotations

import json
import socket
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from fan_core.io.stream import (
    RtpDepacketizer,
    RtpPacketizer,
    StreamError,
    StreamReader,
    StreamSender,
    StreamSettings,
    is_stream_source,
    open_camera,
    read_sdp,
    split_annexb,
    stream_address,
    write_intrinsics,
    write_sdp,
)
from fan_core.io.video import LatestFrameReader
from fan_core.types import CameraIntrinsics

pytest.importorskip("av")

K = CameraIntrinsics.from_fovy(60.0, 320, 240)
BITS = 8  # frame number barcode: 8 blocks of 16x16 in the top-left corner


def _nal(kind: int, size: int, seed: int) -> bytes:
    body = np.random.default_rng(seed).integers(1, 255, size - 1, dtype=np.uint8).tobytes()
    return bytes((0x60 | kind,)) + body.replace(b"\x00", b"\x01")


def _unit(kinds_sizes: list[tuple[int, int]], seed: int = 0) -> list[bytes]:
    return [_nal(k, n, seed + i) for i, (k, n) in enumerate(kinds_sizes)]


def _annexb(nals: list[bytes]) -> bytes:
    return b"".join(b"\x00\x00\x00\x01" + n for n in nals)


@pytest.mark.parametrize("sizes", [[10], [1200], [1201], [5000], [30, 40, 3000]],
                         ids=["small", "at-mtu", "mtu+1", "fragmented", "sps-pps-idr"])
def test_access_units_survive_packetising_exactly(sizes: list[int]) -> None:
    kinds = [7, 8, 5][-len(sizes):] if len(sizes) == 3 else [5] * len(sizes)
    nals = _unit(list(zip(kinds, sizes, strict=True)))
    packets = RtpPacketizer(mtu=1200, ssrc=1, seq=65534).packets(nals, 90_000)
    assert all(len(p) <= 1200 + 12 + 2 for p in packets)
    markers = [bool(p[1] & 0x80) for p in packets]
    assert markers == [False] * (len(packets) - 1) + [True]  # marker on the last only
    rx = RtpDepacketizer()
    units = [u for u in (rx.push(p) for p in packets) if u is not None]
    assert len(units) == 1 and units[0].data == _annexb(nals) and units[0].keyframe
    assert units[0].timestamp == 90_000 and rx.lost == 0  # seq wrapped 65535 -> 0 fine


def test_a_lost_packet_drops_pictures_until_the_next_idr() -> None:
    tx, rx = RtpPacketizer(mtu=1200, ssrc=7, seq=0), RtpDepacketizer()
    stream = [_unit([(7, 20), (8, 8), (5, 4000)], 0), _unit([(1, 3000)], 10),
              _unit([(1, 3000)], 20), _unit([(7, 20), (8, 8), (5, 4000)], 30),
              _unit([(1, 500)], 40)]
    out = []
    for k, nals in enumerate(stream):
        packets = tx.packets(nals, 3000 * k)
        if k == 1:
            packets = packets[:1] + packets[2:]  # lose a fragment of the first P-frame
        out += [u for u in (rx.push(p) for p in packets) if u is not None]
    assert [u.timestamp // 3000 for u in out] == [0, 3, 4]  # 1 broken, 2 lacks its ref
    assert rx.lost == 1 and rx.dropped_units == 2


def test_joining_mid_stream_waits_for_an_idr() -> None:
    tx, rx = RtpPacketizer(ssrc=1, seq=0), RtpDepacketizer()
    got = [rx.push(p) for k, u in enumerate([[_nal(1, 100, 0)], [_nal(5, 100, 1)]])
           for p in tx.packets(u, k)]
    assert [u.keyframe for u in got if u is not None] == [True]


def test_split_annexb_reads_three_and_four_byte_start_codes() -> None:
    a, b, c = _nal(7, 5, 0), _nal(8, 4, 1), _nal(5, 50, 2)
    assert split_annexb(b"\x00\x00\x00\x01" + a + b"\x00\x00\x01" + b
                        + b"\x00\x00\x00\x01" + c) == [a, b, c]


@pytest.mark.parametrize("source,stream", [
    ("udp://127.0.0.1:5600", True), ("rtp://0.0.0.0:5601", True), ("cam.sdp", True),
    ("rtsp://10.0.0.1/cam", False), (0, False), ("video.mp4", False)])
def test_stream_sources_are_recognised(source: str | int, stream: bool) -> None:
    assert is_stream_source(source) is stream


def test_open_camera_picks_the_reader() -> None:
    assert isinstance(open_camera("udp://127.0.0.1:5600", K), StreamReader)
    reader = open_camera("video.mp4", K)
    assert type(reader) is LatestFrameReader


def test_sdp_and_intrinsics_files(tmp_path: Path) -> None:
    sdp = write_sdp(tmp_path / "camera.sdp", "127.0.0.1", 5612)
    assert read_sdp(sdp) == ("127.0.0.1", 5612) == stream_address(sdp)
    assert "a=rtpmap:96 H264/90000" in sdp.read_text()
    write_intrinsics(tmp_path / "camera.json", K)
    assert json.loads((tmp_path / "camera.json").read_text())["fx"] == pytest.approx(K.fx)
    StreamReader(sdp, K)  # the published intrinsics match
    with pytest.raises(StreamError, match="differ from the scenario's"):
        StreamReader(sdp, CameraIntrinsics.from_fovy(60.0, 640, 480))


@pytest.mark.parametrize("source", ["udp://127.0.0.1", "udp://:5600", "udp://host:99999"])
def test_bad_stream_addresses_are_refused(source: str) -> None:
    with pytest.raises(StreamError, match="udp://HOST:PORT"):
        stream_address(source)


def test_a_busy_port_is_a_clear_error() -> None:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        with pytest.raises(StreamError, match="already listening"):
            StreamReader(f"udp://127.0.0.1:{s.getsockname()[1]}", K).start()


def _barcode(image: np.ndarray, n: int) -> np.ndarray:
    out = image.copy()
    for b in range(BITS):
        out[0:16, 16 * b:16 * (b + 1)] = 255 if (n >> b) & 1 else 0
    return out


def _read_barcode(image: np.ndarray) -> int:
    return sum(1 << b for b in range(BITS) if image[8, 16 * b + 8].mean() > 128)


def _psnr(a: np.ndarray, b: np.ndarray) -> float:
    mse = float(np.mean((a.astype(float) - b.astype(float)) ** 2))
    return 10 * np.log10(255.0 ** 2 / max(mse, 1e-9))


@pytest.fixture(scope="module")
def scene_frame() -> np.ndarray:
    """A rendered frame of the default scenario from the take-off altitude (the car,
    the road and the ground texture), at the stream size."""
    from fan_sim.scenario import load_scenario
    from fan_sim.world import World

    scenario = load_scenario("rc_car")
    with World(scenario) as world:
        world.place_vehicle((0.0, 0.0, scenario.vehicle.altitude_m))
        image = world.render(segmentation=False).frame.image
    assert image.shape == (240, 320, 3)
    return image


def test_round_trip_on_localhost(scene_frame: np.ndarray) -> None:
    fps, n = 30.0, 45
    received: list[tuple[float, int, float]] = []
    sent_at: dict[int, float] = {}
    with StreamReader("udp://127.0.0.1:0", K) as reader:
        def consume() -> None:
            while (frame := reader.read(timeout_s=0.5)) is not None:
                k = _read_barcode(frame.image)
                received.append((frame.timestamp, k,
                                 _psnr(frame.image[16:], scene_frame[16:])))

        consumer = threading.Thread(target=consume)
        consumer.start()
        with StreamSender(StreamSettings(port=reader.port, fps=fps), 320, 240) as sender:
            t0 = time.monotonic()
            for k in range(n):
                # The scene shifted by k pixels: every frame differs, as in flight.
                image = _barcode(np.roll(scene_frame, k, axis=1), k)
                sent_at[k] = time.monotonic()
                sender.send(image, k / fps)
                time.sleep(max(0.0, t0 + (k + 1) / fps - time.monotonic()))
        consumer.join(5.0)
        reader.stop()
    frames = [k for _, k, _ in received]
    assert frames == sorted(frames) and len(frames) >= 0.8 * n, frames
    assert reader.grabbed >= n - 2  # the reader itself decoded (nearly) every frame
    latency = np.array([t - sent_at[k] for t, k, _ in received])
    assert np.median(latency) < 0.1 and latency.min() >= 0.0
    span = received[-1][0] - received[0][0]
    assert (len(received) - 1) / span > 0.7 * fps  # the rate is held
    # Image error: compare the unshifted frame only (the others are rolled).
    first = next((p for _, k, p in received if k == 0), None)
    assert first is not None and first > 30.0


def test_psnr_of_every_frame_on_a_rendered_scene(scene_frame: np.ndarray) -> None:
    psnr = []
    with StreamReader("udp://127.0.0.1:0", K) as reader, \
            StreamSender(StreamSettings(port=reader.port, gop=5), 320, 240) as sender:
        for k in range(12):  # IDRs and P-frames
            sender.send(scene_frame, k / 30)
            frame = reader.read(timeout_s=2.0)
            assert frame is not None, f"frame {k} did not arrive"
            psnr.append(_psnr(frame.image, scene_frame))
    assert min(psnr) > 30.0, psnr


def test_the_rtp_clock_goes_on_when_the_source_clock_goes_back(scene_frame: np.ndarray
                                                                ) -> None:
    # fan sim resets the world (t = 0) when PX4 arms; the stream must stay monotonic.
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as rx:
        rx.bind(("127.0.0.1", 0))
        rx.settimeout(2.0)
        with StreamSender(StreamSettings(port=rx.getsockname()[1]), 320, 240) as sender:
            for t in (0.0, 1 / 30, 2 / 30, 0.0, 1 / 30):
                sender.send(scene_frame, t)
        stamps = []
        for _ in range(sender.packets_sent):
            packet = rx.recv(65536)
            if packet[1] & 0x80:  # the marker: one per frame
                stamps.append(int.from_bytes(packet[4:8], "big"))
    assert np.diff(stamps).tolist() == [3000] * 4  # 90 kHz at 30 fps, no step back
