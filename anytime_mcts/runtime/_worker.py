"""The worker process: plans on the predicted state while the plant executes.

:func:`worker_main` is the process (started with ``spawn``); :class:`Worker` its command
loop, which serves episodes until told to stop. Simulated clock: a :class:`PlannerSession`
in lockstep with the plant, so the run is the inline run. Real clock: a
:class:`~._deadlines.RealEpisode`, which searches until each decision's deadline less a
margin. Both clocks watch the edge in force with the same :class:`~._edges.EdgeWatch`.
"""

from __future__ import annotations

import functools
import gc
import math
import os
import signal
import sys
import traceback
from dataclasses import dataclass
from typing import Any

import numpy as np

from clocks import RealClock

from .._model import Model
from .._plant import ModelSpec
from .._spaces import Discrete
from ._channel import (
    CMD_RESET,
    CMD_STOP,
    CMD_TAKEOVER,
    REPLY_CONTINUE,
    REPLY_DECISION,
    REPLY_MISSED,
    Channel,
    Control,
    Observation,
    Reply,
    spin_then_wait,
)
from ._deadlines import Budget, RealEpisode
from ._edges import Drift, Edge
from ._estimate import Estimator
from ._parallel import Member, plan_after, planner_seed
from ._progress import show_compiles
from ._protocol import AnytimePlanner, PlannerSpec
from ._sched import die_with_parent, place_worker
from ._session import Missed, PlannerSession, first_sims

ALL_WORKERS = -1


@dataclass(frozen=True, slots=True)
class WorkerConfig:
    """Everything a worker needs, as plain data.

    Attributes:
        channel: Name of the shared-memory segment.
        state_cap: Bytes reserved for a state in an observation slot.
        model: Builds the planning model.
        planner: Builds the planner.
        worker_id: This worker's id; control messages name the worker they are for.
        scale: Plant seconds per wall second (real clock).
        origin: ``time.monotonic()`` of plant time 0 (real clock).
        period: Plant seconds per base step.
        margin: Plant seconds before a deadline at which the decision is published (the
            least, when the margin is learned).
        margin_cap: The most the learned margin may be (plant seconds); ``margin`` or less
            keeps the margin fixed.
        tolerance: Largest state difference that is not a correction (0: any difference).
        first_periods: Periods the plant waits for an episode's first decision (the
            simulated clock's first budget is that many periods of simulations).
        drift: When to cut the edge in force (None: never).
        action_dim: Components of an action (1 for a scalar or an index).
        adapt: The model's parameters fit to the plant (none: the model stays as built).
        adapt_scale: Per state component, the prediction error that counts as 1 in the fit.
        adapt_noise: The plant's actuator noise, if known (see :class:`Estimator`).
        cpus: The CPUs the worker runs on (None: the plant process's).
        nice: The niceness the worker runs at (the caller's, whatever the plant's is).
        offers: Real clock, anytime publication: before each deadline the worker offers
            the best decision it has (after :data:`~._deadlines.OFFER_AFTER` simulations for that
            deadline, a correction's re-rooted search among them) and offers it
            anew whenever the search changes its mind; the plant takes the newest offer
            when the decision itself is not there at the deadline. False: only decisions.
        member, members: This worker's place among ``members`` planning workers: it
            searches with the random stream :func:`~._parallel.planner_seed` of the
            episode's seed and its place, and follows the decision the plant merged from
            theirs (see :mod:`~._parallel`).
        plan_len: Floats of an incumbent plan the channel carries (several planning
            workers: a winner's plan reaches the others; 0: none).
    """

    channel: str
    state_cap: int
    model: ModelSpec
    planner: PlannerSpec
    worker_id: int
    scale: float
    origin: float
    period: float
    margin: float
    tolerance: float
    first_periods: float = 1.0
    drift: Drift | None = None
    action_dim: int = 1  # components of an action (the channel's width for actions)
    margin_cap: float = 0.0
    adapt: tuple[str, ...] = ()
    adapt_scale: tuple[float, ...] | None = None
    adapt_noise: float = 0.0
    cpus: tuple[int, ...] | None = None  # the worker's CPUs (None: inherited)
    nice: int = 0  # the caller's niceness, which the worker keeps
    offers: bool = True  # publish the best decision so far before each deadline
    member: int = 0  # this worker's place among the planning workers (its random stream)
    members: int = 1  # planning workers (RuntimeConfig.planners)
    plan_len: int = 0  # floats of a plan in the channel (0: no plans are handed over)

    @property
    def estimate_len(self) -> int:
        return estimate_len(self.adapt)


def estimate_len(adapt: tuple[str, ...]) -> int:
    """Floats of a reply's estimate: adoptions, their step, values, deviations (none
    without parameters to fit)."""
    return 2 + 2 * len(adapt) if adapt else 0


class _Superseded(Exception):
    """A new control message arrived: the episode in hand is over for this worker."""


class Worker:
    FIT_SLICE = 0.001  # plant seconds of a fit's slice (it ends after that iteration)

    def __init__(self, cfg: WorkerConfig, to_worker: Any, to_plant: Any) -> None:
        self.cfg = cfg
        self.channel = Channel.attach(
            cfg.channel, cfg.state_cap, cfg.action_dim, cfg.estimate_len, cfg.plan_len
        )
        self.to_worker, self.to_plant = to_worker, to_plant
        self.model: Model = cfg.model.build()  # refit by the estimator as it learns
        self.estimator = (
            Estimator(self.model, cfg.adapt, cfg.adapt_scale, cfg.adapt_noise)
            if cfg.adapt
            else None
        )
        self.adopted_step = -1  # the observed step after which the newest fit was adopted
        self.fit_time = 0.0  # the newest fit's wall time (real clock; 0 before the first)
        self.clock = RealClock(cfg.scale, cfg.origin)
        self.control_seq = 0
        self.decision_id = cfg.worker_id << 32  # ids never repeat across workers
        self.corrections = 0  # in the episode in hand
        self.preemptions = 0  # in the episode in hand
        self.seeded = 0  # in the episode in hand: re-roots from another worker's plan
        self.rate = 0.0  # simulations per plant second, measured while searching
        self.budget = Budget(self.clock)  # the real clock's, with the stalls
        self.margin = cfg.margin  # learned from the stalls, after every publication
        self._parent = os.getppid()

    def alive(self) -> bool:
        return os.getppid() == self._parent

    def new_control(self) -> bool:
        return self.channel.control.seq != self.control_seq

    def run(self) -> None:
        while True:
            if not spin_then_wait(self.new_control, self.to_worker, self.alive):
                return  # the plant's process is gone
            self.control_seq, ctl = self.channel.read_control()
            if ctl.worker not in (self.cfg.worker_id, ALL_WORKERS):
                continue
            if ctl.command == CMD_STOP:
                return
            if ctl.command in (CMD_RESET, CMD_TAKEOVER):
                self.budget.restart()
                try:
                    if ctl.real_clock:
                        RealEpisode(self, ctl).run()
                    else:
                        self._episode_sim(ctl)
                except _Superseded:
                    continue

    # -- messages --------------------------------------------------------------------------

    def observation(self, ctl: Control, step: int, wait: bool) -> Observation | None:
        """The observation of ``step`` (waiting for it if ``wait``), or None if not there yet.

        Raises _Superseded when a new control message arrived meanwhile."""
        got: list[Observation] = []

        def ready() -> bool:
            obs = self.channel.read_observation(ctl.episode, step)
            if obs is not None:
                got.append(obs)
            return obs is not None or self.new_control()

        if wait:
            if not spin_then_wait(ready, self.to_worker, self.alive):
                raise SystemExit(0)  # the plant's process is gone
        else:
            ready()
        if self.new_control():
            raise _Superseded
        return got[0] if got else None

    def reply(
        self, ctl: Control, for_step: int, kind: int, decision: Any = None,
        plan: np.ndarray | None = None, **kw: Any,
    ) -> None:  # fmt: skip
        """``plan``: with several planning workers, the one to hand the others if this
        decision wins (:func:`~._parallel.plan_after`)."""
        if decision is not None:
            self.decision_id += 1
        self.channel.send_reply(
            Reply(
                episode=ctl.episode,
                worker=self.cfg.worker_id,
                for_step=for_step,
                kind=kind,
                decision_id=self.decision_id if decision is not None else 0,
                start_step=kw.get("start", for_step),
                tau=int(decision.tau) if decision is not None else 0,
                action=_action(decision.action) if decision is not None else math.nan,
                sims=kw.get("sims", 0),
                time=self.clock.now(),
                corrections=self.corrections,
                preemptions=self.preemptions,
                stall_ms=1e3 * self.budget.stall,
                margin_ms=1e3 * self.margin if ctl.real_clock else 0.0,
                value=float(getattr(decision, "value", math.nan)),
                best=float(getattr(decision, "best", math.nan)),
                visits=int(getattr(decision, "visits", 0)),
                seeded=self.seeded,
                estimate=self._estimate(),
                plan=b"" if plan is None else plan.tobytes(),
            )
        )
        self.to_plant.release()

    def _estimate(self) -> tuple[float, ...]:
        est = self.estimator
        if est is None:
            return ()
        std = est.std
        return (
            est.adoptions, self.adopted_step, *est.values.values(), *(std[n] for n in est.names),
        )  # fmt: skip

    def shared(self, planner: Any, decision: Any = None) -> np.ndarray | None:
        """The plan this worker's decision hands the others if it wins: the simulated
        clock's :class:`~._parallel.Member` keeps it from its decision; a real-clock
        planner that has not advanced yet gives it for ``decision``. None with one
        worker."""
        if self.cfg.plan_len == 0:
            return None
        if decision is None:
            return getattr(planner, "shared", None)
        return plan_after(planner, decision)

    def planner(self, ctl: Control, model: Model | None = None) -> AnytimePlanner:
        model = self.model if model is None else model
        planner = self.cfg.planner.build(model, planner_seed(ctl.seed, self.cfg.member))
        if self.cfg.members > 1 and not ctl.real_clock:
            return Member(planner, model)  # the simulated clock follows the merge exactly
        return planner

    def learn(self, step: int, until: float) -> bool:
        """Real clock, between two slices of search: one slice of a fit (at most
        :attr:`FIT_SLICE` plant seconds, and the iteration in which they run out) if a fit
        is due or under way and the last slice took less than the time left before plant
        time ``until`` (the next deadline). True when the fit converged and was adopted
        (the worker's model is then the refit one). The fit runs in the search's own
        thread, where a pause costs the next decision some simulations and never a
        deadline (docs/runtime.md, "Design notes", for the thread and the process it was
        measured against)."""
        est = self.estimator
        if est is None or not est.due:
            return False
        now = self.clock.now
        if now() + self.fit_time * self.cfg.scale >= until:
            return False  # the next deadline is too near: fit after the next publication
        t0 = now()
        end = t0 + self.FIT_SLICE * self.cfg.scale
        refit = est.step(stop=lambda: now() >= end)
        self.fit_time = (now() - t0) / self.cfg.scale
        if refit is None:
            return False
        self.model, self.adopted_step = refit, step
        return True

    # -- simulated clock: lockstep ---------------------------------------------------------

    def _episode_sim(self, ctl: Control) -> None:
        step = ctl.step
        first = self.observation(ctl, step, wait=True)
        assert first is not None
        est = self.estimator
        session = PlannerSession(
            self.planner(ctl), self.model, ctl.sims_per_step, self.cfg.tolerance,
            self.cfg.drift, est, None if est is None else functools.partial(self.planner, ctl),
            first_sims(self.cfg.first_periods, ctl.sims_per_step),
        )  # fmt: skip
        adoptions = 0 if est is None else est.adoptions
        self.seeded = 0
        d = session.start(first.state)
        self.reply(
            ctl, step, REPLY_DECISION, d, self.shared(session.planner),
            sims=session.decision_sims,
        )  # fmt: skip
        decided = step  # the step of this worker's newest decision, until it is followed
        while True:
            step += 1
            obs = self.observation(ctl, step, wait=True)
            assert obs is not None
            if obs.done:
                return
            if decided >= 0:
                if self.cfg.members > 1 and obs.edge_id != self.decision_id:
                    # Another worker's candidate won (or the plant missed): follow it.
                    handed = self.channel.read_plan(obs.edge_id)
                    edge = Edge(_as_action(self.model, obs.applied_action), obs.edge_end - decided)
                    if not session.follow(edge, handed) and handed is not None:
                        self.seeded += 1
                decided = -1
            outcome = session.observe(obs.state)
            if est is not None and est.adoptions != adoptions:
                adoptions, self.adopted_step, self.model = est.adoptions, step, session.model
            self.corrections, self.preemptions = session.corrections, session.preemptions
            if outcome is None:
                self.reply(ctl, step, REPLY_CONTINUE)
            elif isinstance(outcome, Missed):
                self.reply(ctl, step, REPLY_MISSED)
            else:
                self.reply(
                    ctl, step, REPLY_DECISION, outcome, self.shared(session.planner),
                    sims=session.decision_sims,
                )  # fmt: skip
                decided = step


def worker_main(
    cfg: WorkerConfig, to_worker: Any, to_plant: Any, ready: Any, warm_state: Any, errors: Any
) -> None:
    """Entry point of a worker process: build, warm up (compile) on ``warm_state``, signal
    ``ready``, then serve control messages until told to stop. A failure's traceback goes
    to the plant's process through ``errors``."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the plant's process stops the workers
    die_with_parent()
    place_worker(cfg.cpus, cfg.nice)
    show_compiles()
    worker = None
    code = 0
    try:
        worker = Worker(cfg, to_worker, to_plant)
        warm = cfg.planner.build(worker.model, 0)
        warm.reset(warm_state)
        warm.improve(1)
        if warm.can_decide:  # compiles (or loads) the re-rooting kernels too
            warm.advance(warm.decide())
        if worker.estimator is not None:
            worker.estimator.warm(warm_state)
        # numba's compiled kernels leave Python objects that live as long as the process:
        # frozen, a collection sees only what the episodes make (docs/runtime.md, "Design
        # notes": a full one stalled a worker for 150-180 ms).
        gc.collect()
        gc.freeze()
        ready.set()
        worker.run()
    except (KeyboardInterrupt, SystemExit):
        pass
    except BaseException:
        try:
            errors.send(traceback.format_exc())
        except OSError:  # the plant's process is gone
            traceback.print_exc(file=sys.stderr)
        code = 1
    finally:
        if worker is not None:
            worker.channel.close()
    # Exit without the interpreter's teardown, which spends a few hundred milliseconds
    # freeing numba's and the tree's objects while the plant's process waits to stop.
    # What this process holds is released above (the shared memory) or by the kernel.
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(code)


def _as_action(model: Model, value: Any) -> Any:
    """An action as the channel carries it (floats) as the model takes it: an index of a
    discrete space is an int."""
    return int(value) if isinstance(model.action_space, Discrete) else value


def _action(action: Any) -> Any:
    """A decision's action as the channel carries it: a float, or a vector's components."""
    return float(action) if np.ndim(action) == 0 else np.asarray(action, np.float64)
