"""The worker process: plans on the predicted state while the plant executes.

A module-level function with a command loop (started with ``spawn``). Simulated clock: a
:class:`PlannerSession` in lockstep with the plant, so the run is the inline run. Real clock:
search until each decision's deadline minus a margin, publish, advance, and re-root
whenever an observation differs from the prediction or the plant re-timed an edge. Both
clocks watch the edge in force with the same :class:`EdgeWatch`: a correction re-predicts
the end of the edge, a drift past the threshold cuts it (the next decision starts at the
next tick, searched from the observed state).
"""

from __future__ import annotations

import contextlib
import ctypes
import dataclasses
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
    REPLY_OFFER,
    Channel,
    Control,
    Observation,
    Reply,
    spin_then_wait,
)
from ._estimate import Estimator
from ._parallel import Member, plan_after, planner_seed, seed
from ._progress import show_compiles
from ._protocol import AnytimePlanner, PlannerSpec, edge_key
from ._sched import place_worker
from ._session import Drift, EdgeWatch, HoldCap, Missed, PlannerSession, predict

ALL_WORKERS = -1
OFFER_AFTER = 8  # simulations for a target (corrections re-root, not reset) before an offer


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
        drift: When to cut the edge in force (None: never).
        action_dim: Components of an action (1 for a scalar or an index).
        adapt: The model's parameters fit to the plant (none: the model stays as built).
        adapt_scale: Per state component, the prediction error that counts as 1 in the fit.
        adapt_noise: The plant's actuator noise, if known (see :class:`Estimator`).
        cpus: The CPUs the worker runs on (None: the plant process's).
        nice: The niceness the worker runs at (the caller's, whatever the plant's is).
        offers: Real clock, anytime publication: before each deadline the worker offers
            the best decision it has (after :data:`OFFER_AFTER` simulations for that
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


class _Deadline:
    """Budget: stop at a plant time (``deadline``, set before every search slice).

    It also keeps the worker's stalls: the gaps between two of its checks, each of which
    covers one chunk of simulations and everything the worker does between two slices
    (reading observations, re-rooting, deciding, compacting, growing the tree), and the
    time the process was not running at all (another process had the core). ``stall`` is
    the worst in the episode; ``gaps`` the last :attr:`GAPS` of them, whatever the episode.
    """

    GAPS = 2048  # about a second of searching in chunks of half a millisecond

    def __init__(self, clock: RealClock) -> None:
        self.clock, self.deadline = clock, 0.0
        self.last = clock.now()
        self.stall = 0.0
        self._gaps = np.zeros(self.GAPS)
        self._count = 0
        self._skip = False  # the next gap follows a publication: not one a deadline meets

    def restart(self) -> None:
        """Start measuring stalls anew (an episode begins); the gaps stay, as the load of
        the machine does."""
        self.last, self.stall = self.clock.now(), 0.0

    @property
    def gaps(self) -> np.ndarray:
        return self._gaps[: min(self._count, self.GAPS)]

    def published(self) -> None:
        """A decision was just published: the work that follows it (advancing the tree to
        the decision's end, compacting) comes right after a deadline, never across one, so
        the gap it makes is a stall but not one the margin must cover."""
        self._skip = True

    def exhausted(self, simulations: int) -> bool:
        now = self.clock.now()
        gap = now - self.last
        if gap > self.stall:
            self.stall = gap
        if self._skip:
            self._skip = False
        else:
            self._gaps[self._count % self.GAPS] = gap
            self._count += 1
        self.last = now
        return now >= self.deadline


def learned_margin(gaps: np.ndarray, least: float, most: float, share: float = 0.002) -> float:
    """How long before its deadline a decision is published (plant seconds): 1.25 times
    the margin ``m`` at which the stalls ``gaps`` would make at most ``share`` of the
    decisions late, within [``least``, ``most``].

    A deadline falls at a uniform point of the searching time, so inside a stall of length
    ``g`` with chance ``g / total``; the publication is then late past the margin if the
    deadline was in the stall's first ``g - m``. The chance of a late decision is so
    ``sum(max(g - m, 0)) / total``, and ``m`` is where that is ``share``. (An upper bound:
    no slice starts a simulation that would end after the deadline on average, so fewer are
    late; 30 real-clock Reacher episodes at a fixed 10% had none.) Two in a thousand
    is the default ``share``. A busy machine's stalls
    are a scheduler slice, milliseconds; a quiet one's a chunk of simulations.

    A stall longer than twice ``most`` (a whole period, by default) is left out: the most
    margin allowed would cover less than half of it, and counting it held the margin at
    ``most`` for thousands of checks after each one. Such stalls are the host taking the
    vCPU (about 100 ms, every few seconds beside a nice-19 process); they cost
    InvertedDoublePendulum half of each period's search and its episodes.
    """
    if most <= least or gaps.size == 0:
        return least
    allowed = share * gaps.sum()  # deadlines fall in the long stalls' time too
    g = np.sort(gaps[gaps <= 2.0 * most])[::-1]
    if g.size == 0:
        return least
    k = np.arange(1, g.size + 1)
    m = (np.cumsum(g) - allowed) / k  # solves sum(g[:k] - m) == allowed
    below = np.append(g[1:], 0.0)
    m = float(m[np.argmax(m >= below)])  # the first k whose m lies below the k-th stall
    return min(max(least, 1.25 * max(m, 0.0)), most)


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
        self.budget = _Deadline(self.clock)  # the real clock's, with the stalls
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
                        self._episode_real(ctl)
                    else:
                        self._episode_sim(ctl)
                except _Superseded:
                    continue

    # -- messages --------------------------------------------------------------------------

    def _observation(self, ctl: Control, step: int, wait: bool) -> Observation | None:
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

    def _reply(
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

    def _shared(self, planner: Any, decision: Any = None) -> np.ndarray | None:
        """The plan this worker's decision hands the others if it wins: the simulated
        clock's :class:`~._parallel.Member` keeps it from its decision; a real-clock
        planner that has not advanced yet gives it for ``decision``. None with one
        worker."""
        if self.cfg.plan_len == 0:
            return None
        if decision is None:
            return getattr(planner, "shared", None)
        return plan_after(planner, decision)

    def _planner(self, ctl: Control, model: Model | None = None) -> AnytimePlanner:
        model = self.model if model is None else model
        planner = self.cfg.planner.build(model, planner_seed(ctl.seed, self.cfg.member))
        if self.cfg.members > 1 and not ctl.real_clock:
            return Member(planner, model)  # the simulated clock follows the merge exactly
        return planner

    def _learn(self, step: int, until: float) -> bool:
        """Real clock, between two slices of search: one slice of a fit (at most
        :attr:`FIT_SLICE` plant seconds, and the iteration in which they run out) if a fit
        is due or under way and the last slice took less than the time left before plant
        time ``until`` (the next deadline). True when the fit converged and was adopted
        (the worker's model is then the refit one).

        The fit runs in the search's own thread, where a pause costs the next decision
        some simulations and never a deadline. Measured on Pendulum's 200 transitions
        (3-19 ms a fit): in a second thread, its GIL cut the search's simulations by 27%
        while it fitted, with gaps of up to 10-17 ms between two budget checks; in a
        process of its own at niceness 19, by 20% with gaps of up to 9-15 ms (the
        machine's two vCPUs share a host that takes them away at times); here, by the
        fit's own time, in slices of one iteration (about 2 ms) between the search's
        slices, so that the worker's stall stays that of a slice and a fit is done within
        a few periods of being due."""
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
        first = self._observation(ctl, step, wait=True)
        assert first is not None
        est = self.estimator
        session = PlannerSession(
            self._planner(ctl), self.model, ctl.sims_per_step, self.cfg.tolerance,
            self.cfg.drift, est, None if est is None else functools.partial(self._planner, ctl),
        )  # fmt: skip
        adoptions = 0 if est is None else est.adoptions
        self.seeded = 0
        d = session.start(first.state)
        self._reply(
            ctl, step, REPLY_DECISION, d, self._shared(session.planner),
            sims=session.decision_sims,
        )  # fmt: skip
        decided = step  # the step of this worker's newest decision, until it is followed
        while True:
            step += 1
            obs = self._observation(ctl, step, wait=True)
            assert obs is not None
            if obs.done:
                return
            if decided >= 0:
                if self.cfg.members > 1 and obs.edge_id != self.decision_id:
                    # Another worker's candidate won (or the plant missed): follow it.
                    handed = self.channel.read_plan(obs.edge_id)
                    edge = _Edge(_as_action(self.model, obs.applied_action), obs.edge_end - decided)
                    if not session.follow(edge, handed) and handed is not None:
                        self.seeded += 1
                decided = -1
            outcome = session.observe(obs.state)
            if est is not None and est.adoptions != adoptions:
                adoptions, self.adopted_step, self.model = est.adoptions, step, session.model
            self.corrections, self.preemptions = session.corrections, session.preemptions
            if outcome is None:
                self._reply(ctl, step, REPLY_CONTINUE)
            elif isinstance(outcome, Missed):
                self._reply(ctl, step, REPLY_MISSED)
            else:
                self._reply(
                    ctl, step, REPLY_DECISION, outcome, self._shared(session.planner),
                    sims=session.decision_sims,
                )  # fmt: skip
                decided = step

    # -- real clock: deadlines -------------------------------------------------------------

    def _episode_real(self, ctl: Control) -> None:
        cfg, model, clock = self.cfg, self.model, self.clock
        last = self._observation(ctl, ctl.step, wait=True)
        assert last is not None
        planner = self._planner(ctl)
        self.corrections = self.preemptions = self.seeded = 0
        est = self.estimator
        watch, watched = EdgeWatch(model, cfg.tolerance, cfg.drift, at=last.state), last.edge_id
        cap, edge_start, cut = HoldCap(planner), last.step, False
        exec_action, exec_end = last.applied_action, last.edge_end
        pending: tuple[int, Any, int] | None = None  # (decision id, action, tau) not started
        # Anytime publication: the ids of the offers made for a target whose edge the plant
        # has not been seen to start, the last offer's (action, tau), and whether to make
        # them (not for the first decision of an episode, which the plant waits for).
        offered: set[int] = set()
        offer: tuple[Any, int] | None = None
        offering = cfg.offers and ctl.command != CMD_RESET
        begun = ctl.command != CMD_RESET  # the plant has every first decision
        # Simulations since the last re-root (the reply's figure), and those for the same
        # target before it: a correction re-roots at the same moment with the incumbent
        # plan kept, so the search before it still informs the offers (a plant that differs
        # from the model corrects at every step, and offers counted from each correction
        # never came).
        sims = carried = 0
        if ctl.command == CMD_RESET:
            target = ctl.step  # the plant waits for the first decision
            planner.reset(last.state)
        else:
            target = max(exec_end, last.step + 1)
            planner.reset(predict(model, last.state, exec_action, target - last.step))
        budget = self.budget
        budget.restart()  # the waits before the first search are not stalls

        while True:
            if not self.alive():
                raise SystemExit(0)  # the plant's process is gone
            reroot = preempt = False
            moved = False  # the root moves to another moment or edge, not only corrected
            handed = None  # another worker's plan, handed over with its decision
            while True:  # every new observation, in order
                obs = self._observation(ctl, last.step + 1, wait=False)
                if obs is None:
                    break
                began = False
                if obs.step != last.step + 1:  # this worker fell behind the ring: catch up
                    watch = EdgeWatch(model, cfg.tolerance, cfg.drift, at=obs.state)
                    watched, edge_start = obs.edge_id, obs.step
                    reroot = moved = True
                    self.corrections += 1
                else:
                    if est is not None:
                        est.add(last.state, obs.applied_action, obs.state)
                    if obs.edge_id != watched:  # an edge began with the step that led here
                        began = True
                        watch.start(last.state, obs.applied_action)
                        watched, edge_start = obs.edge_id, last.step
                        if not cut:
                            cap.completed()
                        cut = False
                    # A miss policy may have applied another action than the edge's.
                    corrected, drifted = watch.step(obs.state, obs.applied_action)
                    if corrected:
                        reroot = True
                        self.corrections += 1
                        # Cut the edge only if it has steps left after this observation,
                        # and only if the search can ready the cut's decision by its tick
                        # (OFFER_AFTER simulations at the measured rate): a model too slow
                        # for that would have every drifting step cut, and the plant left
                        # with no decision at the edges' ends.
                        time_left = obs.time - self.margin - clock.now()
                        preempt = (
                            drifted
                            and obs.step < obs.edge_end
                            and self.rate * time_left >= OFFER_AFTER
                        )
                if pending is not None and obs.edge_id == pending[0]:
                    if obs.edge_end != target:  # the plant started it late
                        reroot = moved = True
                    pending = None
                    offered.clear()
                elif obs.edge_id in offered:  # the plant took an offer: the decision was late
                    reroot = moved = True
                    pending, offer = None, None
                    offered.clear()
                elif began and cfg.members > 1:  # another worker's candidate won the merge
                    own = pending is not None and (
                        edge_key(_Edge(obs.applied_action, obs.edge_end - last.step))
                        == edge_key(_Edge(pending[1], pending[2]))
                        and obs.edge_end == target
                    )  # the same edge as this worker's, in time: its tree is on it already
                    reroot = reroot or not own
                    moved = moved or not own
                    # The winner's plan from the end of its edge, where this tree re-roots.
                    handed = None if own else self.channel.read_plan(obs.edge_id)
                    pending, offer = None, None
                    offered.clear()
                exec_action, exec_end = obs.applied_action, obs.edge_end
                last = obs
                if obs.done:
                    return
            if preempt:  # the next decision starts at the next tick, from the observed state
                self.preemptions += 1
                cap.cut(last.step - edge_start)
                cut = True
                pending, target, offer = None, last.step, None
                planner.correct(last.state)
                sims = carried = 0
            elif reroot:
                root = predict(model, last.state, exec_action, exec_end - last.step)
                moment = exec_end if pending is None else exec_end + pending[2]
                if pending is not None:
                    root = predict(model, root, pending[1], pending[2])
                planner.correct(root)
                if handed is not None and pending is None:
                    seed(planner, handed)
                    self.seeded += 1
                carried = 0 if moved else carried + sims
                target, sims, offer = moment, 0, None
            # Observation times are tick times, so ticks ahead are counted from the newest.
            deadline = last.time + (target - last.step) * cfg.period - self.margin
            if est is not None and est.due and self._learn(last.step, deadline):
                # The next decision on the refit model: a new tree.
                model = watch.model = self.model
                planner = self._planner(ctl)
                cap.rebind(planner)
                if preempt:
                    root = last.state
                else:
                    root = predict(model, last.state, exec_action, exec_end - last.step)
                    if pending is not None:
                        root = predict(model, root, pending[1], pending[2])
                planner.reset(root)
                sims = carried = 0
                offer = None
            # The plant waits for every worker's first decision of an episode: until it
            # says it has them all, nothing more is published, or a later decision (an
            # offer) would stand in the reply slot when the plant reads it for the first,
            # and it would wait for ever (seen with 2 workers: the plant reads the second
            # one's slot once the first has answered). It says when its step 0 began: a
            # plant that began late has the deadlines counted from then.
            if not begun and (t := self.channel.begun_at(ctl.episode)) is not None:
                begun = True
                if last.step == ctl.step and t != last.time:
                    last = dataclasses.replace(last, time=t)
                    deadline = last.time + (target - last.step) * cfg.period - self.margin
            held = not begun and pending is not None
            if clock.expired(deadline) and planner.can_decide and not held:
                d = planner.decide()
                self._reply(
                    ctl, target, REPLY_DECISION, d, self._shared(planner, d), start=target,
                    sims=sims,
                )  # fmt: skip
                self.margin = learned_margin(budget.gaps, cfg.margin, cfg.margin_cap)
                budget.published()
                pending = (self.decision_id, d.action, int(d.tau))
                planner.advance(d)
                target += int(d.tau)
                sims = carried = 0
                offer, offering = None, cfg.offers
                continue
            # Search in slices so that observations are read while the edge executes.
            # No simulation starts that would end after the deadline (an emulator's can take
            # a good part of a period).
            t0 = clock.now()
            lead = 1.0 / self.rate if self.rate > 0.0 else 0.0  # one simulation's time
            slice_end = t0 + 0.002 * cfg.scale
            if not held:
                slice_end = min(deadline - lead, slice_end)
            budget.deadline = slice_end
            n = planner.improve(budget=budget)
            sims += n
            if n:  # a moving average: one fast slice (a terminal root) must not dominate
                rate = n / max(clock.now() - t0, 1e-6)
                self.rate = rate if self.rate == 0.0 else 0.9 * self.rate + 0.1 * rate
            if not planner.can_decide:
                sims += planner.improve(1)
            elif offering and pending is None and carried + sims >= OFFER_AFTER:
                d = planner.decide()
                key = edge_key(d)
                if key != offer:  # the best so far changed: offer it in place of the last
                    self._reply(
                        ctl, target, REPLY_OFFER, d, self._shared(planner, d), start=target,
                        sims=sims,
                    )  # fmt: skip
                    offered.add(self.decision_id)
                    offer = key


def _die_with_parent() -> None:
    """Linux: have the kernel send SIGTERM to this process when its parent dies, however it
    dies (the search loops also check the parent, the portable fallback)."""
    if not sys.platform.startswith("linux"):
        return
    parent = os.getppid()
    with contextlib.suppress(OSError, AttributeError):
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(_PR_SET_PDEATHSIG, signal.SIGTERM, 0, 0, 0)
    if os.getppid() != parent:  # the parent died before the call took effect
        raise SystemExit(0)


_PR_SET_PDEATHSIG = 1  # <linux/prctl.h>


def worker_main(
    cfg: WorkerConfig, to_worker: Any, to_plant: Any, ready: Any, warm_state: Any, errors: Any
) -> None:
    """Entry point of a worker process: build, warm up (compile) on ``warm_state``, signal
    ``ready``, then serve control messages until told to stop. A failure's traceback goes
    to the plant's process through ``errors``."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the plant's process stops the workers
    _die_with_parent()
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
        # numba's compiled kernels leave ~160k Python objects that live as long as the
        # process. A full collection walked them all: 50-60 ms in one process, 150-180 ms
        # in the worker beside the plant, one real-clock Pendulum episode in 20. Frozen,
        # collections see only what the episodes make.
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


@dataclass(frozen=True, slots=True)
class _Edge:
    """The edge the plant started, as an observation tells it."""

    action: Any
    tau: int


def _as_action(model: Model, value: Any) -> Any:
    """An action as the channel carries it (floats) as the model takes it: an index of a
    discrete space is an int."""
    return int(value) if isinstance(model.action_space, Discrete) else value


def _action(action: Any) -> Any:
    """A decision's action as the channel carries it: a float, or a vector's components."""
    return float(action) if np.ndim(action) == 0 else np.asarray(action, np.float64)
