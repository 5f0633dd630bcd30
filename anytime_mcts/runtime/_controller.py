"""Planning for a loop: the workers, their channels, and what a base step does with their
decisions, behind a small synchronous API.

:class:`Controller` owns the planning: the worker processes (one, or ``planners``), the
shared memory, corrections, pre-emption, the merge of several workers' candidates, the
miss policy, restarts and the telemetry events. It does not own the loop: a caller tells
it each base step's state and gets the action to apply. Two callers use it the same way:

- a loop the user owns (a robot's timer, a game loop, a gymnasium ``env.step`` loop):
  :meth:`Controller.reset` at the start of an episode, then :meth:`Controller.act` once per
  base step with the state just observed;
- the project's own asyncio plant loop, :class:`~anytime_mcts.runtime.Runtime`, which
  steps a :class:`~anytime_mcts.Plant` on its ticks and calls the steps ``act``
  is made of, its plant-loop calls: :meth:`Controller.begin`, :meth:`Controller.pick_up`
  (real clock), :meth:`Controller.stepped`, :meth:`Controller.lockstep` (simulated
  clock) and :meth:`Controller.result`.

The planning workers are the controller's :class:`~._supervisor.Supervisor`.

With the real clock the controller never waits for a worker (except for the first
decision of an episode): at the end of an edge it takes the newest decision, or applies
the miss policy. With the simulated clock it runs in lockstep with the workers, which
makes the run the inline run.
"""

from __future__ import annotations

import math
import os
import threading
from collections import Counter, deque
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import IO, Any, NoReturn

import numpy as np

from clocks import RealClock

from .._config import number
from .._errors import ConfigError, StateError
from .._model import CompiledModel, Refittable
from .._plant import Plant
from .._spaces import Discrete
from ._channel import (
    CMD_RESET,
    CMD_TAKEOVER,
    REPLY_DECISION,
    REPLY_MISSED,
    REPLY_OFFER,
    STATE_VECTOR,
    Observation,
    Reply,
    pack_state,
)
from ._defaults import default_planner, first_periods, preempt_of
from ._edges import drift_of
from ._estimate import adapted_names
from ._parallel import is_deterministic
from ._protocol import PlannerSpec
from ._results import EpisodeResult
from ._runtime_config import MARGIN_LEAST, MARGIN_MOST, RuntimeConfig, auto_planners
from ._sched import PlantPlacement, check_nice_right
from ._supervisor import Link, Supervisor, check_importable
from ._telemetry import StepRow, Telemetry
from ._worker import WorkerConfig, estimate_len


@dataclass(slots=True)
class _Episode:
    """What the plant loop knows in an episode: the edge in force and the counts so far."""

    seed: int
    action: float = math.nan
    edge_id: int = 0  # the decision in force
    edge_end: int = 0  # the tick at which its edge ends
    edge_tau: int = 0
    started_at: int = -1  # the tick at which the decision in force started
    sims: int = 0
    decisions: int = 0
    offers: int = 0  # decisions taken from an offer (the decision itself came late)
    misses: int = 0
    corrections: int = 0
    preemptions: int = 0
    total: float = 0.0
    stall: float = 0.0  # the worst stall a decision reported (ms)
    margin: float = 0.0  # the largest margin a decision was published with (ms)
    margin_now: float = 0.0  # the margin of the decision in force (ms)
    taus: Counter[int] = field(default_factory=Counter)
    adoptions: int = 0  # fits adopted in the episode, as the replies told

    def start(self, r: Reply, k: int) -> None:
        """Decision ``r`` is in force from tick ``k``."""
        self.action, self.edge_id, self.edge_tau, self.sims = r.action, r.decision_id, r.tau, r.sims
        self.margin_now = r.margin_ms
        self.edge_end, self.started_at = k + r.tau, k
        self.offers += r.kind == REPLY_OFFER
        self.decisions += 1
        self.taus[r.tau] += 1


class Controller:
    """Planning workers behind one call per base step, for a loop the caller owns.

    Args:
        plant: What the planning needs to know of the plant (it is never stepped here):
            its ``model_spec``, ``action_space``, ``control_period``, ``drift_scale``,
            ``preempt`` and, if it has one, ``actuator_noise``; ``reset(0)`` is called once
            for a state to warm the workers up on. ``plants.make(env_id)`` is one.
        planner: The planner the workers build (:func:`~anytime_mcts.runtime.planner_spec`);
            None: SSP-MCTS fitted to the plant (:func:`~anytime_mcts.runtime.default_planner`,
            what ``anytime-mcts run`` builds with no planner flags).
        config: How to plan (None: ``RuntimeConfig()``, the command's defaults): the clock,
            the period, the margin, the workers... (the
            fields of :class:`RuntimeConfig` that concern a plant loop, ``loop`` and
            ``max_steps``, are the caller's business here).
        telemetry: A text stream for the JSON-lines events (decisions, misses, adoptions,
            workers lost and started), or None.

    The calls: :meth:`reset` (an episode starts: returns the first action, after waiting
    for the first decision), :meth:`act` (one base step later: returns at once with the
    action for this step), :meth:`close` (or use it as a context manager). Every call is
    thread-safe (one lock): a ROS executor's thread may call ``act`` while another thread
    opened the controller. A call after :meth:`close` is an error.

    Time: ``act(state, time)`` takes the caller's clock (seconds, any origin: simulated
    time, a ROS clock); its offset to the controller's monotonic clock is fixed at
    :meth:`reset`, so that both tick at the same rate. Without ``time`` the controller's
    clock is read. Each call is one base step, and the deadlines of the decisions ahead are
    counted from the newest call's time: a step that comes late moves them later. Steps
    that come early (a jittered timer) move them earlier by the most that any of the last
    :attr:`EARLY_WINDOW` steps came before its period was up, so that the decisions are
    published before the earliest the steps they are for may come; a step that comes
    earlier still takes the newest decision or offer the worker has, or the miss policy. A
    call with the state of the one before, less than half a period after it, is taken for
    the same step called twice (a frame loop faster than the control period): it returns
    the same action and folds nothing in (counted in ``repeats``); a new state is a new
    step however soon it comes (a caller that catches up after a late step). The
    simulated clock has no time: every call is a step, and ``act`` waits for the workers'
    lockstep reply.
    """

    EARLY_WINDOW = 100  # the caller's steps whose earliness moves the deadlines

    def __init__(
        self,
        plant: Plant,
        planner: PlannerSpec | None = None,
        config: RuntimeConfig | None = None,
        telemetry: IO[str] | Telemetry | None = None,
    ) -> None:
        config = RuntimeConfig() if config is None else config
        self._lock = threading.RLock()
        self._closed = False
        self._placement: PlantPlacement | None = None
        planner = default_planner(plant) if planner is None else planner
        self.preempt = preempt_of(plant, config.preempt)  # the threshold in force
        self.plant = plant
        self.planner = planner
        self.config = config
        self.telemetry = telemetry if isinstance(telemetry, Telemetry) else Telemetry(telemetry)
        self.period = config.period or plant.control_period
        # Periods the plant waits for an episode's first decision.
        self.first_periods = first_periods(plant, config.first_wait, self.period)
        self.margin = config.margin if config.margin is not None else MARGIN_LEAST * self.period
        self.margin_cap = MARGIN_MOST * self.period if config.margin is None else self.margin
        self.clock = RealClock(config.scale)
        self._nice = os.getpriority(os.PRIO_PROCESS, 0)  # the caller's, for the workers
        if config.worker_nice is not None and config.worker_nice < self._nice:
            check_nice_right(config.worker_nice, self._nice, "worker_nice")
        # Build the model and planner here once, so that a bad configuration is one error
        # in this process rather than a traceback from every worker.
        check_importable(plant.model_spec.factory, "model")
        check_importable(planner.factory, "planner")
        model = plant.model_spec.build()
        planner.build(model, 0)
        self.adapt = adapted_names(model, config.adapt)
        if (
            config.clock == "real"
            and config.adapt == "auto"
            and not isinstance(model, CompiledModel)
        ):
            # A Python model's fit (a MuJoCo one: 0.3-0.8 s of Python) is longer than the
            # time between two deadlines, where the worker fits: Reacher-v5 missed
            # decisions. Named parameters are fit all the same.
            self.adapt = ()
        # What the replies said was learned: per worker, the fits adopted; the newest
        # values in use and deviations, by name.
        self._adopted: dict[int, int] = {}
        values = model.parameter_values if isinstance(model, Refittable) else {}
        self.parameters = {n: float(values[n]) for n in self.adapt}
        self.parameter_std = dict.fromkeys(self.adapt, math.inf)
        start_state = plant.reset(0)
        space = plant.action_space
        # Components of an action: the channel's width for actions (1: a scalar, an index).
        self._action_dim = space.dim
        kind, blob = pack_state(start_state)
        self._state_cap = max(64, 2 * len(blob))
        # What a caller's state must be: a vector of this shape (None: opaque bytes).
        self._state_shape = np.shape(start_state) if kind == STATE_VECTOR else None
        self.deterministic = is_deterministic(model)  # how candidates are merged
        n = auto_planners() if config.planners == "auto" else int(config.planners)
        # With several workers a winner's plan reaches the others (Supervisor.merged).
        self._plan_len = planner.plan_steps() * self._action_dim if n > 1 else 0
        self.episode_id = 0
        self.supervisor = Supervisor(
            self._worker_config, n, config.clock == "real", config.sims_per_step,
            config.standby, config.max_restarts, start_state,
            (self._state_cap, self._action_dim, estimate_len(self.adapt), self._plan_len),
            self.deterministic, self.telemetry, self.clock,
        )  # fmt: skip
        self.ep = _Episode(0)  # the episode in hand
        # A caller's loop (reset and act): its step, the time of its last step (the
        # controller's clock), and the offset of the caller's clock.
        self._k = -1
        self._last_time = -math.inf
        self._last_key: Any = None  # the newest step's state as bytes (a repeat has it too)
        self._step_time = 0.0  # the newest step's time (the controller's clock)
        self._observed: tuple[int, Any] | None = None  # observe's (step, state bytes), sent
        self._offset = 0.0
        # How much earlier than a period after the last the caller's recent steps came
        # (seconds): every deadline ahead is moved that much earlier (see act).
        self._early: deque[float] = deque([0.0], maxlen=self.EARLY_WINDOW)
        self._early_most = 0.0  # max(self._early), kept as the window moves
        self._real = config.clock == "real"
        if config.plant_cpus or config.plant_nice is not None or config.realtime:
            try:
                self._placement = PlantPlacement.apply(
                    config.plant_cpus, config.plant_nice, config.realtime
                )
            except BaseException:
                self.close()
                raise

    def _worker_config(
        self, channel: str, worker_id: int, member: int, members: int
    ) -> WorkerConfig:
        return WorkerConfig(
            channel=channel,
            state_cap=self._state_cap,
            action_dim=self._action_dim,
            model=self.plant.model_spec,
            planner=self.planner,
            worker_id=worker_id,
            scale=self.config.scale,
            origin=self.clock.origin,
            period=self.period,
            margin=self.margin,
            margin_cap=self.margin_cap,
            tolerance=self.config.tolerance,
            first_periods=self.first_periods,
            drift=drift_of(self.plant, self.preempt),
            adapt=self.adapt,
            adapt_scale=self.plant.drift_scale,
            adapt_noise=float(getattr(self.plant, "actuator_noise", 0.0)),
            cpus=self.config.worker_cpus,
            nice=self._nice if self.config.worker_nice is None else self.config.worker_nice,
            offers=self.config.publish == "anytime",
            member=member,
            members=members,
            plan_len=self._plan_len,
        )

    @property
    def adoptions(self) -> int:
        """Fits adopted in the run so far, as the workers' replies told."""
        return sum(self._adopted.values())

    def _learned(self, ep: _Episode, r: Reply, k: int, member: int = 0) -> None:
        """What reply ``r`` tells of the worker's estimator; a new adoption is an event.
        Several planning workers learn alike (the same fits of the same transitions): the
        first one's adoptions are counted."""
        if not r.estimate or member != 0:
            return
        p = len(self.adapt)
        count, step = int(r.estimate[0]), int(r.estimate[1])
        self.parameters = dict(zip(self.adapt, r.estimate[2 : 2 + p], strict=True))
        self.parameter_std = dict(zip(self.adapt, r.estimate[2 + p :], strict=True))
        if count > self._adopted.get(r.worker, 0):
            ep.adoptions += count - self._adopted.get(r.worker, 0)
            self._adopted[r.worker] = count
            std = {n: (v if math.isfinite(v) else None) for n, v in self.parameter_std.items()}
            self.telemetry.event(
                "adopted", episode=self.episode_id, step=step, seen=k, values=self.parameters,
                std=std,
            )  # fmt: skip

    # -- messages ------------------------------------------------------------------------

    def _control(
        self, command: int, seed: int, step: int, links: Sequence[Link] | None = None
    ) -> None:
        self.supervisor.control(command, self.episode_id, seed, step, links)

    def _publish(
        self, step: int, state: Any, done: bool, time: float,
        packed: tuple[int, bytes] | None = None,
    ) -> None:  # fmt: skip
        """The observation of base step ``step`` (the state after it; plant time ``time``,
        the tick at which the step ends) to every worker, with the action applied on the
        step that led to it and the edge in force (``packed``: the state on the channel,
        if the caller packed it already)."""
        ep = self.ep
        observation = Observation(
            episode=self.episode_id, step=step, applied_action=ep.action, done=done,
            edge_id=ep.edge_id, edge_end=ep.edge_end, time=time, state=state,
        )  # fmt: skip
        self.supervisor.send(observation, packed)

    def _miss_action(self, previous: Any) -> Any:
        policy = self.config.miss_policy
        if policy == "hold":
            return previous
        if policy == "noop":
            space = self.plant.action_space
            return 0.0 if isinstance(space, Discrete) else space.middle()
        assert callable(policy)
        return self.plant.action_space.check(policy(previous))

    def _row_action(self, action: Any) -> Any:
        """The action as a telemetry row holds it: a float, or a list for a vector."""
        return float(action) if self._action_dim == 1 else np.asarray(action).tolist()

    def _plant_action(self, action: Any) -> Any:
        """An action as the plant takes it: an int index, a float, or a float64 vector."""
        space = self.plant.action_space
        if isinstance(space, Discrete):
            return int(action)
        return float(action) if self._action_dim == 1 else np.asarray(action, np.float64)

    # -- one episode -----------------------------------------------------------------------

    def begin(self, seed: int, state: Any, time: float, early: float = 0.0) -> float:
        """An episode starts at ``state``: the workers are told (the first decision is
        due at plant time ``time``; the observation is dated ``early`` before it), and the
        controller waits for the first decision. Returns the plant time step 0 starts at:
        ``time``, or later with the real clock when the first decisions came late; the
        workers count their deadlines from it."""
        self.episode_id += 1
        self.supervisor.new_episode()
        self.ep = _Episode(seed)
        self._publish(0, state, False, time - early)
        self._control(CMD_RESET, seed, 0)
        firsts = self._first_decision(0, seed)
        start = max(time, self.clock.now()) if self.config.clock == "real" else time
        # The workers may publish on (see RealEpisode.hear_begun).
        self.supervisor.send_begun(self.episode_id, start - early)
        self.ep.start(self.supervisor.merged(firsts), 0)
        for member, r in enumerate(firsts):
            self._heard(self.ep, r, 0, member)
        return start

    @property
    def action(self) -> Any:
        """The action in force, as the plant takes it (an int index, a float, or a float64
        vector)."""
        return self._plant_action(self.ep.action)

    def stepped(
        self, k: int, state: Any, reward: float, done: bool, time: float, lateness: float
    ) -> StepRow:
        """The plant loop's base step ``k`` is done (``reward``; the state after it,
        ``state``; ``done``: the episode ends with it): the workers get the observation
        (dated ``time``, the tick at which the step ends; ``lateness``: seconds the tick
        woke late), and the step's telemetry row is written and returned."""
        ep = self.ep
        ep.total += reward
        self._publish(k, state, done, time)
        row = StepRow(
            episode=self.episode_id, time=time, step=k, action=self._row_action(ep.action),
            tau=ep.edge_tau, sims=ep.sims, lateness_ms=1e3 * lateness, reward=reward,
            misses=ep.misses, corrections=ep.corrections,
            restarts=self.supervisor.restarts, preemptions=ep.preemptions,
            margin_ms=ep.margin_now, state=self._row_state(state),
        )  # fmt: skip
        self.telemetry.row(row)
        return row

    def _row_state(self, state: Any) -> list[float] | None:
        """A telemetry row's state: a float vector's values while something reads them."""
        if not self.telemetry.active or self._state_shape is None:
            return None
        return np.asarray(state, np.float64).ravel().tolist()

    def result(self, steps: int, terminated: bool) -> EpisodeResult:
        """The plant loop's episode, ended after ``steps`` base steps (``terminated``: the
        plant said so)."""
        ep, real = self.ep, self.config.clock == "real"
        return EpisodeResult(
            seed=ep.seed, total_return=ep.total, steps=steps, decisions=ep.decisions,
            tau_hist=dict(ep.taus), corrections=ep.corrections, misses=ep.misses,
            terminated=terminated, restarts=self.supervisor.restarts,
            preemptions=ep.preemptions, worst_stall_ms=ep.stall if real else None,
            offers=ep.offers if real else None, margin_ms=ep.margin if real else None,
            **self._learned_fields(ep),
        )  # fmt: skip

    def _learned_fields(self, ep: _Episode) -> dict[str, Any]:
        if not self.adapt:
            return {}
        return {
            "parameters": dict(self.parameters),
            "parameter_std": dict(self.parameter_std),
            "adoptions": ep.adoptions,
        }

    def pick_up(self, k: int, t_start: float, lateness: float) -> None:
        """Real clock, tick ``k`` (of an episode whose tick 0 was at ``t_start``, woken
        ``lateness`` seconds late): replace a lost worker, hand over to a ready one, and
        start the newest decision if its edge begins now, or apply the miss policy. With
        several planning workers the decision is merged from their newest candidates for
        this tick; a lost one is replaced while the others decide.

        With telemetry, each decision taken and each miss is an event with where the time
        went (see :meth:`_timing`)."""
        ep = self.ep
        candidates: list[Reply] = []
        newest: Reply | None = None
        sup = self.supervisor
        now = t_start + k * self.period + lateness  # this tick's time, as woken
        for member, link in enumerate(sup.links):
            if sup.lost(link, now):
                link.workers.replace(wait=False)
                link.joining = True
            active = link.workers.active
            if link.joining and active is not None and active.ready.is_set():
                self._control(CMD_TAKEOVER, ep.seed, k, [link])
                self.telemetry.event("takeover", worker=active.id, step=k, time=self.clock.now())
                link.joining = False
            r, fresh = sup.newest_decision(link, self.episode_id, ep.edge_id)
            if r is None:
                continue
            if fresh:
                self._heard(ep, r, k, member)
            newest = r if newest is None or r.time > newest.time else newest
            # A decision starts at the end of the edge in force, or earlier when the worker
            # cut the edge for it (it names the tick it is meant to start at); never when
            # it was meant for a tick at or before the one at which the edge in force
            # started (a decision that came after the plant took an offer for that tick).
            if r.start_step > ep.started_at and (k == ep.edge_end or r.start_step == k):
                candidates.append(r)
        cut = [r for r in candidates if r.start_step == k < ep.edge_end]  # a pre-emption
        if cut or candidates:
            r = sup.merged(cut or candidates)
            ep.preemptions += k < ep.edge_end
            ep.start(r, k)
            ep.corrections = r.corrections
            if self.telemetry.active:
                self._timing("decision", k, t_start, lateness, r, r.margin_ms)
        elif k == ep.edge_end:
            ep.misses += 1
            ep.action = self._miss_action(ep.action)
            ep.edge_end = k + 1
            if self.telemetry.active:
                self._timing("miss", k, t_start, lateness, newest, ep.margin_now)

    def _heard(self, ep: _Episode, r: Reply, k: int, member: int) -> None:
        """What reply ``r`` tells besides its decision: the worker's stall and margin, and
        what its estimator learned."""
        ep.stall = max(ep.stall, r.stall_ms)
        ep.margin = max(ep.margin, r.margin_ms)
        self._learned(ep, r, k, member)

    def _timing(
        self, kind: str, k: int, t_start: float, lateness: float, r: Reply | None,
        margin_ms: float,
    ) -> None:  # fmt: skip
        """A decision taken at tick ``k``, or a miss there, as a telemetry event: how late
        the plant woke for the tick (``woke_late_ms``) and, for the decision taken (or the
        newest one not taken at a miss), the step it was meant to start at, how long after
        that step's deadline it was published (``late_ms``, negative: before), whether it
        was an offer (the best so far, taken because the decision came late: ``offer``) and
        how long it waited in the channel until this read (``read_ms``), and the worker that
        published it (``worker``: with several planning workers, the merge's winner). A miss
        followed by a decision meant for the missed step with ``late_ms`` > 0 was the
        worker's; a miss with a large ``woke_late_ms`` the plant's; a decision with a large
        ``read_ms`` the channel's."""
        now = self.clock.now()
        fields: dict[str, Any] = {
            "episode": self.episode_id, "step": k, "woke_late_ms": 1e3 * lateness,
            "margin_ms": margin_ms,
        }  # fmt: skip
        if r is not None:
            deadline = t_start + r.start_step * self.period
            fields.update(
                worker=r.worker, meant_for=r.start_step, offer=r.kind == REPLY_OFFER,
                late_ms=1e3 * (r.time - deadline),
                read_ms=1e3 * (now - r.time),
            )  # fmt: skip
        self.telemetry.event(kind, **fields)

    def lockstep(self, k: int) -> None:
        """Simulated clock, after tick ``k``: wait for the workers' answers (a decision, a
        miss, or nothing new while the edge runs); a lost worker is replaced from here, and
        then every worker takes over from this state (so that they search from one root)."""
        ep = self.ep
        replies = self.supervisor.wait_replies(self.episode_id, k)
        if any(r is None for r in replies):
            self.supervisor.replace_lost()
            self._control(CMD_TAKEOVER, ep.seed, k)
            replies = list(self._first_decision(k, ep.seed))
        got = [r for r in replies if r is not None]
        ep.corrections, ep.preemptions = got[0].corrections, got[0].preemptions
        for member, r in enumerate(replies):
            if r is not None:
                self._learned(ep, r, k, member)
        decisions = [r for r in got if r.kind == REPLY_DECISION]
        if any(r.kind == REPLY_MISSED for r in got):  # one planner with nothing to decide
            ep.misses += 1
            ep.edge_end = k + 1
        elif decisions:
            ep.start(self.supervisor.merged(decisions), k)

    def _first_decision(self, step: int, seed: int) -> list[Reply]:
        """The plant waits for the decisions that start at ``step``, one from each worker;
        when one is lost, it is replaced and every worker starts anew."""
        while True:
            replies = self.supervisor.wait_replies(self.episode_id, step)
            if all(r is not None and r.kind == REPLY_DECISION for r in replies):
                return [r for r in replies if r is not None]
            if any(r is None for r in replies):
                self.supervisor.replace_lost()
                self._control(CMD_TAKEOVER if step else CMD_RESET, seed, step)

    # -- a loop the caller owns ------------------------------------------------------------

    def reset(self, state: Any, seed: int = 0, time: float | None = None) -> Any:
        """An episode starts at ``state`` (the caller's clock reads ``time``, if given):
        returns the action for its first base step once the workers decided it (the real
        clock gives them one period, and returns no sooner than that period plus how early
        the caller's steps have come; the simulated clock gives ``sims_per_step``
        simulations a period; ``RuntimeConfig.first_wait`` says how many periods).
        ``seed`` seeds the workers' searches."""
        with self._lock:
            self._check_open()
            if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
                raise ConfigError(f"seed is {seed!r}; allowed: an integer >= 0")
            state, _ = self._checked(state)
            now = self.clock.now()
            if time is not None:
                self._offset = now - self._time(time)
            real = self.config.clock == "real"
            # The workers have first_wait for the first decision. With the real clock the
            # caller's step 0 then starts when this returns, never before the time the
            # workers count their deadlines from plus how early the caller's steps come
            # (as act dates them): a reset that returned as soon as the first decision was
            # published, a margin early, had step 1 of a jittered loop come before its
            # decision.
            early = self._early_most if real else 0.0
            start = self.begin(seed, state, now + self.period * self.first_periods + early, early)
            if real:
                self.clock.block_until(start)
            self._k = 0
            self._step_time, self._observed = start, None
            # The first act is never the same step again, nor early: a timer loop's next
            # tick may come right after this returned.
            self._last_time = -math.inf
            self.repeats = 0
            return self._plant_action(self.ep.action)

    def act(self, state: Any, time: float | None = None) -> Any:
        """One base step later: ``state`` is the state just observed (the caller's clock
        reads ``time``, if given). Returns the action to apply for this step: at once with
        the real clock (the newest decision whose edge starts now, the edge in force, or
        the miss policy), after the workers' lockstep reply with the simulated clock."""
        with self._lock:
            if self._k < 0 or self._closed:
                self._check_open()
                raise StateError("act needs an episode: call reset(state) first")
            real = self._real
            now = self.clock.now() if time is None else self._time(time) + self._offset
            state, packed = self._checked(state)
            key = packed[1]
            if real and now - self._last_time < 0.5 * self.period and key == self._last_key:
                self.repeats += 1  # the same step, called again
                return self._plant_action(self.ep.action)
            k = self._k + 1
            if real and self._last_time > -math.inf:
                early = self.period - (now - self._last_time)
                if early <= 0.0 and self._early_most == 0.0:
                    self._early.append(0.0)  # on time or late, as every step in the window
                else:
                    self._early_add(early)
            # The worker counts the deadlines ahead from this step's time, a period a step:
            # a caller whose steps come early by up to e (a jittered timer) has its
            # observations dated e earlier, so that a decision is published before the
            # earliest the step it is for may come (e: the most of its last steps).
            observed, self._observed = self._observed, None
            if observed is None or observed[0] != k or observed[1] != key:
                self._publish(k, state, False, now - self._early_most, packed)
            if real:
                # Lateness and the late_ms of telemetry against this step's own time.
                self.pick_up(k, now - k * self.period, 0.0)
            else:
                self.lockstep(k)
            self._k, self._last_time, self._step_time, self._last_key = k, now, now, key
            return self._plant_action(self.ep.action)

    def _early_add(self, early: float) -> None:
        """One more step's earliness (seconds before its period was up; 0 if late) in the
        window, and the window's most kept without a scan of it at every step."""
        early = max(0.0, early)
        window = self._early
        dropped = window[0] if len(window) == window.maxlen else -1.0
        window.append(early)
        if early >= self._early_most:
            self._early_most = early
        elif dropped >= self._early_most:
            self._early_most = max(window)

    def observe(self, state: Any) -> None:
        """The state the next base step starts from, given as soon as it is known: a
        simulated plant (a gymnasium ``env.step``) has it a period before that step
        comes. The workers correct and re-decide from it at once, as they do under the
        runtime's own plant loop, which publishes each state when it steps the plant; the
        next :meth:`act`, called with this state when the step comes, returns that step's
        action without sending it again (another state is sent as well, and a worker that
        took the observed one sees the difference with the next step's).
        Without ``observe`` the workers see each state only when its step has come, and
        a correction reaches the decisions a step later. A plant whose state can only be
        read when its step comes (a robot's sensors) has nothing to observe early."""
        with self._lock:
            self._check_open()
            if self._k < 0:
                raise StateError("observe needs an episode: call reset(state) first")
            state, packed = self._checked(state)
            k = self._k + 1
            self._publish(k, state, False, self._step_time + self.period - self._early_most, packed)
            self._observed = (k, packed[1])

    def summary(self) -> dict[str, Any]:
        """The episode in hand so far: base steps, decisions, misses, offers taken,
        corrections, pre-emptions, repeated calls, the hold histogram, the workers' worst
        stall and largest margin (ms; real clock), restarts, and what was learned."""
        with self._lock:
            ep = self.ep
            return {
                "steps": max(self._k, 0), "decisions": ep.decisions, "misses": ep.misses,
                "offers": ep.offers, "corrections": ep.corrections,
                "preemptions": ep.preemptions, "repeats": getattr(self, "repeats", 0),
                "tau_hist": dict(ep.taus), "worst_stall_ms": ep.stall,
                "margin_ms": ep.margin, "restarts": self.supervisor.restarts,
                **self._learned_fields(ep),
            }  # fmt: skip

    def _check_open(self) -> None:
        if self._closed:
            raise StateError("the controller is closed; open a new one")

    @staticmethod
    def _time(time: float) -> float:
        if isinstance(time, bool) or not number(time):
            raise ConfigError(f"time is {time!r}; allowed: a finite number (seconds)")
        return float(time)

    def _checked(self, state: Any) -> tuple[Any, tuple[int, bytes]]:
        """A caller's state as the workers take it, with its kind and bytes on the channel
        (:func:`~._channel.pack_state`), or one line that says what it must be."""
        shape = self._state_shape
        if shape is None:  # opaque bytes (an emulator's state)
            return state, pack_state(state)
        if type(state) is np.ndarray and state.dtype == np.float64 and state.shape == shape:
            s = state  # the common case, without a conversion
        else:
            try:
                s = np.asarray(state, dtype=np.float64)
            except (TypeError, ValueError):
                self._bad_state(state)
            if s.shape != shape:
                self._bad_state(state)
        values = s.ravel().tolist()
        # A finite sum is the quick check; a sum that overflows looks at each component.
        if not math.isfinite(sum(values)) and not all(map(math.isfinite, values)):
            self._bad_state(state)
        return s, (STATE_VECTOR, s.tobytes())

    def _bad_state(self, state: Any) -> NoReturn:
        shape = self._state_shape
        assert shape is not None
        text = repr(state) if np.size(state) <= 16 else f"an array of shape {np.shape(state)}"
        raise ConfigError(
            f"state is {text}; allowed: {int(np.prod(shape))} finite floats "
            f"(shape {shape}) for {getattr(self.plant, 'env_id', 'this model')}"
        )

    def close(self) -> None:
        """Stop every worker and release the shared memory (idempotent)."""
        with self._lock:
            if self._closed:
                return
            self._closed = True
            self._stop()

    def _stop(self) -> None:
        try:
            if hasattr(self, "supervisor"):
                self.supervisor.stop(self.episode_id)
            self.telemetry.flush()
        finally:
            if self._placement is not None:
                self._placement.restore()

    def __enter__(self) -> Controller:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
