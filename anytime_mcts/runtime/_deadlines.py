"""A worker's real-clock episode: search until each decision's deadline, then publish.

Between two deadlines a worker repeats the steps of :meth:`RealEpisode.run`, each a method
of its own: take in the new observations, cut or re-root the tree they ask for, refit the
model when a fit is due, hear that the plant began, publish the decision when its deadline
came (less the learned margin), else search a slice and offer the best decision so far.
The margin is learned from the worker's stalls (:class:`Budget`, :func:`learned_margin`).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from clocks import RealClock

from ._channel import CMD_RESET, REPLY_DECISION, REPLY_OFFER, Control, Observation
from ._edges import Edge, EdgeWatch, HoldCap, predict
from ._parallel import seed
from ._protocol import edge_key

if TYPE_CHECKING:
    from ._worker import Worker

OFFER_AFTER = 8  # simulations for a target (corrections re-root, not reset) before an offer
SLICE = 0.002  # plant seconds of one slice of search, between two reads of the observations


class Budget:
    """The real clock's budget: stop at a plant time (``deadline``, set before every slice).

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
    ``sum(max(g - m, 0)) / total``, and ``m`` is where that is ``share`` (an upper bound:
    no slice starts a simulation that would end after the deadline on average).

    A stall longer than twice ``most`` is left out: the most margin allowed would cover
    less than half of it. Such stalls are the host taking the vCPU away, which no margin
    within a period covers (see docs/runtime.md, "The margin").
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


@dataclass(frozen=True, slots=True)
class Pending:
    """A decision this worker published that the plant has not been seen to start."""

    id: int
    action: Any
    tau: int


@dataclass(slots=True)
class Seen:
    """What a batch of new observations asks of the tree."""

    reroot: bool = False  # the root's state is another: a correction, or a move
    moved: bool = False  # the root moves to another moment or edge, not only corrected
    preempt: bool = False  # the edge in force drifted: cut it at the next tick
    handed: np.ndarray | None = None  # another worker's plan, handed over with its decision


class RealEpisode:
    """One real-clock episode of a worker, from its first observation to ``done``.

    The planner's root is the state at plant step ``target``: the end of the edge in force
    and of the ``pending`` decision, or the next tick after a cut. Its decision for
    ``target`` is due at that tick's time less the margin; before it, the worker offers
    its best decision so far (``offers``) whenever that changes.
    """

    def __init__(self, worker: Worker, ctl: Control) -> None:
        self.w, self.ctl = worker, ctl
        cfg = worker.cfg
        last = worker.observation(ctl, ctl.step, wait=True)
        assert last is not None
        self.last: Observation = last
        self.model = worker.model
        self.planner = worker.planner(ctl)
        worker.corrections = worker.preemptions = worker.seeded = 0
        self.watch = EdgeWatch(self.model, cfg.tolerance, cfg.drift, at=last.state)
        self.watched = last.edge_id  # the edge the watch follows
        self.cap = HoldCap(self.planner)
        self.edge_start, self.cut_edge = last.step, False
        self.exec_action, self.exec_end = last.applied_action, last.edge_end
        self.pending: Pending | None = None
        # Anytime publication: the ids of the offers made for a target whose edge the plant
        # has not been seen to start, and the last offer's edge (not for the first decision
        # of an episode, which the plant waits for).
        self.offered: set[int] = set()
        self.offer: tuple[Any, ...] | None = None
        first = ctl.command == CMD_RESET
        self.offering = cfg.offers and not first
        self.begun = not first  # the plant has every first decision
        # Simulations since the last re-root (the reply's figure), and those for the same
        # target before it: a correction re-roots at the same moment with the incumbent
        # plan kept, so the search before it still informs the offers.
        self.sims = self.carried = 0
        if first:
            self.target = ctl.step  # the plant waits for the first decision
            self.planner.reset(last.state)
        else:
            self.target = max(self.exec_end, last.step + 1)
            steps = self.target - last.step
            self.planner.reset(predict(self.model, last.state, self.exec_action, steps))
        worker.budget.restart()  # the waits before the first search are not stalls

    def run(self) -> None:
        """Rounds until the episode is done (or superseded: ``_Superseded`` from a read)."""
        while self.round():
            pass

    def round(self) -> bool:
        """What a worker does between two reads of the observations, in order: the new
        observations, the tree they ask for, a due fit, the plant's start; then the
        decision if due, else a slice of search and an offer. False once the episode is
        done."""
        if not self.w.alive():
            raise SystemExit(0)  # the plant's process is gone
        seen = self.take_in()
        if seen is None:
            return False
        if seen.preempt:
            self.cut()
        elif seen.reroot:
            self.reroot(seen)
        if self.refit():
            self.rebuild(from_observed=seen.preempt)
        self.hear_begun()
        if self.due():
            self.publish()
        elif self.search_slice():
            self.offer_best()
        return True

    # -- the observations ------------------------------------------------------------------

    def take_in(self) -> Seen | None:
        """Every new observation, in order: what it asks of the tree, or None when one
        ends the episode."""
        seen = Seen()
        while True:
            obs = self.w.observation(self.ctl, self.last.step + 1, wait=False)
            if obs is None:
                return seen
            began = self._follow_edge(obs, seen)
            self._settle(obs, began, seen)
            self.exec_action, self.exec_end = obs.applied_action, obs.edge_end
            self.last = obs
            if obs.done:
                return None

    def _follow_edge(self, obs: Observation, seen: Seen) -> bool:
        """The edge watch's side of ``obs``: a correction, a drift to cut, a new edge (True
        when the step that led to ``obs`` began one)."""
        w, cfg, last = self.w, self.w.cfg, self.last
        if obs.step != last.step + 1:  # this worker fell behind the ring: catch up
            self.watch = EdgeWatch(self.model, cfg.tolerance, cfg.drift, at=obs.state)
            self.watched, self.edge_start = obs.edge_id, obs.step
            seen.reroot = seen.moved = True
            w.corrections += 1
            return False
        if w.estimator is not None:
            w.estimator.add(last.state, obs.applied_action, obs.state)
        began = obs.edge_id != self.watched
        if began:
            self.watch.start(last.state, obs.applied_action)
            self.watched, self.edge_start = obs.edge_id, last.step
            if not self.cut_edge:
                self.cap.completed()
            self.cut_edge = False
        # A miss policy may have applied another action than the edge's.
        corrected, drifted = self.watch.step(obs.state, obs.applied_action)
        if corrected:
            seen.reroot = True
            w.corrections += 1
            # Cut the edge only if it has steps left after this observation, and only if
            # the search can ready the cut's decision by its tick (OFFER_AFTER simulations
            # at the measured rate): a model too slow for that would have every drifting
            # step cut, and the plant left with no decision at the edges' ends.
            time_left = obs.time - w.margin - w.clock.now()
            seen.preempt = drifted and obs.step < obs.edge_end and w.rate * time_left >= OFFER_AFTER
        return began

    def _settle(self, obs: Observation, began: bool, seen: Seen) -> None:
        """The pending decision's and the offers' side of ``obs``: the plant started the
        pending decision (on time or late), took an offer, or another worker's candidate."""
        pending = self.pending
        if pending is not None and obs.edge_id == pending.id:
            if obs.edge_end != self.target:  # the plant started it late
                seen.reroot = seen.moved = True
            self._forget()
        elif obs.edge_id in self.offered:  # the plant took an offer: the decision was late
            seen.reroot = seen.moved = True
            self._forget()
            self.offer = None
        elif began and self.w.cfg.members > 1:  # another worker's candidate won the merge
            started = Edge(obs.applied_action, obs.edge_end - self.last.step)
            own = (
                pending is not None
                and edge_key(started) == edge_key(Edge(pending.action, pending.tau))
                and obs.edge_end == self.target
            )  # the same edge as this worker's, in time: its tree is on it already
            seen.reroot = seen.reroot or not own
            seen.moved = seen.moved or not own
            # The winner's plan from the end of its edge, where this tree re-roots.
            seen.handed = None if own else self.w.channel.read_plan(obs.edge_id)
            self._forget()
            self.offer = None

    def _forget(self) -> None:
        self.pending = None
        self.offered.clear()

    # -- the tree --------------------------------------------------------------------------

    def root(self) -> Any:
        """The state at ``target`` as the model predicts it: the newest observation's,
        carried to the end of the edge in force and through the pending decision."""
        last, model = self.last, self.model
        root = predict(model, last.state, self.exec_action, self.exec_end - last.step)
        if self.pending is not None:
            root = predict(model, root, self.pending.action, self.pending.tau)
        return root

    def cut(self) -> None:
        """The edge in force drifted: the next decision starts at the next tick, searched
        from the observed state."""
        self.w.preemptions += 1
        self.cap.cut(self.last.step - self.edge_start)
        self.cut_edge = True
        self.pending, self.target, self.offer = None, self.last.step, None
        self.planner.correct(self.last.state)
        self.sims = self.carried = 0

    def reroot(self, seen: Seen) -> None:
        """A correction (the same moment, the incumbent plan kept) or a move (another
        moment or edge: the search before it no longer counts toward an offer)."""
        moment = self.exec_end if self.pending is None else self.exec_end + self.pending.tau
        self.planner.correct(self.root())
        if seen.handed is not None and self.pending is None:
            seed(self.planner, seen.handed)
            self.w.seeded += 1
        self.carried = 0 if seen.moved else self.carried + self.sims
        self.target, self.sims, self.offer = moment, 0, None

    def deadline(self) -> float:
        """Plant time at which the decision for ``target`` is published: observation times
        are tick times, so ticks ahead are counted from the newest."""
        last = self.last
        return last.time + (self.target - last.step) * self.w.cfg.period - self.w.margin

    def refit(self) -> bool:
        """One slice of a due fit, if the next deadline leaves time for it; True when a
        refit model was adopted."""
        est = self.w.estimator
        return est is not None and est.due and self.w.learn(self.last.step, self.deadline())

    def rebuild(self, from_observed: bool) -> None:
        """The next decision on the refit model: a new tree, rooted at the observed state
        after a cut in this round, else at :meth:`root`."""
        self.model = self.watch.model = self.w.model
        self.planner = self.w.planner(self.ctl)
        self.cap.rebind(self.planner)
        self.planner.reset(self.last.state if from_observed else self.root())
        self.sims = self.carried = 0
        self.offer = None

    # -- the plant's side ------------------------------------------------------------------

    def hear_begun(self) -> None:
        """The plant waits for every worker's first decision of an episode: until it says
        it has them all, nothing more is published, or a later decision (an offer) would
        stand in the reply slot when the plant reads it for the first. It says when its
        step 0 began: a plant that began late has the deadlines counted from then."""
        if self.begun:
            return
        t = self.w.channel.begun_at(self.ctl.episode)
        if t is None:
            return
        self.begun = True
        if self.last.step == self.ctl.step and t != self.last.time:
            self.last = dataclasses.replace(self.last, time=t)

    @property
    def held(self) -> bool:
        """Nothing is published until the plant began: its first decisions are out."""
        return not self.begun and self.pending is not None

    def due(self) -> bool:
        return self.w.clock.expired(self.deadline()) and self.planner.can_decide and not self.held

    def publish(self) -> None:
        """The decision for ``target``: published, the margin relearned, the tree advanced
        to the decision's end (the next target)."""
        w, planner = self.w, self.planner
        d = planner.decide()
        w.reply(
            self.ctl, self.target, REPLY_DECISION, d, w.shared(planner, d), start=self.target,
            sims=self.sims,
        )  # fmt: skip
        w.margin = learned_margin(w.budget.gaps, w.cfg.margin, w.cfg.margin_cap)
        w.budget.published()
        self.pending = Pending(w.decision_id, d.action, int(d.tau))
        planner.advance(d)
        self.target += int(d.tau)
        self.sims = self.carried = 0
        self.offer, self.offering = None, w.cfg.offers

    def search_slice(self) -> bool:
        """At most :data:`SLICE` of search, so that observations are read while the edge
        executes; no simulation starts that would end after the deadline (an emulator's
        can take a good part of a period). True when the planner could decide after the
        slice (else it got one more simulation, and nothing is offered)."""
        w, planner, clock = self.w, self.planner, self.w.clock
        t0 = clock.now()
        w.channel.beat(t0)
        lead = 1.0 / w.rate if w.rate > 0.0 else 0.0  # one simulation's time
        slice_end = t0 + SLICE * w.cfg.scale
        if not self.held:
            slice_end = min(self.deadline() - lead, slice_end)
        w.budget.deadline = slice_end
        n = planner.improve(budget=w.budget)
        self.sims += n
        if n:  # a moving average: one fast slice (a terminal root) must not dominate
            rate = n / max(clock.now() - t0, 1e-6)
            w.rate = rate if w.rate == 0.0 else 0.9 * w.rate + 0.1 * rate
        if not planner.can_decide:
            self.sims += planner.improve(1)
            return False
        return True

    def offer_best(self) -> None:
        """Anytime publication: the best decision so far for ``target``, offered when it
        differs from the last offer, once the search has had :data:`OFFER_AFTER`
        simulations for it."""
        w, planner = self.w, self.planner
        if not self.offering or self.pending is not None:
            return
        if self.carried + self.sims < OFFER_AFTER:
            return
        d = planner.decide()
        key = edge_key(d)
        if key != self.offer:  # the best so far changed: offer it in place of the last
            w.reply(
                self.ctl, self.target, REPLY_OFFER, d, w.shared(planner, d), start=self.target,
                sims=self.sims,
            )  # fmt: skip
            self.offered.add(w.decision_id)
            self.offer = key
