"""The app's "Auto-tune Σ": a bounded Optuna study on the loaded recording, in the background.

``AutoTune`` (no viser) observes the recording's keypoints once (the session's cached observations)
and runs ``tune.study.run_study`` with the held-out objective (no ground truth needed) in a daemon
thread, in memory (nothing written), cancellable between recordings and trials. ``AutoTunePanel``
puts it in the control panel: a trials slider, Start / Cancel, a progress bar, the best setting
beside the current one, and Apply, which moves the Σ sliders to the best setting (the usual slider
path: the estimator re-runs). Only the Kalman filters on the keypoints are tuned (kf, kf_disparity).
"""

from __future__ import annotations

import dataclasses
import logging
import math
import threading
import time
from collections.abc import Callable
from typing import Any

import numpy as np

from ..presets import MethodSpec
from ..tune.data import TuneRecording
from .config import LOG10_RANGES, EstimatorConfig
from .session import ReplaySession

log = logging.getLogger(__name__)

TRIALS_RANGE = (5, 200)
"""Bounds of the trials of one auto-tune run."""
DEFAULT_TRIALS = 40


def tunable_reason(config: EstimatorConfig) -> str | None:
    """Why ``config`` cannot be auto-tuned (None: it can)."""
    if config.method not in ("kf", "kf_disparity"):
        return f"Auto-tune runs the Kalman filters (kf, kf_disparity), not {config.method}"
    if config.observations != "keypoints" or config.anchor:
        return "Auto-tune runs on the keypoints, without anchoring"
    return None


def session_recording(session: ReplaySession, *, cancel: Callable[[], bool] | None = None) -> TuneRecording:
    """The session's keypoint observations of every readable frame, as the tuner replays them (no GT)."""
    rel, depth, vis = [], [], []
    for i in range(len(session)):
        if cancel and cancel():
            raise InterruptedError("cancelled")
        try:
            obs = session.estimator_obs(i, "keypoints")
        except Exception:  # noqa: BLE001 - a frame that cannot be read is skipped (logged by the session)
            continue
        rel.append(obs.rel)
        depth.append(obs.depth_m)
        vis.append(obs.visible)
    if not rel:
        raise ValueError("no frame of the recording could be read")
    rec = TuneRecording("loaded recording", np.array(rel), np.array(depth), np.array(vis, dtype=bool))
    if not rec.valid().any():
        raise ValueError("no keypoint is visible in any frame: nothing to tune on")
    return rec


@dataclasses.dataclass(frozen=True)
class AutoTuneStatus:
    """What the panel shows."""

    state: str
    """``idle``, ``observing``, ``running``, ``done``, ``cancelled`` or ``failed``."""
    done: int = 0
    """Trials finished."""
    total: int = 0
    best: dict[str, float] | None = None
    """``sigma0``, ``sigma_t``, ``sigma_o``, ``value`` (held-out error, m) of the best trial so far."""
    current_value: float | None = None
    """The held-out error of the setting that was current when the run started, m."""
    message: str = ""
    seconds: float = 0.0


class AutoTune:
    """One background auto-tune at a time; ``start`` while one runs cancels it first."""

    def __init__(self, session: ReplaySession, *, on_change: Callable[[AutoTuneStatus], None] | None = None) -> None:
        self._session = session
        self._on_change = on_change
        self._lock = threading.Lock()
        self._cancel = threading.Event()
        self._thread: threading.Thread | None = None
        self._status = AutoTuneStatus("idle")
        self._recording: TuneRecording | None = None

    @property
    def status(self) -> AutoTuneStatus:
        with self._lock:
            return self._status

    def _set(self, status: AutoTuneStatus) -> None:
        with self._lock:
            self._status = status
        if self._on_change is not None:
            try:
                self._on_change(status)
            except Exception:  # noqa: BLE001 - a closed client never stops the run
                log.exception("auto-tune: status update failed")

    def start(self, config: EstimatorConfig, *, trials: int = DEFAULT_TRIALS, seed: int = 0) -> None:
        """Tune Σ0, Σt, Σo of ``config`` with ``trials`` trials (clamped to ``TRIALS_RANGE``).

        Raises:
            ValueError: ``config`` cannot be tuned (``tunable_reason``).
        """
        reason = tunable_reason(config)
        if reason:
            raise ValueError(reason)
        self.cancel()
        trials = int(min(max(trials, TRIALS_RANGE[0]), TRIALS_RANGE[1]))
        self._cancel = threading.Event()
        self._thread = threading.Thread(
            target=self._run, args=(config, trials, seed, self._cancel), name="kinedepth-autotune", daemon=True
        )
        self._thread.start()

    def cancel(self, timeout: float = 5.0) -> None:
        """Stop the running study (between trials) and wait for its thread."""
        self._cancel.set()
        if self._thread is not None:
            self._thread.join(timeout)
            self._thread = None

    def wait(self, timeout: float = 120.0) -> AutoTuneStatus:
        """Block until the run ends; its last status."""
        if self._thread is not None:
            self._thread.join(timeout)
        return self.status

    def _run(self, config: EstimatorConfig, trials: int, seed: int, cancel: threading.Event) -> None:
        from ..tune.objective import make_tuned, score_recording
        from ..tune.study import optuna_module, run_study

        t0 = time.perf_counter()
        try:
            optuna = optuna_module()
            self._set(AutoTuneStatus("observing", 0, trials, message="observing the keypoints of every frame..."))
            if self._recording is None:
                self._recording = session_recording(self._session, cancel=cancel.is_set)
            rec = self._recording
            opts = (("regressor", config.regressor),) if config.method == "kf" else ()
            spec = MethodSpec(config.method, opts)
            current = {"sigma0": config.sigma0, "sigma_t": config.sigma_t, "sigma_o": config.sigma_o}
            now = score_recording(rec, make_tuned(spec, current), gt=False).heldout_m
            storage = optuna.storages.InMemoryStorage()

            def progress(done: int, total: int) -> None:
                study = optuna.load_study(study_name="kinedepth-tune:app:heldout", storage=storage)
                best = None
                if any(t.state.name == "COMPLETE" for t in study.trials):
                    b = study.best_trial
                    best = {**b.params, "value": float(b.value)}
                self._set(AutoTuneStatus("running", done, total, best, now, seconds=time.perf_counter() - t0))

            res = run_study(
                [rec],
                "app",
                trials=trials,
                seed=seed,
                storage=storage,
                extra={"app": spec},
                on_trial=progress,
                cancel=cancel.is_set,
            )
            b = res.best
            best = {k: float(b[k]) for k in ("sigma0", "sigma_t", "sigma_o")} | {"value": float(b["value"])}
            state = "cancelled" if cancel.is_set() else "done"
            done = sum(t["state"] in ("complete", "pruned") for t in res.trials)
            self._set(AutoTuneStatus(state, done, trials, best, now, seconds=time.perf_counter() - t0))
        except InterruptedError:
            self._set(AutoTuneStatus("cancelled", message="cancelled", seconds=time.perf_counter() - t0))
        except Exception as e:  # noqa: BLE001 - shown in the panel, the app goes on
            log.exception("auto-tune failed")
            msg = "cancelled before a trial finished" if cancel.is_set() else str(e)
            self._set(AutoTuneStatus("failed", message=msg, seconds=time.perf_counter() - t0))


def status_markdown(s: AutoTuneStatus, current: EstimatorConfig) -> str:
    """The panel's text: state, best found beside the current setting."""
    head = {
        "idle": "Tunes Σ0, Σt, Σo on this recording without ground truth (held-out keypoint error, docs/tuning.md).",
        "observing": s.message,
        "running": f"trial {s.done} of {s.total} ({s.seconds:.0f} s)",
        "done": f"done: {s.done} trials in {s.seconds:.0f} s",
        "cancelled": f"cancelled after {s.done} trials",
        "failed": f"**failed:** {s.message}",
    }[s.state]
    if s.best is None:
        return head
    cur = "" if s.current_value is None else f" (held-out {100 * s.current_value:.2f} cm)"
    return (
        f"{head}  \nbest: Σ0 = {s.best['sigma0']:.3g}, Σt = {s.best['sigma_t']:.3g}, Σo = {s.best['sigma_o']:.3g} "
        f"(held-out {100 * s.best['value']:.2f} cm)  \ncurrent: Σ0 = {current.sigma0:.3g}, Σt = {current.sigma_t:.3g}, "
        f"Σo = {current.sigma_o:.3g}{cur}"
    )


class AutoTunePanel:
    """The "Auto-tune Σ" folder of the control panel (``gui.Controls`` makes one)."""

    def __init__(self, server: Any, session: ReplaySession, state: Any, controls: Any) -> None:
        import viser

        gui = server.gui
        self._state = state
        self._controls = controls
        with gui.add_folder("Auto-tune Σ", expand_by_default=False):
            self.trials = gui.add_slider(
                "Trials", min=TRIALS_RANGE[0], max=TRIALS_RANGE[1], step=1, initial_value=float(DEFAULT_TRIALS)
            )
            self.start = gui.add_button("Auto-tune Σ", icon=viser.Icon.WAND)
            self.stop = gui.add_button("Cancel", icon=viser.Icon.X, visible=False)
            self.progress = gui.add_progress_bar(0.0, visible=False, animated=True)
            self.text = gui.add_markdown(status_markdown(AutoTuneStatus("idle"), state.config))
            self.apply = gui.add_button("Apply best", icon=viser.Icon.CHECK, disabled=True)
        self.tuner = AutoTune(session, on_change=self._show)
        self.start.on_click(lambda _: self._start())
        self.stop.on_click(lambda _: self.tuner.cancel())
        self.apply.on_click(lambda _: self._apply())

    def _start(self) -> None:
        v = self.trials.value
        trials = int(v) if isinstance(v, (int, float)) and math.isfinite(v) else DEFAULT_TRIALS
        try:
            self.tuner.start(self._state.config, trials=trials)
        except ValueError as e:
            self.text.content = f"**{e}**"

    def _show(self, s: AutoTuneStatus) -> None:
        running = s.state in ("observing", "running")
        self.start.visible, self.stop.visible, self.progress.visible = not running, running, running
        self.progress.value = 100.0 * s.done / s.total if s.total else 0.0
        self.apply.disabled = s.best is None or running
        self.text.content = status_markdown(s, self._state.config)

    def _apply(self) -> None:
        best = self.tuner.status.best
        if best is None:
            return
        # the sliders hold log10; assigning them runs the usual slider callbacks (the estimator re-runs)
        for handle, key in (
            (self._controls.sigma0, "sigma0"),
            (self._controls.sigma_t, "sigma_t"),
            (self._controls.sigma_o, "sigma_o"),
        ):
            lo, hi = LOG10_RANGES[key]
            handle.value = float(min(max(math.log10(best[key]), lo), hi))

    def close(self) -> None:
        """Cancel a running study."""
        self.tuner.cancel()
