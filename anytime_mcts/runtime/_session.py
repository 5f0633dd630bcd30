"""The planner's side of an episode under the simulated clock, one base step at a time.

The inline runner and the worker process run this same code, so an asynchronous run with the
simulated clock makes exactly the planner calls of an inline run.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from .._model import Model, same_state
from ._protocol import AnytimePlanner, DecisionLike


@dataclass(frozen=True, slots=True)
class Hold:
    """The decision due now was not ready: hold the current action one more base step."""


HOLD = Hold()


def predict(model: Model, state: Any, action: Any, steps: int) -> Any:
    """The model's state after holding ``action`` for ``steps`` base steps."""
    for _ in range(steps):
        state, _, _ = model.step(state, action)
    return state


class PlannerSession:
    """Budget rule: the first decision gets ``sims_per_step`` simulations while the plant
    waits; while an edge executes, the next decision is searched from the state predicted at
    its end, ``sims_per_step`` simulations during each base step (:meth:`think`).

    Corrections (:meth:`observe`): after every plant step the observed state is compared with
    the model's prediction; on a mismatch the root is re-predicted from the observation. A
    rebuild on the last step of an edge leaves no simulation for the decision: it is missed,
    and the plant holds the action one more base step while the planner searches from the
    state after it.
    """

    def __init__(
        self, planner: AnytimePlanner, model: Model, sims_per_step: int, tolerance: float = 0.0
    ) -> None:
        self.planner = planner
        self.model = model
        self.sims_per_step = sims_per_step
        self.tolerance = tolerance
        self.corrections = 0
        self.misses = 0
        self.decisions = 0
        self.simulations = 0  # since the current decision began
        self.decision_sims = 0  # simulations behind the newest decision
        self.action: Any = None
        self._left = 0
        self._predicted: Any = None

    def start(self, state: Any) -> DecisionLike:
        self.planner.reset(state)
        self.simulations = self.planner.improve(self.sims_per_step)
        return self._decide(state)

    def think(self) -> int:
        """One base step's worth of search."""
        n = self.planner.improve(self.sims_per_step)
        self.simulations += n
        return n

    def observe(self, state: Any) -> DecisionLike | Hold | None:
        """The plant's state after one more step: None while the edge goes on, else what the
        plant does next."""
        self._left -= 1
        predicted, _, _ = self.model.step(self._predicted, self.action)
        if not same_state(state, predicted, self.tolerance):
            self.corrections += 1
            self.planner.correct(predict(self.model, state, self.action, self._left))
            predicted = state
        self._predicted = predicted
        if self._left > 0:
            return None
        if not self.planner.can_decide:
            self.misses += 1
            self._left = 1
            self.planner.correct(predict(self.model, state, self.action, 1))
            return HOLD
        return self._decide(state)

    def _decide(self, state: Any) -> DecisionLike:
        decision = self.planner.decide()
        self.decisions += 1
        self.action = decision.action
        self._left = int(decision.tau)
        self._predicted = state
        self.planner.advance(decision)
        self.decision_sims = self.simulations
        self.simulations = 0
        return decision
