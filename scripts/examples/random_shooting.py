"""A non-MCTS anytime planner for the runtime: random shooting over held actions.

Each "simulation" draws a random plan of (action, tau) pieces up to the horizon, rolls it
out with the model and keeps the best plan's first piece. Run it with:

    from anytime_mcts.runtime import PlannerSpec
    spec = PlannerSpec("random_shooting:make", {"horizon": 30, "tau_max": 5})

(with this folder on ``sys.path``).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from anytime_mcts import Box, PlannerStateError, simulation_limit


@dataclass(frozen=True, slots=True)
class Choice:
    action: Any
    tau: int
    value: float


class RandomShooting:
    def __init__(self, model: Any, seed: int, horizon: int = 30, tau_max: int = 5) -> None:
        self.model, self.horizon, self.tau_max = model, horizon, tau_max
        self.rng = np.random.default_rng(seed)
        self.state: Any = None
        self.best: Choice | None = None

    def _action(self) -> Any:
        space = self.model.action_space
        if isinstance(space, Box):
            return float(self.rng.uniform(space.low, space.high))
        return int(self.rng.integers(space.n))

    def reset(self, state: Any) -> None:
        self.state, self.best = state, None

    def correct(self, state: Any) -> None:
        self.reset(state)

    def improve(self, simulations: int | None = None, budget: Any = None) -> int:
        if self.state is None:
            raise PlannerStateError("no root yet: call reset(state) first")
        limit = simulation_limit(simulations, budget)  # a ConfigError for a bad count
        done = 0
        while done < limit and not (budget is not None and budget.exhausted(done)):
            first: tuple[Any, int] | None = None
            state, total, t = self.state, 0.0, 0
            while t < self.horizon:
                a, tau = self._action(), int(self.rng.integers(1, self.tau_max + 1))
                first = first or (a, tau)
                for _ in range(tau):
                    state, r, terminal = self.model.step(state, a)
                    total += r
                    t += 1
                    if terminal:
                        t = self.horizon
                        break
            assert first is not None
            if self.best is None or total > self.best.value:
                self.best = Choice(first[0], first[1], total)
            done += 1
        return done

    @property
    def can_decide(self) -> bool:
        return self.best is not None

    def decide(self) -> Choice:
        if self.best is None:
            raise PlannerStateError("no plan yet: call improve first")
        return self.best

    def advance(self, decision: Choice, observed_state: Any = None) -> bool:
        state = self.state
        for _ in range(decision.tau):
            state, _, _ = self.model.step(state, decision.action)
        self.reset(state if observed_state is None else observed_state)
        return False


def make(model: Any, seed: int, **kwargs: Any) -> RandomShooting:
    return RandomShooting(model, seed, **kwargs)
