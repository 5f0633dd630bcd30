"""Root parallelisation in one process: the merge rule, the group's calls, episodes."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pytest

import plants
from anytime_mcts import Box, ConfigError
from anytime_mcts.app.compose import planner_config
from anytime_mcts.runtime import (
    RootParallel,
    merge,
    planner_seed,
    planner_spec,
    run_episode_inline,
)


@dataclass
class D:
    action: Any
    tau: int
    value: float = 0.0
    visits: int = 1
    best: float = float("nan")


def test_a_deterministic_model_takes_the_best_backed_up_value_ties_as_one_tree_does():
    assert merge([D(0.0, 1, best=1.0), D(1.0, 1, best=3.0), D(2.0, 1, best=2.0)], True) == 1
    # equal values: the longer hold, then the more visited, then the first planner
    assert merge([D(0.0, 1, best=3.0), D(1.0, 4, best=3.0)], True) == 1
    assert merge([D(0.0, 2, best=3.0, visits=5), D(1.0, 2, best=3.0, visits=9)], True) == 1
    assert merge([D(0.0, 2, best=3.0), D(1.0, 2, best=3.0)], True) == 0
    # the mean return ranks the candidates of planners that give no backed-up value
    assert merge([D(0.0, 1, value=-1.0), D(1.0, 1, value=-0.5)], True) == 1


def test_a_stochastic_model_pools_the_evidence_of_the_same_edge_not_the_luckiest_sample():
    lucky = D(0.5, 2, value=5.0, visits=10)  # one tree's few good samples of an edge
    same = D(0.5, 2, value=-5.0, visits=30)  # another tree's many of the same edge
    other = D(-1.0, 1, value=1.0, visits=5)
    assert merge([lucky, same, other], False) == 2  # pooled: (50 - 150) / 40 = -2.5 < 1
    assert merge([lucky, other], False) == 0  # alone, its value is all there is
    # equal pooled values: the edge with more visits
    assert merge([D(0.0, 1, value=1.0, visits=3), D(1.0, 1, value=1.0, visits=4)], False) == 1
    with pytest.raises(ConfigError):
        merge([], True)


class Line:
    """A model on the line: the state moves by the action, reward minus the distance."""

    action_space = Box(-1.0, 1.0)

    def step(self, state: Any, action: Any) -> tuple[Any, float, bool]:
        nxt = np.asarray(state, np.float64) + float(action)
        return nxt, -abs(float(nxt[0])), False


@dataclass
class Fake:
    """A planner that proposes ``proposal`` and records what it is told."""

    proposal: D
    calls: list[tuple[str, Any]] = field(default_factory=list)

    def reset(self, state: Any) -> None:
        self.calls.append(("reset", np.asarray(state).tolist()))

    def correct(self, state: Any) -> None:
        self.calls.append(("correct", np.asarray(state).tolist()))

    def improve(self, simulations: Any = None, budget: Any = None) -> int:
        self.calls.append(("improve", simulations))
        return int(simulations)

    @property
    def can_decide(self) -> bool:
        return True

    def decide(self) -> D:
        return self.proposal

    def advance(self, decision: Any, observed_state: Any = None) -> bool:
        self.calls.append(("advance", (decision.action, decision.tau)))
        return True

    def limit_tau(self, cap: Any) -> None:
        self.calls.append(("limit_tau", cap))


def test_every_planner_follows_the_decision_the_others_from_its_predicted_end():
    a, b, c = Fake(D(0.5, 2, best=1.0)), Fake(D(-0.5, 1, best=2.0)), Fake(D(-0.5, 1, best=0.0))
    group = RootParallel([a, b, c], Line())
    group.reset(np.array([3.0]))
    assert group.improve(10) == 30  # each planner its own budget
    d = group.decide()
    assert (d.action, d.tau, group.winner) == (-0.5, 1, 1)
    assert group.advance(d)
    assert b.calls[-1] == c.calls[-1] == ("advance", (-0.5, 1))  # the same edge: advance
    assert a.calls[-1] == ("reset", [2.5])  # another: reset at 3.0 - 0.5, the edge's end
    group.limit_tau(3)
    assert all(p.calls[-1] == ("limit_tau", 3) for p in (a, b, c))
    with pytest.raises(ConfigError, match="simulated clock"):
        group.improve(budget=object())


def test_one_planner_is_todays_planner_and_two_search_apart_and_repeat():
    plant = plants.make("Pendulum-v1")
    cfg = dataclasses.replace(planner_config(plant, "ssp"), depth=20)
    model = plant.model_spec.build()
    make = planner_spec(cfg).build

    def episode(n: int) -> Any:
        return run_episode_inline(
            plant, model, make, sims_per_step=20, seed=3, max_steps=200, planners=n
        )

    one, default = (
        episode(1),
        run_episode_inline(plant, model, make, sims_per_step=20, seed=3, max_steps=200),
    )
    assert one == default
    two, again = episode(2), episode(2)
    assert two == again  # deterministic: the same seed gives the same episode
    assert two.total_return != one.total_return  # the second tree changed the decisions
    assert planner_seed(3, 0) == 3 and planner_seed(3, 1) != 3
    for bad in (0, -1, 1.5, True, "2"):
        with pytest.raises(ConfigError, match=r"planners is .*; allowed: an integer >= 1"):
            episode(bad)
