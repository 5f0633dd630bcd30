"""The planner's side of an episode under the simulated clock, one base step at a time.

The simulated clock is a deterministic model of the real one. The plant computes a step at
once, so the observation of the state at tick k + 1 reaches the planner at tick k, a whole
period before it is due; the worker then searches ``sims_per_step`` simulations (one period
at that rate) from a root that already includes the observation, and decides at tick
k + 1 if an edge ends there. A real-clock worker does the same with wall time: it reads the
observation, re-roots, and searches until the deadline.

The inline runner and the worker process run this same code, so an asynchronous run with the
simulated clock makes exactly the planner calls of an inline run.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from .._errors import ConfigError
from .._model import Model
from ._edges import Drift, EdgeWatch, HoldCap, predict
from ._estimate import Estimator
from ._protocol import AnytimePlanner, DecisionLike


@dataclass(frozen=True, slots=True)
class Missed:
    """The decision due now was not ready: hold the current action one more base step."""


MISSED = Missed()


def first_sims(periods: float, sims_per_step: int) -> int:
    """The simulated clock's budget of an episode's first decision: ``periods`` periods of
    ``sims_per_step`` (see :func:`~._defaults.first_periods`)."""
    return max(1, round(periods * sims_per_step))


class PlannerSession:
    """Budget rule: the first decision gets ``first_sims`` simulations while the plant
    waits (default ``sims_per_step``); then every observation is followed by
    ``sims_per_step`` simulations (one period), and a decision is taken at the tick where
    the edge ends.

    Corrections (:meth:`observe`): the observed state is compared with the model's
    prediction; on a mismatch the root is re-predicted from the observation to the end of
    the edge, and the search goes on for that deadline. With ``drift``, a plant that has
    left the decision's trajectory too far cuts the edge (a pre-emption): the planner
    re-roots at the observed state and decides at the next tick. When the planner has
    nothing to decide at the end of an edge, the decision is missed and the plant holds the
    action one more base step.

    With an ``estimator`` every observed step is a transition it fits the model's parameters
    to; an adopted fit replaces the model at once, and the planner is built anew on it by
    ``rebuild`` and reset at the state the refit model predicts at the end of the edge in
    force (the old tree's values were searched on the wrong model), so the next decision is
    searched on the refit model.
    """

    def __init__(
        self,
        planner: AnytimePlanner,
        model: Model,
        sims_per_step: int,
        tolerance: float = 0.0,
        drift: Drift | None = None,
        estimator: Estimator | None = None,
        rebuild: Callable[[Model], AnytimePlanner] | None = None,
        first_sims: int | None = None,
    ) -> None:
        if (estimator is None) != (rebuild is None):
            raise ConfigError("an estimator needs rebuild, the planner's factory on a model")
        self.planner = planner
        self.model = model
        self.estimator = estimator
        self._rebuild = rebuild
        self.sims_per_step = sims_per_step
        self.first_sims = sims_per_step if first_sims is None else first_sims
        self.corrections = 0
        self.preemptions = 0
        self.misses = 0
        self.decisions = 0
        self.simulations = 0  # since the current decision began
        self.decision_sims = 0  # simulations behind the newest decision
        self.action: Any = None
        self._left = 0
        self._tau = 0
        self._watch = EdgeWatch(model, tolerance, drift)
        self._cap = HoldCap(planner)
        self._cut = False
        self._decided_at: Any = None  # the state the newest decision was taken at

    def start(self, state: Any) -> DecisionLike:
        self.planner.reset(state)
        self.simulations = self.planner.improve(self.first_sims)
        return self._decide(state)

    def observe(self, state: Any) -> DecisionLike | Missed | None:
        """The plant's state after one more step, one period before it is due: re-root if
        needed, search for one period, then None while the edge goes on, else what the
        plant does next."""
        self._left -= 1
        if self.estimator is not None:  # the watch's prediction is from the last observation
            self.estimator.add(self._watch.predicted, self.action, state)
        corrected, drifted = self._watch.step(state)
        if corrected:
            self.corrections += 1
            if drifted and self._left > 0:
                self.preemptions += 1
                self._cap.cut(self._tau - self._left)
                self._cut = True
                self._left = 0
            self.planner.correct(predict(self.model, state, self.action, self._left))
        if self.estimator is not None:
            refit = self.estimator.step()
            if refit is not None:  # the next decision is searched on it, from its prediction
                self._adopt(refit, predict(refit, state, self.action, self._left))
        self.simulations += self.planner.improve(self.sims_per_step)
        if self._left > 0:
            return None
        if not self.planner.can_decide:
            self.misses += 1
            self._left = 1
            self.planner.correct(predict(self.model, state, self.action, 1))
            return MISSED
        return self._decide(state)

    def _decide(self, state: Any) -> DecisionLike:
        decision = self.planner.decide()
        if self.decisions and not self._cut:
            self._cap.completed()
        self._cut = False
        self.decisions += 1
        self.action = decision.action
        self._left = self._tau = int(decision.tau)
        self._watch.start(state, decision.action)
        self._decided_at = state
        self.planner.advance(decision)
        self.decision_sims = self.simulations
        self.simulations = 0
        return decision

    def follow(self, decision: DecisionLike, plan: Any = None) -> bool:
        """The plant started ``decision`` in place of the one this session just took (or
        held the action one more step, ``tau`` 1, for a miss): with several planning
        workers, another's candidate won the merge. The planner (a
        :class:`~._parallel.Member`) follows it, starting from ``plan`` (the winner's,
        when it handed one over), and the edge in force is that one. True when it was
        this session's own edge (nothing changed)."""
        follow = getattr(self.planner, "follow", None)
        if follow is None:
            raise ConfigError("follow needs a planner of a group (a Member)")
        if follow(decision, plan):
            return True
        self.action = decision.action
        self._left = self._tau = int(decision.tau)
        self._watch.start(self._decided_at, decision.action)
        return False

    def _adopt(self, model: Model, root: Any) -> None:
        assert self._rebuild is not None
        self.model = self._watch.model = model
        self.planner = self._rebuild(model)
        self._cap.rebind(self.planner)
        self.planner.reset(root)
