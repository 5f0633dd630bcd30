"""Episodes in one process with the simulated clock: the reference every other mode matches."""

from __future__ import annotations

import math
import statistics
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from .._config import SSPConfig
from .._errors import ConfigError
from .._model import Model
from .._planner import SSPPlanner
from ._plant import Plant


@dataclass(frozen=True, slots=True)
class EpisodeResult:
    """One episode: its seed, return, base steps, decisions and how often each tau was chosen."""

    seed: int
    ret: float
    steps: int
    decisions: int
    tau_hist: dict[int, int]
    corrections: int  # tree rebuilds after the plant differed from the prediction
    misses: int  # decisions not ready in time (the plant held the action one more step)
    terminated: bool  # the plant reported termination (MountainCar: the goal)

    def to_json(self) -> dict[str, Any]:
        return {
            "seed": self.seed,
            "return": self.ret,
            "steps": self.steps,
            "decisions": self.decisions,
            "tau_hist": {str(k): v for k, v in sorted(self.tau_hist.items())},
            "corrections": self.corrections,
            "misses": self.misses,
            "terminated": self.terminated,
        }


PlannerFactory = Callable[[Model, int], SSPPlanner]


def ssp_factory(config: SSPConfig) -> PlannerFactory:
    """Planners of ``config`` for a model, seeded per episode."""

    def make(model: Model, seed: int) -> SSPPlanner:
        return SSPPlanner(model, config, seed=seed)

    return make


def run_episode_inline(
    plant: Plant,
    model: Model,
    make_planner: PlannerFactory,
    *,
    sims_per_step: int,
    seed: int,
    max_steps: int | None = None,
    on_step: Callable[[int, Any, float], None] | None = None,
) -> EpisodeResult:
    """Run one episode with the simulated clock, planner and plant in lockstep.

    Budget rule: the first decision gets ``sims_per_step`` simulations while the plant waits;
    while decision i-1 executes for tau_{i-1} base steps, decision i is searched from the
    state predicted at its end, ``sims_per_step`` simulations during each base step.

    Corrections: after every plant step the observed state is compared with the model's
    prediction; on a mismatch the root is re-predicted from the observation and the tree
    rebuilt. A rebuild on the last step of an edge leaves the new tree no simulation: that
    decision is missed, and the plant holds the action one more base step (the runtime's
    default miss policy) while the planner searches from the state after it.
    """
    if sims_per_step < 1:
        raise ConfigError(f"sims_per_step is {sims_per_step}; allowed: an integer >= 1")
    state = plant.reset(seed)
    planner = make_planner(model, seed)
    planner.reset(state)
    planner.improve(sims_per_step)
    decision = planner.decide()
    total, steps, decisions, corrections, misses = 0.0, 0, 1, 0, 0
    taus: Counter[int] = Counter()
    terminated = False
    while True:
        taus[decision.tau] += 1
        action = decision.action
        planner.advance(decision)
        predicted = state
        left = decision.tau
        while left > 0:
            planner.improve(sims_per_step)
            result = plant.step(action)
            left -= 1
            total += result.reward
            steps += 1
            if on_step is not None:
                on_step(steps, action, result.reward)
            terminated = result.terminated
            if result.terminated or result.truncated or steps == max_steps:
                return EpisodeResult(
                    seed, total, steps, decisions, dict(taus), corrections, misses, terminated
                )
            predicted, _, _ = model.step(predicted, action)
            state = plant.state()
            if not _same(state, predicted):
                corrections += 1
                predicted = state
                planner.reset(_predict(model, state, action, left))
            if left == 0 and not planner.can_decide:
                misses += 1
                left = 1
                planner.reset(_predict(model, state, action, 1))
        decision = planner.decide()
        decisions += 1


def _predict(model: Model, state: Any, action: Any, steps: int) -> Any:
    for _ in range(steps):
        state, _, _ = model.step(state, action)
    return state


def _same(a: Any, b: Any) -> bool:
    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        return bool(np.array_equal(a, b))
    return bool(a == b)


# Two-sided 97.5% quantiles of Student's t for 1..30 degrees of freedom.
_T975 = (
    12.706, 4.303, 3.182, 2.776, 2.571, 2.447, 2.365, 2.306, 2.262, 2.228,
    2.201, 2.179, 2.160, 2.145, 2.131, 2.120, 2.110, 2.101, 2.093, 2.086,
    2.080, 2.074, 2.069, 2.064, 2.060, 2.056, 2.052, 2.048, 2.045, 2.042,
)  # fmt: skip


def ci95(values: list[float]) -> float:
    """Half-width of the 95% confidence interval of the mean (Student t); 0 for one value."""
    n = len(values)
    if n < 2:
        return 0.0
    t = _T975[n - 2] if n - 1 <= len(_T975) else 1.96
    return t * statistics.stdev(values) / math.sqrt(n)
