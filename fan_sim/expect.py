"""Pass/fail bounds on a run's summary: a scenario's optional `[expect]` section.

    [expect]
    tracking_error_mean_m = "<= 0.3"
    target_in_view_fraction = ">= 0.95"
    false_lock_frames = 0                 # a bare number means "== number"
    [expect.occlusion_stats]
    reacquired_after_s_max = "<= 1.0"

Each key names a numeric summary metric (docs/metrics.md); a table names a nested one.
`parse_expect` checks the section when the scenario loads (unknown names are errors that
list the known ones); `evaluate_expectations` compares a summary against the bounds;
`fan run` prints the results and exits 1 when one fails, or when the run did not
complete.

A scenario without an `[expect]` section is held to `DEFAULT_EXPECT`: a follow that
lost the target, never found it again after an occlusion or followed something else
fails, whoever wrote the scenario. An `[expect]` section replaces the defaults (an empty
one: no bounds at all).
"""

from __future__ import annotations

import math
import operator
import re
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

# Every numeric summary key a bound may name, with its unit / meaning (docs/metrics.md).
METRICS: dict[str, str] = {
    "following_error_mean_m": "m, mean distance to the target's track (the paper's)",
    "tracking_error_mean_m": "m, mean time-aligned distance to the target",
    "tracking_error_p95_m": "m, 95th percentile of the same",
    "target_in_view_fraction": "0..1, share of the visible time with the target in the image",
    "tracked_fraction": "0..1, share of the visible time with a true-positive report",
    "visible_time_s": "s, time the target was not occluded",
    "lost_time_s": "s, visible time with no target reported",
    "lost_longest_s": "s, longest such stretch",
    "detection_tp": "frames with the reported mask on the target",
    "detection_fp": "frames with the reported mask mostly elsewhere",
    "false_lock_frames": "frames with the reported mask on another object",
    "mask_iou_mean": "0..1, IoU of reported and true masks over tp frames",
    "predicted_frames": "frames commanded from the estimator's prediction, not a measurement",
    "rejected_reports": "target reports refused by the motion gate or look-alike memory",
    "frames": "frames scored",
    "follow_duration_s": "s, simulated time spent following",
    "real_time_factor": "simulated over wall time",
    "operator_clicks": "clicks of the simulated operator",
}
NESTED_METRICS: dict[str, dict[str, str]] = {
    "occlusion_stats": {
        "count": "occlusions (intervals the target was hidden by any object)",
        "never_reacquired": "occlusions after which the target was never reacquired",
        "reacquired_after_s_max": "s, worst time from visible again to reacquired (a "
                                  "never-reacquired one counts with the time it was visible)",
        "reacquired_after_s_mean": "s, mean over the reacquired ones",
    },
}

# What "followed" means when the scenario does not say: looser than the shipped
# scenarios' bounds (docs/metrics.md), with no bound on the tracking error, which depends
# on the target's speed and the controller.
DEFAULT_EXPECT: dict[str, Any] = {
    "target_in_view_fraction": ">= 0.9",
    "tracked_fraction": ">= 0.8",
    "lost_longest_s": "<= 2.0",
    "false_lock_frames": 0,
    "occlusion_stats": {"never_reacquired": 0, "reacquired_after_s_max": "<= 2.0"},
}

_OPS: dict[str, Callable[[float, float], bool]] = {
    "<=": operator.le, ">=": operator.ge, "<": operator.lt, ">": operator.gt,
    "==": operator.eq,
}
_BOUND = re.compile(r"^\s*(<=|>=|==|<|>)\s*([-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?)\s*$")


@dataclass(frozen=True)
class Expectation:
    """One bound: `metric` (dotted for nested ones) `op` `value`."""

    metric: str
    op: str
    value: float

    @property
    def text(self) -> str:
        return f"{self.metric} {self.op} {self.value:g}"


@dataclass(frozen=True)
class ExpectResult:
    metric: str
    bound: str  # e.g. "<= 0.3"
    measured: float | None  # None: not measured in this run (e.g. no occlusion)
    passed: bool

    def as_dict(self) -> dict[str, Any]:
        return {"metric": self.metric, "bound": self.bound, "measured": self.measured,
                "passed": self.passed}


def known_metrics() -> list[str]:
    """Every name a bound may use (nested ones dotted)."""
    return sorted([*METRICS, *(f"{table}.{key}" for table, keys in NESTED_METRICS.items()
                               for key in keys)])


def _parse_bound(metric: str, raw: Any) -> Expectation:
    if isinstance(raw, bool) or not isinstance(raw, (int, float, str)):
        raise ValueError(f"{metric}: a bound is a number or a string like \"<= 0.3\", "
                         f"got {raw!r}")
    if isinstance(raw, (int, float)):
        op, value = "==", float(raw)
    else:
        match = _BOUND.match(raw)
        if match is None:
            raise ValueError(f"{metric}: bound {raw!r} is not '<op> <number>' with op one "
                             f"of {', '.join(_OPS)} (e.g. \"<= 0.3\")")
        op, value = match.group(1), float(match.group(2))
    if not math.isfinite(value):
        raise ValueError(f"{metric}: bound {raw!r} must be a finite number")
    return Expectation(metric, op, value)


def parse_expect(section: Mapping[str, Any]) -> tuple[Expectation, ...]:
    """The bounds of an `[expect]` table; ValueError naming the field and the known
    metrics on an unknown name or a malformed bound."""
    out: list[Expectation] = []
    problems: list[str] = []
    for key, raw in section.items():
        if isinstance(raw, Mapping):
            keys = NESTED_METRICS.get(key)
            if keys is None:
                problems.append(f"[expect.{key}] is not a table of metrics; tables: "
                                f"{', '.join(NESTED_METRICS)}")
                continue
            for sub, sub_raw in raw.items():
                if sub not in keys:
                    problems.append(f"unknown metric '{key}.{sub}'; known in [expect.{key}]: "
                                    f"{', '.join(keys)}")
                    continue
                try:
                    out.append(_parse_bound(f"{key}.{sub}", sub_raw))
                except ValueError as err:
                    problems.append(str(err))
            continue
        if key not in METRICS:
            hint = (f" (a table: [expect.{key}])" if key in NESTED_METRICS else "")
            problems.append(f"unknown metric {key!r}{hint}; known: {', '.join(known_metrics())}")
            continue
        try:
            out.append(_parse_bound(key, raw))
        except ValueError as err:
            problems.append(str(err))
    if problems:
        raise ValueError("\n    ".join(problems))
    return tuple(out)


def _measured(summary: Mapping[str, Any], metric: str) -> float | None:
    value: Any = summary
    for part in metric.split("."):
        if not isinstance(value, Mapping) or part not in value:
            return None
        value = value[part]
    if value is None or isinstance(value, bool) or not isinstance(value, (int, float)):
        return None
    return float(value)


def evaluate_expectations(expect: tuple[Expectation, ...] | list[Expectation],
                          summary: Mapping[str, Any]) -> list[ExpectResult]:
    """Each bound against the summary; a run that did not complete adds a failed
    `completed` result. A metric the run did not measure (None, e.g. the worst
    reacquisition time of a run without occlusions) passes: bound a count too
    (`occlusion_stats.count = ">= 1"`) to insist that it happened."""
    results = []
    for e in expect:
        measured = _measured(summary, e.metric)
        passed = True if measured is None else _OPS[e.op](measured, e.value)
        results.append(ExpectResult(e.metric, f"{e.op} {e.value:g}", measured, passed))
    if not summary.get("completed", True):
        results.append(ExpectResult("completed", "== true", 0.0, False))
    return results


def expectation_summary(expect: tuple[Expectation, ...] | list[Expectation],
                        summary: Mapping[str, Any]) -> dict[str, Any]:
    """The keys a summary gains: `expectations` (each bound, measured, passed) and
    `passed` (every bound held and the run completed)."""
    results = evaluate_expectations(expect, summary)
    return {"expectations": [r.as_dict() for r in results],
            "passed": all(r.passed for r in results)}


def format_expectations(results: list[ExpectResult], failed_only: bool = False) -> str:
    """Lines for the terminal: PASS / FAIL, the bound, the measured value."""
    shown = [r for r in results if not (failed_only and r.passed)]
    if not shown:
        return ""
    width = max(len(f"{r.metric} {r.bound}") for r in shown)
    lines = []
    for r in shown:
        if r.metric == "completed":
            measured = "the run did not complete"
        elif r.measured is None:
            measured = "not measured in this run"
        else:
            measured = f"measured {r.measured:.4g}"
        lines.append(f"{'PASS' if r.passed else 'FAIL'}  {r.metric + ' ' + r.bound:<{width}}  "
                     f"{measured}")
    failed = sum(not r.passed for r in results)
    lines.append(f"expectations: {'all passed' if not failed else f'{failed} failed'} "
                 f"({len(results)} checked)")
    return "\n".join(lines)


def never_acquired_hint(summary: Mapping[str, Any], query_kind: str | None, alpha: float
                        ) -> str | None:
    """What to check when a run never acquired its target (not one frame followed while
    it was in view), or None: the bounds say that the follow failed, not why.
    `query_kind`: the target query's kind (None: no query, a human names the target)."""
    states = summary.get("follower_states") or {}
    in_view = float(summary.get("target_in_view_fraction") or 0.0)
    if not summary.get("frames") or states.get("follow", 0) > 0 or in_view <= 0.0:
        return None
    fix = {"click": "a click on the target in the reference frame",
           "box": "a box around the target in the reference frame",
           "image": "an example image of the target in this scene's light",
           "text": "a text naming the target as the descriptor knows it"}.get(
               query_kind or "", "the click or box that names the target")
    query = f"its {query_kind} query" if query_kind else "what named it"
    return (f"fan: the target was never acquired (in view {in_view:.0%} of the visible "
            f"time, not one frame followed): {query} matched nothing perception kept; "
            f"check it ({fix}), or lower [perception] alpha (now {alpha})")
