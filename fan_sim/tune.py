"""`fan tune`: servo gains tuned with Optuna over a set of scenarios, per controller variant.

    [tune]
    name = "servo"
    scenarios = ["rc_car", "brick"]   # every trial runs each scenario with each seed
    seeds = [1]
    heldout_seeds = [2, 3]            # the report: the tuned variants on unseen seeds
    duration_s = 24.0
    trials = 20                       # per variant
    [objective]                       # weights of summary metrics (mean over the points)
    tracking_error_mean_m = 1.0
    [[variants]]
    name = "pid"
    set = { "servo.kind" = "pid" }
    space = { "servo.kp" = { range = [0.3, 5.0], log = true }, "servo.ki" = ... }

Each variant is one Optuna study (TPE, seeded) in `study.db` (SQLite) in the tune folder,
so `--resume` continues it. A trial's points (scenarios x seeds) run through the same
executors as sweeps; trials are asked in batches of `batch` and told in order, so the
same spec on the same code gives the same study. A trial with a failed point is told
FAIL (TPE then ignores it). A variant whose `set` or `space` names a field this fan's
scenarios do not have (e.g. `servo.feedforward` before the feed-forward servo exists) is
skipped with a message.

Writes: `<variant>_servo.toml` (the best gains as a [servo] section, the full section of
the first scenario with the tuned values), `best_servo.toml` (the variant best on the
held-out seeds), `trials.csv`, `heldout.csv`, `study.png`, `heldout.png` and `report.md`.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Annotated, Any

from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator
from tqdm import tqdm

from fan_core.follower import FollowerState
from fan_sim.scenario import Scenario
from fan_sim.sweep.executor import Executor
from fan_sim.sweep.fields import FieldPathError, set_field
from fan_sim.sweep.spec import (
    SEED_PATH,
    AxisSpec,
    Name,
    SweepError,
    apply_params,
    flatten_axes,
    format_validation,
    load_base,
    point_id,
    read_toml,
)
from fan_sim.sweep.table import COUNTED
from fan_sim.sweep.worker import PointResult, PointTask

MANIFEST = "tune.json"
STUDY_DB = "study.db"
DEFAULT_WEIGHTS = {"tracking_error_mean_m": 1.0, "lost_time_s": 0.5, "false_lock_frames": 0.05}
# The metrics the report shows beside the objective's.
REPORT_METRICS = ("tracking_error_mean_m", "following_error_mean_m", "tracking_error_p95_m",
                  "reacquired_after_max_s", "lost_time_s", "false_lock_frames", "detection_fp")
UNTUNED = "untuned"


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class TuneSection(_Strict):
    name: Name
    description: str = ""
    scenarios: list[str] = Field(min_length=1)
    seeds: list[Annotated[int, Field(ge=0)]] = Field([0], min_length=1)
    heldout_seeds: list[Annotated[int, Field(ge=0)]] = Field([1, 2], min_length=1)
    heldout_scenarios: list[str] | None = Field(None, description="default: scenarios")
    duration_s: float | None = Field(None, gt=0.0, le=3600.0)
    trials: int = Field(20, ge=1, le=10_000, description="per variant")
    startup_trials: int | None = Field(
        None, ge=1, description="random trials before TPE models (default: a third, 2-10)")
    batch: int = Field(2, ge=1, le=256, description="trials run at once")
    seed: int = Field(0, ge=0, description="the TPE sampler's seed")
    timeout_s: float = Field(900.0, gt=0.0)
    land: bool = False

    @model_validator(mode="after")
    def _heldout_differs(self) -> TuneSection:
        same = sorted(set(self.seeds) & set(self.heldout_seeds))
        if same and (self.heldout_scenarios is None
                     or set(self.heldout_scenarios) & set(self.scenarios)):
            raise ValueError(f"heldout_seeds {same} are also training seeds; held out means "
                             f"not tuned on")
        return self


class VariantSpec(_Strict):
    name: Name
    set: dict[str, Any] = Field(default_factory=dict, description="fixed fields")
    space: dict[str, AxisSpec] = Field(min_length=1, description="tuned fields")


def default_variants() -> list[dict[str, Any]]:
    kp = {"range": [0.3, 5.0], "log": True}
    return [
        {"name": "p", "set": {"servo.kind": "p"}, "space": {"servo.kp": kp}},
        {"name": "pid", "set": {"servo.kind": "pid"},
         "space": {"servo.kp": kp, "servo.ki": {"range": [0.0, 2.0]},
                   "servo.kd": {"range": [0.0, 0.5]}}},
        {"name": "p_ff", "set": {"servo.kind": "p", "servo.feedforward": True},
         "space": {"servo.kp": kp}},
    ]


class TuneSpec(_Strict):
    tune: TuneSection
    objective: dict[str, float] | None = Field(
        None, description="summary metric -> weight; default: " + json.dumps(DEFAULT_WEIGHTS))
    variants: list[VariantSpec] = Field(min_length=1)
    source: Path | None = Field(None, exclude=True)

    @property
    def where(self) -> str:
        return str(self.source) if self.source else "<tune>"


def parse_tune(data: dict[str, Any], where: str = "<tune>", source: Path | None = None
               ) -> TuneSpec:
    data = dict(data)
    if "source" in data:
        raise SweepError(f"{where}: 'source' is not a tune field")
    variants = data.get("variants", default_variants())
    if isinstance(variants, list):
        data["variants"] = [
            {**v, "space": flatten_axes(v["space"], f"{where}: variants[{i}].space"),
             "set": _flatten_set(v.get("set", {}))}
            if isinstance(v, dict) and isinstance(v.get("space"), dict) else v
            for i, v in enumerate(variants)]
    try:
        spec = TuneSpec.model_validate(data)
    except ValidationError as err:
        raise SweepError(format_validation(where, "tune file", err)) from None
    names = [v.name for v in spec.variants]
    if len(set(names)) != len(names):
        raise SweepError(f"{where}: variant names must be unique, got {names}")
    for w_key, w in (spec.objective or {}).items():
        if not math.isfinite(w):
            raise SweepError(f"{where}: objective.{w_key}: a weight is a finite number")
    if spec.objective is not None and not spec.objective:
        raise SweepError(f"{where}: [objective] is empty; give metric = weight lines")
    return spec.model_copy(update={"source": source})


def _flatten_set(node: Any, prefix: str = "") -> Any:
    if not isinstance(node, dict):
        return node
    out: dict[str, Any] = {}
    for key, value in node.items():
        path = f"{prefix}.{key}" if prefix else key
        out.update(_flatten_set(value, path) if isinstance(value, dict) else {path: value})
    return out


def load_tune(path: Path) -> TuneSpec:
    spec = parse_tune(read_toml(path, "tune"), str(path), path)
    plan(spec)  # scenarios load, fields exist: problems show before anything runs
    return spec


# -- planning ----------------------------------------------------------------------------

@dataclass
class Plan:
    bases: list[tuple[str, Scenario]]
    heldout: list[tuple[str, Scenario]]
    variants: list[VariantSpec]
    skipped: dict[str, str]  # variant -> why


def plan(spec: TuneSpec) -> Plan:
    where = spec.where
    bases = [(r, load_base(r, spec.source, f"{where}: tune.scenarios"))
             for r in spec.tune.scenarios]
    held = [(r, load_base(r, spec.source, f"{where}: tune.heldout_scenarios"))
            for r in spec.tune.heldout_scenarios] if spec.tune.heldout_scenarios else bases
    usable, skipped = [], {}
    for v in spec.variants:
        why = _unknown_field(v, bases + held)
        if why is None:
            usable.append(v)
        else:
            skipped[v.name] = why
    if not usable:
        raise SweepError(f"{where}: no variant can run: " + "; ".join(
            f"{k}: {v}" for k, v in skipped.items()))
    for v in usable:  # a value the scenario rejects is an error, not a skip
        sample = {**v.set, **{p: _low(a) for p, a in v.space.items()}}
        for ref, base in bases:
            apply_params(base, sample, f"{where}: variant {v.name}", ref)
    return Plan(bases, held, usable, skipped)


def _unknown_field(variant: VariantSpec, bases: list[tuple[str, Scenario]]) -> str | None:
    for path in [*variant.set, *variant.space]:
        for ref, base in bases:
            try:
                set_field(base.model_dump(), path, None)
            except FieldPathError as err:
                return f"{path} (scenario {ref}): {err}"
    return None


def _low(axis: AxisSpec) -> Any:
    if axis.values is not None:
        return axis.values[0]
    lo = axis.bounds[0]
    return int(lo) if axis.integer else lo


# -- running -----------------------------------------------------------------------------

@dataclass
class Objective:
    """Weighted sum of summary metrics, each the mean over a trial's points."""

    weights: dict[str, float]
    explicit: bool
    notes: list[str] = field(default_factory=list)
    settled: bool = False

    def settle(self, summary: dict[str, Any], where: str) -> None:
        """Check the weights against a real summary (once): a missing explicit key is an
        error; a missing default one is dropped (with a note)."""
        if self.settled:
            return
        from fan_sim.sweep.table import flatten_summary

        present = {k for k, v in flatten_summary(summary).items()
                   if isinstance(v, (int, float)) and not isinstance(v, bool)}
        present |= {f"{COUNTED}.{s.value}" for s in FollowerState}
        missing = [k for k in self.weights if k not in present]
        if missing and self.explicit:
            raise SweepError(f"{where}: objective metric(s) {missing} are not in the run "
                             f"summaries; numeric summary keys: {', '.join(sorted(present))}")
        for k in missing:
            self.notes.append(f"default objective metric {k!r} is not in this fan's "
                              f"summaries: left out")
            del self.weights[k]
        if not self.weights:
            raise SweepError(f"{where}: none of the objective's metrics is in the summaries; "
                             f"set [objective] weights from: {', '.join(sorted(present))}")
        self.settled = True

    def value(self, summaries: list[dict[str, Any]]) -> float:
        return sum(w * _mean(summaries, k) for k, w in self.weights.items())


def _mean(summaries: list[dict[str, Any]], key: str) -> float:
    """The metric's mean over the summaries (a table column's name: flattened keys too; a
    follower state never entered counts 0 frames)."""
    from fan_sim.sweep.table import flatten_summary

    default = 0 if key.startswith(f"{COUNTED}.") else None
    values = [flatten_summary(s).get(key, default) for s in summaries]
    numbers = [float(v) for v in values if isinstance(v, (int, float)) and not isinstance(
        v, bool) and math.isfinite(float(v))]
    return sum(numbers) / len(numbers) if numbers else math.nan


@dataclass
class TrialRun:
    """The points of one trial (or of one held-out evaluation)."""

    label: str
    params: dict[str, Any]
    tasks: list[PointTask]
    results: list[PointResult] = field(default_factory=list)

    @property
    def failed(self) -> list[PointResult]:
        return [r for r in self.results if r.status != "ok"]

    @property
    def summaries(self) -> list[dict[str, Any]]:
        return [r.summary for r in self.results if r.summary is not None]


def _tasks(spec: TuneSpec, bases: list[tuple[str, Scenario]], seeds: list[int],
           params: dict[str, Any], run_dir: Path, where: str, threads: int) -> list[PointTask]:
    tasks = []
    for ref, base in bases:
        for seed in seeds:
            values = {**params, SEED_PATH: seed}
            if spec.tune.duration_s is not None:
                values["scenario.duration_s"] = spec.tune.duration_s
            scenario = apply_params(base, values, where, ref)
            pid = point_id(scenario, spec.tune.land)
            tasks.append(PointTask.for_scenario(
                pid, scenario, run_dir / f"{ref.replace('/', '_')}-{seed}-{pid}",
                params=values, land=spec.tune.land, threads=threads))
    return tasks


def _run_all(executor: Executor, runs: list[TrialRun], bar: tqdm) -> None:
    by_dir = {t.run_dir: run for run in runs for t in run.tasks}
    for result in executor.run([t for run in runs for t in run.tasks]):
        by_dir[result.run_dir].results.append(result)
        bar.update(1)


def run_tune(spec: TuneSpec, out: Path, executor: Executor, *, resume: bool = False,
             progress: bool = True) -> Path:
    """Tune every usable variant, evaluate the best of each on the held-out seeds, write
    the files listed in the module doc; returns report.md."""
    import optuna

    the_plan = plan(spec)
    _check_out(out, resume)
    out.mkdir(parents=True, exist_ok=True)
    if spec.source is not None:
        (out / "spec.toml").write_text(spec.source.read_text(encoding="utf-8"))
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    storage = f"sqlite:///{(out / STUDY_DB).resolve()}"
    objective = Objective(dict(spec.objective or DEFAULT_WEIGHTS), spec.objective is not None)
    threads = executor.threads_per_point()
    for name, why in the_plan.skipped.items():
        print(f"fan tune: variant {name} skipped: {why}")
    per_trial = len(the_plan.bases) * len(spec.tune.seeds)
    bar = tqdm(total=per_trial * spec.tune.trials * len(the_plan.variants), unit="pt",
               desc=f"tune {spec.tune.name}", disable=not progress, dynamic_ncols=True)
    studies = {}
    with bar:
        for k, variant in enumerate(the_plan.variants):
            study = optuna.create_study(
                study_name=f"{spec.tune.name}:{variant.name}", storage=storage,
                direction="minimize", load_if_exists=True,
                sampler=optuna.samplers.TPESampler(
                    seed=spec.tune.seed + k, n_startup_trials=spec.tune.startup_trials
                    or max(2, min(10, spec.tune.trials // 3))))
            _check_objective_attr(study, objective, spec.where)
            _fail_stale(study)
            done = _trials_done(study)
            bar.update(per_trial * min(done, spec.tune.trials))
            while done < spec.tune.trials:
                n = min(spec.tune.batch, spec.tune.trials - done)
                _run_batch(spec, the_plan, variant, study, n, out, executor, objective,
                           threads, bar)
                done += n
            studies[variant.name] = study
    _write_manifest(spec, the_plan, objective, out)
    best = {name: _best_params(study) for name, study in studies.items()}
    heldout = _heldout(spec, the_plan, best, out, executor, objective, threads, progress)
    return _write_outputs(spec, the_plan, studies, best, heldout, objective, out)


def _check_out(out: Path, resume: bool) -> None:
    if out.exists() and not out.is_dir():
        raise SweepError(f"--out {out} is a file, not a folder")
    has = (out / STUDY_DB).is_file()
    if resume and not has:
        raise SweepError(f"--resume: {out} holds no study ({STUDY_DB}); run without --resume")
    if not resume and has:
        raise SweepError(f"{out} already holds a study; pass --resume to continue it, or "
                         f"--out NEW_FOLDER")
    if not resume and out.is_dir() and any(out.iterdir()):
        raise SweepError(f"--out {out} is not empty and holds no study; give a new folder")


def _check_objective_attr(study: Any, objective: Objective, where: str) -> None:
    stored = study.user_attrs.get("objective")
    if stored is not None and objective.explicit and stored != objective.weights:
        raise SweepError(f"{where}: the stored study {study.study_name} was tuned with the "
                         f"objective {stored}, this file gives {objective.weights}; use a new "
                         f"--out for a new objective")
    if stored is not None and not objective.explicit:
        objective.weights = dict(stored)  # keep the defaults the study began with
    if stored is not None:
        objective.settled = True


def _fail_stale(study: Any) -> None:
    """Trials asked but never told (a run killed outright) are failed; they do not count."""
    import optuna

    for t in study.get_trials(deepcopy=False, states=(optuna.trial.TrialState.RUNNING,)):
        study.tell(t.number, state=optuna.trial.TrialState.FAIL)


def _trials_done(study: Any) -> int:
    """Trials that count towards `trials`: completed, or failed by a failed point (a
    trial cut short by an interruption has no "error" and is asked anew)."""
    import optuna

    state = optuna.trial.TrialState
    return len([t for t in study.get_trials(deepcopy=False) if t.state is state.COMPLETE
                or (t.state is state.FAIL and "error" in t.user_attrs)])


def _suggest(trial: Any, path: str, axis: AxisSpec) -> Any:
    if axis.values is not None:
        return trial.suggest_categorical(path, axis.values)
    lo, hi = axis.bounds
    if axis.integer:
        return trial.suggest_int(path, int(lo), int(hi), log=axis.log)
    return trial.suggest_float(path, lo, hi, log=axis.log)


def _run_batch(spec: TuneSpec, the_plan: Plan, variant: VariantSpec, study: Any, n: int,
               out: Path, executor: Executor, objective: Objective, threads: int,
               bar: tqdm) -> None:
    import optuna

    trials = [study.ask() for _ in range(n)]
    runs = []
    for trial in trials:
        params = {p: _suggest(trial, p, a) for p, a in variant.space.items()}
        run_dir = out / "trials" / variant.name / f"{trial.number:04d}"
        runs.append(TrialRun(str(trial.number), params, _tasks(
            spec, the_plan.bases, list(spec.tune.seeds), {**variant.set, **params}, run_dir,
            f"{spec.where}: variant {variant.name}", threads)))
    try:
        _run_all(executor, runs, bar)
    except BaseException:  # Ctrl-C, an executor error: these trials are asked anew later
        for trial in trials:
            study.tell(trial, state=optuna.trial.TrialState.FAIL)
        raise
    for trial, run in zip(trials, runs, strict=True):
        if "objective" not in study.user_attrs and run.summaries:
            if not objective.settled:
                try:
                    objective.settle(run.summaries[0], spec.where)
                except SweepError:
                    for t in trials:
                        study.tell(t, state=optuna.trial.TrialState.FAIL)
                    raise
                for note in objective.notes:
                    bar.write(f"fan tune: {note}")
            study.set_user_attr("objective", objective.weights)
        for key in sorted({*objective.weights, *REPORT_METRICS}):
            value = _mean(run.summaries, key)
            if math.isfinite(value):
                trial.set_user_attr(key, value)
        if run.failed or "objective" not in study.user_attrs:
            errors = "; ".join(sorted({r.error or "failed" for r in run.failed}))
            trial.set_user_attr("error", errors[:500])
            study.tell(trial, state=optuna.trial.TrialState.FAIL)
            bar.write(f"fan tune: {variant.name} trial {trial.number} failed: {errors[:200]}")
        else:
            study.tell(trial, objective.value(run.summaries))


def _best_params(study: Any) -> dict[str, Any] | None:
    try:
        return dict(study.best_trial.params)
    except ValueError:  # no completed trial
        return None


def _heldout(spec: TuneSpec, the_plan: Plan, best: dict[str, dict[str, Any] | None],
             out: Path, executor: Executor, objective: Objective, threads: int,
             progress: bool) -> list[TrialRun]:
    """Each variant's best, and the scenarios' own servo, on the held-out seeds."""
    servos = {b.servo for _, b in the_plan.heldout}
    own = {f"servo.{k}": getattr(next(iter(servos)), k) for k in ("kind", "kp", "ki", "kd")} \
        if len(servos) == 1 else {}  # shown when all the scenarios share one [servo]
    runs = [TrialRun(UNTUNED, own, _tasks(spec, the_plan.heldout, list(spec.tune.heldout_seeds),
                                          {}, out / "heldout" / UNTUNED, spec.where, threads))]
    for variant in the_plan.variants:
        params = best.get(variant.name)
        if params is None:
            continue
        runs.append(TrialRun(variant.name, {**variant.set, **params}, _tasks(
            spec, the_plan.heldout, list(spec.tune.heldout_seeds), {**variant.set, **params},
            out / "heldout" / variant.name, spec.where, threads)))
    total = sum(len(r.tasks) for r in runs)
    with tqdm(total=total, unit="pt", desc="held-out seeds", disable=not progress,
              dynamic_ncols=True) as bar:
        _run_all(executor, runs, bar)
    return runs


# -- outputs -----------------------------------------------------------------------------

def servo_snippet(base: Scenario, params: dict[str, Any], comment: str) -> str:
    """The [servo] section of `base` with `params` (servo.* paths) applied, as TOML."""
    data = base.model_dump()
    for path, value in params.items():
        if path.startswith("servo."):
            set_field(data, path, value)
    lines = [f"# {line}" for line in comment.splitlines()] + ["[servo]"]
    for key, value in data["servo"].items():
        if value is not None:
            lines.append(f"{key} = {_toml_value(value)}")
    return "\n".join(lines) + "\n"


def _toml_value(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, (int, float)):
        return repr(float(f"{value:.6g}")) if isinstance(value, float) else str(value)
    return json.dumps(str(value))


def _write_manifest(spec: TuneSpec, the_plan: Plan, objective: Objective, out: Path) -> None:
    manifest = {"name": spec.tune.name, "spec": str(spec.source) if spec.source else None,
                "variants": [v.name for v in the_plan.variants], "skipped": the_plan.skipped,
                "objective": objective.weights, "notes": objective.notes,
                "study_db": STUDY_DB}
    (out / MANIFEST).write_text(json.dumps(manifest, indent=2) + "\n")


def _write_outputs(spec: TuneSpec, the_plan: Plan, studies: dict[str, Any],
                   best: dict[str, dict[str, Any] | None], heldout: list[TrialRun],
                   objective: Objective, out: Path) -> Path:
    import pandas as pd

    from fan_sim.plot.study import plot_heldout, plot_study

    first = the_plan.bases[0][1]
    variants = {v.name: v for v in the_plan.variants}
    rows = []
    for run in heldout:
        row: dict[str, Any] = {"variant": run.label}
        row.update({k: v for k, v in run.params.items() if k.startswith("servo.")})
        row.update({"points": len(run.tasks), "failed": len(run.failed),
                    "train_objective": studies[run.label].best_value
                    if run.label in studies else math.nan,
                    "heldout_objective": objective.value(run.summaries)
                    if not run.failed else math.nan})
        for key in [*objective.weights, *(m for m in REPORT_METRICS
                                          if m not in objective.weights)]:
            row[key] = _mean(run.summaries, key)
        rows.append(row)
    table = pd.DataFrame(rows)
    table = table.loc[:, table.notna().any()]  # metrics this fan does not report
    servo_cols = [c for c in table.columns if c.startswith("servo.")]
    table = table[["variant", *servo_cols, *(c for c in table.columns
                                             if c != "variant" and c not in servo_cols)]]
    table.to_csv(out / "heldout.csv", index=False)
    trials = []
    for name, study in studies.items():
        frame = study.trials_dataframe(attrs=("number", "value", "state", "params",
                                              "user_attrs"))
        frame.insert(0, "variant", name)
        trials.append(frame)
    if trials:
        pd.concat(trials, ignore_index=True).to_csv(out / "trials.csv", index=False)
    for name, params in best.items():
        if params is None:
            continue
        study = studies[name]
        comment = (f"fan tune {spec.tune.name}, variant {name}: best of {len(study.trials)} "
                   f"trials, objective {study.best_value:.4g}\n(objective: "
                   f"{_objective_text(objective)}; scenarios {', '.join(spec.tune.scenarios)}"
                   f", seeds {list(spec.tune.seeds)})")
        (out / f"{name}_servo.toml").write_text(servo_snippet(
            first, {**variants[name].set, **params}, comment))
    ranked = sorted((r for r in rows if r["variant"] in studies
                     and math.isfinite(r["heldout_objective"])),
                    key=lambda r: r["heldout_objective"])
    if ranked:
        winner = ranked[0]["variant"]
        text = (out / f"{winner}_servo.toml").read_text()
        (out / "best_servo.toml").write_text(
            f"# the best variant on the held-out seeds {list(spec.tune.heldout_seeds)}: "
            f"{winner}\n" + text)
    plot_study(out, studies=studies)
    plot_heldout(out, table, objective.weights)
    return _write_report(spec, the_plan, studies, table, objective, ranked, out)


def _objective_text(objective: Objective) -> str:
    return " + ".join(f"{w:g} x {k}" for k, w in objective.weights.items())


def _write_report(spec: TuneSpec, the_plan: Plan, studies: dict[str, Any], table: Any,
                  objective: Objective, ranked: list[dict[str, Any]], out: Path) -> Path:
    lines = [f"# Tuning `{spec.tune.name}`", ""]
    if spec.tune.description:
        lines += [spec.tune.description, ""]
    lines += [f"Objective (minimised): {_objective_text(objective)}, each metric the mean "
              f"over the points of a trial. Tuned on {', '.join(spec.tune.scenarios)} with "
              f"seeds {list(spec.tune.seeds)}; held out: "
              f"{', '.join(spec.tune.heldout_scenarios or spec.tune.scenarios)} with seeds "
              f"{list(spec.tune.heldout_seeds)}.", ""]
    for name, why in the_plan.skipped.items():
        lines += [f"- variant `{name}` was skipped: {why}"]
    for note in objective.notes:
        lines += [f"- {note}"]
    if the_plan.skipped or objective.notes:
        lines.append("")
    for name, study in studies.items():
        states = [t.state.name for t in study.trials]
        lines.append(f"- `{name}`: {states.count('COMPLETE')} trials complete, "
                     f"{states.count('FAIL')} failed; best {study.best_value:.4g} with "
                     + ", ".join(f"`{k}` = {v:.4g}" if isinstance(v, float) else f"`{k}` = {v}"
                                 for k, v in study.best_params.items())
                     if states.count("COMPLETE") else f"- `{name}`: no trial completed")
    lines += ["", "## On the held-out seeds", ""]
    columns = list(table.columns)
    lines.append("| " + " | ".join(columns) + " |")
    lines.append("|" + "---|" * len(columns))
    for _, row in table.iterrows():
        lines.append("| " + " | ".join(_cell(row[c]) for c in columns) + " |")
    lines.append("")
    if ranked:
        lines += [f"Best on the held-out seeds: `{ranked[0]['variant']}` "
                  f"([best_servo.toml](best_servo.toml)). Each variant's gains: "
                  + ", ".join(f"[{n}_servo.toml]({n}_servo.toml)" for n in studies) + ".", ""]
    lines += ["![study](study.png)", "", "![held-out](heldout.png)", ""]
    path = out / "report.md"
    path.write_text("\n".join(lines), encoding="utf-8")
    return path


def _cell(value: Any) -> str:
    if isinstance(value, float):
        return "—" if math.isnan(value) else f"{value:.4g}"
    return str(value)
