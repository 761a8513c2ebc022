"""Following metrics of P and PID against perception latency and against wind on the
default scenario: the tables in docs/realism.md (*Latency against following*, *Wind
against following*).

    python benchmarks/realism_latency_table.py [--duration S] [--jobs N]
                                               [--latencies 0,0.05,0.15,0.5,1.7]
                                               [--winds 0,3,6] [--feedforward on,off]

Each row is one closed-loop run of `rc_car` (seed 0) with one model on and every other
off, so its effect stands alone: `[realism.latency] perception` set to the latency (the
last rows repeat the slowest latency with the vehicle's command timeout raised above
it), or `[world.wind]` at the speed with Dryden gusts (blowing to the north-east).
With `--feedforward on,off` every row is flown with the servo's feedforward on and off.
Runs are deterministic: the tables are the same on any machine.
"""

from __future__ import annotations

import argparse
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from tempfile import TemporaryDirectory
from typing import Any

from fan_sim.realism.config import RealismSection
from fan_sim.runner import RunOptions, run_scenario
from fan_sim.scenario import load_scenario

LATENCIES_S = (0.0, 0.05, 0.15, 0.5, 1.7)
SLOW_TIMEOUT_S = 2.0  # > 1.7 s: the vehicle keeps the last command between results


WINDS_MPS = (0.0, 3.0, 6.0)
WIND_DIRECTION_DEG = 45.0


def run(point: tuple[str, float, float | None, float | None, float, bool]) -> dict[str, Any]:
    controller, latency, timeout, duration, wind, feedforward = point
    sc = load_scenario("rc_car")
    update: dict[str, Any] = {"realism": RealismSection(latency={"perception": latency}),
                              "servo": sc.servo.model_copy(update={"feedforward": feedforward})}
    if timeout is not None:
        update["vehicle"] = sc.vehicle.model_copy(update={"command_timeout_s": timeout})
    if wind > 0.0:
        update["world"] = sc.world.model_validate({**sc.world.model_dump(), "wind": {
            "speed_mps": wind, "direction_deg": WIND_DIRECTION_DEG, "gusts": True}})
    sc = sc.model_copy(update=update)
    with TemporaryDirectory() as out:
        result = run_scenario(sc, Path(out), RunOptions(
            controller=controller, duration_s=duration, record=False, progress=False))  # type: ignore[arg-type]
    s = result.summary
    passes = [o for o in s.get("occlusions", []) if o["end_s"] is not None]
    return {"controller": controller, "latency": latency, "timeout": timeout, "wind": wind,
            "feedforward": feedforward,
            "completed": result.completed, "following": s.get("following_error_mean_m"),
            "tracking": s.get("tracking_error_mean_m"), "p95": s.get("tracking_error_p95_m"),
            "in_view": s.get("target_in_view_fraction"), "frames": s.get("frames"),
            "reacquired": [o["reacquired_after_s"] for o in passes]}


def _row(r: dict[str, Any], by: str) -> str:
    latency = f"{r['latency'] * 1000:.0f} ms" if r["latency"] < 1 else f"{r['latency']:.1f} s"
    if r["timeout"] is not None:
        latency += f" (timeout {r['timeout']:g} s)"
    column = latency if by == "latency" else f"{r['wind']:g} m/s"
    re = ", ".join("never" if x is None else f"{x:.2f}" for x in r["reacquired"]) or "-"
    return (f"| {r['controller'].upper()} | {'on' if r['feedforward'] else 'off'} | {column} | "
            f"{r['following']:.3f} | "
            f"{r['tracking']:.3f} | {r['p95']:.3f} | {r['in_view']:.3f} | {r['frames']} | "
            f"{re} |")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--duration", type=float, default=None,
                        help="seconds of following (default: the scenario's 72 s)")
    parser.add_argument("--jobs", type=int, default=1)
    parser.add_argument("--latencies", default=",".join(f"{v:g}" for v in LATENCIES_S),
                        help="comma-separated seconds (default: %(default)s)")
    parser.add_argument("--winds", default=",".join(f"{v:g}" for v in WINDS_MPS),
                        help="comma-separated m/s, at zero latency (default: %(default)s; "
                        "empty: no wind table)")
    parser.add_argument("--feedforward", default="on",
                        help="on, off or on,off: the servo's feedforward (default: %(default)s)")
    args = parser.parse_args()
    latencies = [float(v) for v in args.latencies.split(",") if v]
    winds = [float(v) for v in args.winds.split(",") if v]
    ffs = [v.strip() == "on" for v in args.feedforward.split(",")]
    servos = [(c, ff) for c in ("p", "pid") for ff in ffs]
    points = [(c, lat, None, args.duration, 0.0, ff) for c, ff in servos for lat in latencies]
    if latencies:
        points += [(c, max(latencies), SLOW_TIMEOUT_S, args.duration, 0.0, ff)
                   for c, ff in servos]
    points += [(c, 0.0, None, args.duration, w, ff) for c, ff in servos for w in winds
               if w > 0.0 or 0.0 not in latencies]
    with ProcessPoolExecutor(args.jobs) as pool:
        rows = list(pool.map(run, points))
    header = ("following error (m) | tracking error mean (m) | p95 (m) | in view | frames | "
              "reacquired after tunnel (s) |")
    if latencies:
        print(f"| servo | feedforward | latency | {header}\n|---|---|---|---|---|---|---|---|---|")
        for r in sorted((r for r in rows if r["wind"] == 0.0 and r["latency"] in latencies),
                        key=lambda r: (r["controller"], not r["feedforward"],
                                       r["timeout"] is not None, r["latency"])):
            print(_row(r, "latency"))
    if winds:
        print(f"\n| servo | feedforward | wind | {header}\n|---|---|---|---|---|---|---|---|---|")
        for r in sorted((r for r in rows if r["latency"] == 0.0 and r["timeout"] is None
                         and (r["wind"] in winds)),
                        key=lambda r: (r["controller"], not r["feedforward"], r["wind"])):
            print(_row(r, "wind"))


if __name__ == "__main__":
    main()
