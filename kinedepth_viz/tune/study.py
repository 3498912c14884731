"""The Σ search: an Optuna study over Σ0, Σt, Σo of one method on a set of recordings (``kinedepth-viz tune``).

Each trial draws (Σ0, Σt, Σo) log-uniformly in ``RANGES`` from a seeded TPE sampler and scores the
setting recording by recording (``objective.score_recording``); after each recording it reports the
running mean over the recordings so far, and a median pruner stops a trial that is already worse than
the median of the finished ones at that recording. The study lives in a storage (a journal file by
default, ``open_storage``), so a killed run resumes: trials left ``RUNNING`` by the kill are marked
failed and the study goes on to the requested total.

Trials run in batches of the pool's workers (``eval.parallel.open_pool``: one task = one trial on one
recording). The sampler of each batch is seeded with ``seed + trials so far``, so a study that resumes
at a batch boundary draws the same settings as one that ran through, and a study depends only on its
seed, its recordings and the number of workers.

The best setting is then calibrated (``calibrate_scale``): the Kalman filter's mean depends only on
the ratios Σ0/Σo and Σt/Σo, so the held-out and GT objectives cannot see the common scale of the three;
multiplying all three by c = mean(NIS/n) leaves every prediction as it was and makes mean(NIS/n) = 1,
so the σ maps the app draws are as large as the errors. A preset whose update is not invariant to that
scale (a gate on the normalised innovation, a relative noise model) keeps the trial's own setting.

Optuna is the optional ``[tune]`` extra, imported here only (``optuna_module``).
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

from ..presets import MethodSpec
from .data import TuneRecording
from .objective import OBJECTIVES, PARAMS, RecordingScore, check_tunable, make_tuned, score_recording

__all__ = ["RANGES", "TUNE_EXTRA", "TuneResult", "calibrate_scale", "open_storage", "optuna_module", "run_study"]

TUNE_EXTRA = "needs the 'tune' extra: pip install 'kinedepth-viz[tune]'"
"""The one line of a missing ``optuna``."""

RANGES: dict[str, tuple[float, float]] = {"sigma0": (1e-4, 10.0), "sigma_t": (1e-8, 1.0), "sigma_o": (1e-6, 1.0)}
"""Log-uniform search range of each Σ (scalar variances; the paper's 1, 0.5, 0.03 are inside)."""


JOURNAL_LOCK_GRACE_S = 5
"""A journal file's lock older than this (seconds) was left by a killed run and is released."""


def optuna_module() -> Any:
    """``optuna``, or an ImportError naming the extra; its info logging is silenced (the bar says it)."""
    try:
        import optuna
    except ImportError:
        raise ImportError(f"kinedepth-viz tune {TUNE_EXTRA}") from None
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    return optuna


def open_storage(storage: Any) -> Any:
    """An Optuna storage: a database URL (``sqlite:///f.db``, ``postgresql://...``) as Optuna opens it,
    another path a journal file (``optuna.storages.journal.JournalFileBackend``), created if new; an
    object that is no path is taken to be an open storage."""
    optuna = optuna_module()
    if not isinstance(storage, (str, Path)):
        return storage  # an open Optuna storage (the app's in-memory one)
    text = str(storage)
    if "://" in text:
        return optuna.storages.RDBStorage(text)
    from optuna.storages.journal import JournalFileBackend, JournalFileSymlinkLock, JournalStorage

    path = Path(text).expanduser()
    path.parent.mkdir(parents=True, exist_ok=True)
    # a kill can leave the lock behind; a write holds it for milliseconds, so after 5 s it is stale
    lock = JournalFileSymlinkLock(str(path), grace_period=JOURNAL_LOCK_GRACE_S)
    return JournalStorage(JournalFileBackend(str(path), lock_obj=lock))


@dataclasses.dataclass(frozen=True)
class TuneResult:
    """A finished (or resumed and finished) study."""

    method: str
    objective: str
    seed: int
    recordings: tuple[str, ...]
    best: dict[str, Any]
    """``method``, ``sigma0``, ``sigma_t``, ``sigma_o``, ``value``, ``trial`` and its per-recording scores."""
    trials: tuple[dict[str, Any], ...]
    """Every trial: number, state, params, value, per-recording scores."""
    storage: str
    wall_s: float

    def to_json(self) -> dict[str, Any]:
        """The ``--json`` file."""
        return {
            "method": self.method,
            "objective": self.objective,
            "seed": self.seed,
            "recordings": list(self.recordings),
            "ranges": {k: list(v) for k, v in RANGES.items()},
            "storage": self.storage,
            "wall_s": round(self.wall_s, 2),
            "best": self.best,
            "trials": list(self.trials),
        }


def _study_name(method: str, objective: str) -> str:
    return f"kinedepth-tune:{method}:{objective}"


def _score_task(job: tuple[TuneRecording, MethodSpec]) -> RecordingScore:
    # every number of every trial, whatever the objective: the JSON shows how they agree
    rec, spec = job
    return score_recording(rec, spec, heldout=True, gt=True)


def _load_study(optuna: Any, storage: Any, label: str, name: str, attrs: Mapping[str, Any]) -> Any:
    """The study ``name`` of ``storage`` (created if the storage is empty); another study: ValueError."""
    summaries = optuna.get_all_study_summaries(storage)
    others = [s.study_name for s in summaries if s.study_name != name]
    if others:
        raise ValueError(
            f"--storage {label} holds another study ({others[0]}), not {name}: pass another --storage for this one"
        )
    study = optuna.create_study(storage=storage, study_name=name, direction="minimize", load_if_exists=True)
    for k, v in attrs.items():
        old = study.user_attrs.get(k)
        if old is None:
            study.set_user_attr(k, v)
        elif old != v:
            raise ValueError(f"--storage {label}: its study was run with {k} {old}, not {v}: pass another --storage")
    return study


def run_study(
    recordings: Sequence[TuneRecording],
    method: str,
    *,
    trials: int,
    objective: str = "heldout",
    seed: int = 0,
    storage: Any,
    pool: Any = None,
    extra: Mapping[str, MethodSpec] | None = None,
    progress: bool = False,
    on_trial: Callable[[int, int], None] | None = None,
    cancel: Callable[[], bool] | None = None,
) -> TuneResult:
    """Run (or resume) the study until it holds ``trials`` finished trials, and summarise it.

    Args:
        recordings: the observed recordings (``data.load_recording``), scored in this order.
        method: a preset ``objective.check_tunable`` accepts.
        trials: the total of finished (complete or pruned) trials wanted, counting earlier runs.
        objective: ``heldout``, ``nis`` or ``gt`` (``gt`` needs GT in every recording).
        seed: the sampler's seed.
        storage: a journal file, a database URL or an open storage (``open_storage``).
        pool: an open ``eval.parallel.open_pool`` pool (None: this process).
        extra: further presets ``method`` may name.
        progress: a tqdm bar on stderr.
        on_trial: called with (finished, total) after each trial (the app's progress bar).
        cancel: checked between recordings; True stops the study there (its trials stay in the storage).

    Raises:
        ValueError: ``trials < 1``, no recordings, a bad objective or method, ``gt`` without GT, or a
            storage holding another study. ImportError: no optuna.
    """
    from tqdm import tqdm

    from ..eval.parallel import InProcessPool

    if trials < 1:
        raise ValueError(f"trials must be >= 1, got {trials}")
    if not recordings:
        raise ValueError("no recording to tune on")
    if objective not in OBJECTIVES:
        raise ValueError(f"unknown objective {objective!r}; valid: {', '.join(OBJECTIVES)}")
    if objective == "gt":
        no_gt = [r.name for r in recordings if not r.has_gt]
        if no_gt:
            raise ValueError(f"{no_gt[0]}: no ground-truth depth, needed by --objective gt (use heldout or nis)")
    spec = check_tunable(method, extra)
    optuna = optuna_module()
    pool = InProcessPool() if pool is None else pool
    label = str(storage)
    store = open_storage(storage)
    names = [r.name for r in recordings]
    study = _load_study(
        optuna, store, label, _study_name(method, objective), {"seed": seed, "recordings": names, "method": method}
    )
    t0 = time.perf_counter()
    TS = optuna.trial.TrialState
    for tr in study.get_trials(deepcopy=False, states=(TS.RUNNING,)):
        study.tell(tr.number, state=TS.FAIL)  # left by a killed run

    def finished() -> int:
        return len(study.get_trials(deepcopy=False, states=(TS.COMPLETE, TS.PRUNED)))

    bar = tqdm(total=trials, initial=min(finished(), trials), desc=f"tune {method}", unit="trial", disable=not progress)
    try:
        while finished() < trials and not (cancel and cancel()):
            study.sampler = optuna.samplers.TPESampler(seed=seed + len(study.trials))
            study.pruner = optuna.pruners.MedianPruner(n_startup_trials=5, n_warmup_steps=0)
            batch = [study.ask() for _ in range(min(pool.workers, trials - finished()))]
            settings = [{k: t.suggest_float(k, *RANGES[k], log=True) for k in PARAMS} for t in batch]
            specs = [make_tuned(spec, s) for s in settings]
            scores: list[list[RecordingScore]] = [[] for _ in batch]
            alive = list(range(len(batch)))
            for j, rec in enumerate(recordings):
                if cancel and cancel():
                    break
                out = pool.map(_score_task, [(rec, specs[k]) for k in alive])
                still = []
                for k, sc in zip(alive, out):
                    scores[k].append(sc)
                    batch[k].set_user_attr("scores", [s.to_json() for s in scores[k]])
                    value = _mean_value(scores[k], objective)
                    if value is None:
                        study.tell(batch[k], state=TS.FAIL)
                        bar.update()
                        continue
                    batch[k].report(value, j)
                    if j + 1 < len(recordings) and batch[k].should_prune():
                        study.tell(batch[k], state=TS.PRUNED)
                        bar.update()
                        continue
                    still.append(k)
                alive = still
            if cancel and cancel():
                for k in alive:
                    study.tell(batch[k], state=TS.FAIL)
                break
            for k in alive:
                study.tell(batch[k], _mean_value(scores[k], objective))
                bar.update()
            if on_trial:
                on_trial(finished(), trials)
            done = [t for t in study.trials if t.state == TS.COMPLETE]
            if done:
                bar.set_postfix_str(f"best {study.best_value:.4g}")
    finally:
        bar.close()
    res = _summary(study, method, objective, seed, names, label, time.perf_counter() - t0)
    if objective == "nis":
        return res
    params = {k: res.best[k] for k in PARAMS}
    cal = calibrate_scale(recordings, spec, params, pool=pool)
    if cal is None:
        return dataclasses.replace(res, best={**res.best, "nis_scale": None})
    scaled, c, scores = cal
    best = {**res.best, **scaled, "nis_scale": c, "trial_params": params, "recordings": [s.to_json() for s in scores]}
    return dataclasses.replace(res, best=best, wall_s=time.perf_counter() - t0)


def calibrate_scale(
    recordings: Sequence[TuneRecording], spec: MethodSpec, params: Mapping[str, float], *, pool: Any = None
) -> tuple[dict[str, float], float, list[RecordingScore]] | None:
    """``params`` times c = mean(NIS/n), if that leaves the held-out and GT errors as they were.

    Returns:
        (the scaled Σ0, Σt, Σo, c, the scores of each recording with them), or None: no NIS, a scaled
        Σ beyond ``core.limits.MAX_VARIANCE``, or a preset whose predictions change with the scale.
    """
    from ..eval.parallel import InProcessPool

    pool = InProcessPool() if pool is None else pool
    before = pool.map(_score_task, [(r, make_tuned(spec, params)) for r in recordings])
    nis = [s.nis_per_dof for s in before]
    if any(v is None or not v > 0 for v in nis):
        return None
    c = float(sum(nis) / len(nis))
    scaled = {k: float(v) * c for k, v in params.items()}
    try:
        after = pool.map(_score_task, [(r, make_tuned(spec, scaled)) for r in recordings])
    except ValueError:  # beyond the variance limit
        return None
    for a, b in zip(after, before):
        for x, y in ((a.heldout_m, b.heldout_m), (a.scene_error_m, b.scene_error_m)):
            if (x is None) != (y is None) or (x is not None and abs(x - y) > 1e-9 * max(abs(y), 1e-12)):
                return None  # the preset's update is not invariant to the scale
    return scaled, c, after


def _mean_value(scores: Sequence[RecordingScore], objective: str) -> float | None:
    vals = [s.value(objective) for s in scores]
    if any(v is None for v in vals):
        return None
    return float(sum(vals) / len(vals))


def _last(values: Mapping[int, float]) -> float | None:
    """A pruned trial's value: the running mean it reported last."""
    return values[max(values)] if values else None


def _summary(
    study: Any, method: str, objective: str, seed: int, names: list[str], label: str, wall: float
) -> TuneResult:
    rows = []
    for t in study.trials:
        rows.append(
            {
                "number": t.number,
                "state": t.state.name.lower(),
                "params": dict(t.params),
                "value": t.value if t.value is not None else _last(t.intermediate_values),
                "recordings": t.user_attrs.get("scores", []),
            }
        )
    complete = [t for t in study.trials if t.state.name == "COMPLETE"]
    if not complete:
        raise ValueError(f"no trial of the study in {label} finished (all pruned, failed or cancelled)")
    b = study.best_trial
    best = {
        "method": method,
        **{k: b.params[k] for k in PARAMS},
        "objective": objective,
        "value": b.value,
        "trial": b.number,
        "recordings": b.user_attrs.get("scores", []),
    }
    return TuneResult(method, objective, seed, tuple(names), best, tuple(rows), label, wall)
