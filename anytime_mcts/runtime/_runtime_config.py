"""How the runtime runs a plant and a planner: :class:`RuntimeConfig`, checked when made."""

from __future__ import annotations

import functools
import os
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Literal

from .._config import integer, number, require
from ._estimate import Adapt
from ._sched import check_cpus

MissPolicy = Literal["hold", "noop"] | Callable[[Any], Any]
MAX_PLANNERS = 64
# The learned margin's bounds (RuntimeConfig.margin None), as shares of a period.
MARGIN_LEAST, MARGIN_MOST = 0.1, 0.5


@dataclass(frozen=True, slots=True)
class RuntimeConfig:
    """How the runtime runs a plant and a planner.

    Attributes:
        clock: ``"sim"`` (simulations gate time, deterministic) or ``"real"`` (wall time).
        sims_per_step: Simulated clock: simulations per base step.
        loop: ``"uvloop"`` or ``"asyncio"``.
        scale: Real clock: plant seconds per wall second (0.25 runs at quarter speed).
        period: Plant seconds per base step; None takes the plant's control period.
        margin: Real clock: plant seconds before a deadline at which the worker publishes.
            None learns it from the machine: at least 10% of the period, at most half of
            it, 1.25 times the margin at which the worker's recent stalls would make two
            decisions in a thousand late (:func:`~._deadlines.learned_margin`); a number
            fixes it.
        publish: Real clock: ``"anytime"`` (the worker also offers the best decision it
            has before each deadline, anew as the search changes its mind, and the plant
            takes the newest offer when the decision is not there at the deadline: a miss
            then happens only when nothing at all was published for the deadline) or
            ``"final"`` (only the decision, at the deadline minus the margin).
        miss_policy: What the plant does when no decision is ready at the end of an edge:
            ``"hold"`` the previous action one more step, ``"noop"`` (action 0 or the middle
            of the box), or a function of the previous action.
        tolerance: Largest state difference that is not a correction (0: any difference).
        preempt: Cut the edge in force when the plant's state leaves the trajectory the
            decision was planned on by more than this scaled distance (see
            :class:`~anytime_mcts.runtime.Drift`; the scale is the plant's
            ``drift_scale``). ``"auto"``: the plant's own threshold (``plant.preempt``, as
            ``anytime-mcts run --preempt auto``); None never cuts an edge.
        first_wait: Plant seconds the plant waits for the first decision of an episode
            before its step 0 (the plant does not move meanwhile), at least one period.
            ``"auto"``: the plant's longest hold (``tau_range[1]`` base steps). The
            simulated clock gives that many periods of ``sims_per_step`` simulations.
        standby: Keep a warmed-up spare worker so that a lost worker is replaced at once.
        max_steps: Cut every episode after this many base steps.
        max_restarts: Workers lost in one episode before the run fails with the last
            worker's error (:class:`WorkerLost`); a lost worker is replaced up to this often.
        adapt: Which of the model's physical parameters the worker fits to the plant as it
            runs (see :class:`~anytime_mcts.runtime.Estimator`): ``"auto"`` the model's
            default set (nothing for a model that declares no parameters, and, on the
            real clock, nothing for a model without a step kernel: a MuJoCo model's fit
            is 0.3-0.8 s of Python, longer than the time between two deadlines),
            ``"off"`` nothing, or a tuple of names. What is learned carries across the episodes of a
            run; a replacement or standby worker starts from the model as built.
        plant_cpus: The CPUs the plant's process runs on (None: as it is); see
            :mod:`~anytime_mcts.runtime._sched`, restored at :meth:`Runtime.close`.
        worker_cpus: The CPUs every worker runs on (None: the caller's).
        worker_nice: The workers' niceness (None: the caller's). At or above the caller's
            needs no right: a normal user may let the plant loop go first when every core
            searches (``planners`` as many as the cores).
        plant_nice: The plant process's niceness while the runtime is open (below 0 needs
            the right to it); the workers keep the caller's.
        realtime: Run the plant process under ``SCHED_FIFO`` while the runtime is open (the
            workers do not inherit it).
        planners: Planning workers, each searching its own tree from the same root with its
            own random stream (root parallelisation, :mod:`~anytime_mcts.runtime._parallel`);
            the plant merges their candidates at each decision point and every worker
            follows the decision. ``"auto"``: :func:`auto_planners`. With more than one, a
            lost worker is replaced in the background while the others decide (no spare is
            kept), and a simulated-clock run is the inline run with as many planners.
    """

    clock: Literal["sim", "real"] = "real"
    sims_per_step: int = 100
    loop: Literal["uvloop", "asyncio"] = "uvloop"
    scale: float = 1.0
    period: float | None = None
    margin: float | None = None
    publish: Literal["anytime", "final"] = "anytime"
    miss_policy: MissPolicy = "hold"
    tolerance: float = 0.0
    preempt: float | Literal["auto"] | None = "auto"
    first_wait: float | Literal["auto"] = "auto"
    standby: bool = True
    max_steps: int | None = None
    max_restarts: int = 3
    adapt: Adapt = "auto"
    plant_cpus: tuple[int, ...] | None = None
    worker_cpus: tuple[int, ...] | None = None
    plant_nice: int | None = None
    worker_nice: int | None = None
    realtime: bool = False
    planners: int | Literal["auto"] = 1

    def __post_init__(self) -> None:
        need = functools.partial(require, self)
        need(self.clock in ("sim", "real"), "clock", "sim, real")
        need(self.loop in ("uvloop", "asyncio"), "loop", "uvloop, asyncio")
        need(integer(self.sims_per_step, 1), "sims_per_step", "an integer >= 1")
        need(number(self.scale) and self.scale > 0, "scale", "a number > 0")
        need(
            self.period is None or (number(self.period) and self.period > 0),
            "period",
            "a number > 0 (seconds), or None",
        )
        need(
            self.margin is None or (number(self.margin) and self.margin >= 0),
            "margin",
            "a number >= 0 (seconds), or None",
        )
        need(self.publish in ("anytime", "final"), "publish", "anytime, final")
        need(number(self.tolerance) and self.tolerance >= 0, "tolerance", "a number >= 0")
        need(
            self.preempt in (None, "auto") or (number(self.preempt) and self.preempt > 0),
            "preempt",
            "auto, a number > 0, or None",
        )
        need(
            self.first_wait == "auto" or (number(self.first_wait) and self.first_wait > 0),
            "first_wait",
            "auto, or a number > 0 (seconds)",
        )
        need(self.standby in (True, False), "standby", "true or false")
        need(integer(self.max_restarts, 0), "max_restarts", "an integer >= 0")
        need(
            self.max_steps is None or integer(self.max_steps, 1),
            "max_steps",
            "an integer >= 1, or None",
        )
        need(
            callable(self.miss_policy) or self.miss_policy in ("hold", "noop"),
            "miss_policy",
            "hold, noop, a function",
        )
        need(
            self.adapt in ("auto", "off")
            or (
                isinstance(self.adapt, tuple)
                and bool(self.adapt)
                and all(isinstance(n, str) and n for n in self.adapt)
            ),
            "adapt",
            "auto, off, or a tuple of parameter names",
        )
        need(self.realtime in (True, False), "realtime", "true or false")
        need(
            self.plant_nice is None or (integer(self.plant_nice, -20) and self.plant_nice <= 19),
            "plant_nice",
            "an integer from -20 to 19, or None",
        )
        need(
            self.worker_nice is None or (integer(self.worker_nice, -20) and self.worker_nice <= 19),
            "worker_nice",
            "an integer from -20 to 19, or None",
        )
        check_cpus(self.plant_cpus, "plant_cpus")
        check_cpus(self.worker_cpus, "worker_cpus")
        need(
            self.planners == "auto"
            or (integer(self.planners, 1) and self.planners <= MAX_PLANNERS),
            "planners",
            f"an integer from 1 to {MAX_PLANNERS}, or auto",
        )


def auto_planners() -> int:
    """Planning workers for ``planners="auto"``: one per CPU this process may run on,
    less one for the plant loop and the rest of the machine, and at least one."""
    return max(1, len(os.sched_getaffinity(0)) - 1)
