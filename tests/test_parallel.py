"""Root parallelisation in one process: the merge rule, the group's calls, episodes."""

from __future__ import annotations

import dataclasses
import io
import json
import os
import signal
import threading
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pytest

import plants
from anytime_mcts import Box, ConfigError
from anytime_mcts.app.compose import planner_config
from anytime_mcts.runtime import (
    RootParallel,
    Runtime,
    RuntimeConfig,
    estimator_for,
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


# -- several planning workers in the runtime --------------------------------------------


@pytest.mark.parametrize(
    "options",
    [{}, {"actuator_noise": 0.2}, {"params": {"m": 1.3}}],
    ids=["exact", "noisy", "heavier"],
)
def test_two_planning_workers_in_the_simulated_clock_are_the_inline_run_with_two_planners(
    options,
):
    # The plant merges the workers' candidates and each worker follows the decision, as
    # RootParallel does in one process: bit for bit, corrections, a refit model and all.
    plant = plants.make("Pendulum-v1", **options)
    cfg = dataclasses.replace(planner_config(plant, "ssp"), depth=30)
    model = plant.model_spec.build()
    adapt = "auto" if "params" in options else "off"
    est = estimator_for(plant, model, adapt)  # one for the run: what it learns carries on

    def inline(seed: int) -> Any:
        return run_episode_inline(
            plant, model, planner_spec(cfg).build, sims_per_step=30, seed=seed, max_steps=80,
            planners=2, estimator=est,
        )  # fmt: skip

    expected = [inline(4), inline(5)]
    rcfg = RuntimeConfig(clock="sim", sims_per_step=30, max_steps=80, planners=2, adapt=adapt)
    with Runtime(plant, planner_spec(cfg), rcfg) as rt:
        assert rt.planners == 2 and rt.spare is None  # the other worker stands in
        got = rt.run(2, seed=4)
    one = run_episode_inline(
        plant, model, planner_spec(cfg).build, sims_per_step=30, seed=4, max_steps=80
    )
    for a, b in zip(got, expected, strict=True):
        assert (a.total_return, a.steps, a.decisions, a.tau_hist) == (
            b.total_return, b.steps, b.decisions, b.tau_hist,
        )  # fmt: skip
        assert (a.corrections, a.misses) == (b.corrections, b.misses)
    assert got[0].total_return != one.total_return  # the second worker changed decisions
    if adapt == "auto":
        assert got[0].adoptions == 1 and got[0].parameters["m"] == pytest.approx(1.3, rel=0.03)


def test_a_planning_worker_that_dies_costs_no_decision_and_is_replaced_in_the_background():
    plant = plants.make("Pendulum-v1")
    tel = io.StringIO()
    rcfg = RuntimeConfig(clock="real", planners=2, max_steps=200, scale=0.5)
    with Runtime(plant, planner_spec(planner_config(plant, "ssp")), rcfg, telemetry=tel) as rt:
        victim = rt.links[1].workers.active
        assert victim is not None and rt.spare is None
        timer = threading.Timer(2.0, os.kill, (victim.process.pid, signal.SIGKILL))
        timer.start()
        try:
            with pytest.warns(RuntimeWarning, match=r"worker \d+ failed .*; replaced"):
                (ep,) = rt.run(1, seed=0)
        finally:
            timer.cancel()
        replacement = rt.links[1].workers.active
    events = [json.loads(line) for line in tel.getvalue().splitlines()]
    events = [e for e in events if "event" in e]
    at = {e["event"]: i for i, e in reversed(list(enumerate(events)))}  # first of each
    lost, takeover = events[at["worker_lost"]], events[at["takeover"]]
    assert lost["worker"] == victim.id and ep.restarts == 1
    assert ep.steps == 200 and ep.misses == 0
    # The other worker went on deciding alone (which candidate wins a merge is the
    # searches' business: on a busy machine one may win them all), and the replacement
    # took over in the background.
    survivor = rt.links[0].workers.active.id
    between = [e for e in events[at["worker_lost"] : at["takeover"]] if e["event"] == "decision"]
    assert between and {d["worker"] for d in between} == {survivor}
    assert takeover["worker"] == replacement.id != victim.id
    winners = {e["worker"] for e in events if e["event"] == "decision"}
    assert winners <= {survivor, victim.id, replacement.id}


@pytest.mark.parametrize("bad", [0, -1, 1.5, True, "2", 65])
def test_a_bad_number_of_planners_is_one_line(bad):
    with pytest.raises(ConfigError, match=r"planners is .*; allowed: an integer from 1 to 64"):
        RuntimeConfig(planners=bad)


def test_run_with_two_planners_is_the_same_inline_and_async(capsys):
    from anytime_mcts.app.cli import main

    def run(*mode: str) -> list[float]:
        argv = ["run", "--plant", "Pendulum-v1", "--clock", "sim", "--planners", "2",
                "--sims-per-step", "20", "--max-steps", "40", "--episodes", "2",
                "--json"]  # fmt: skip
        assert main([*argv, *mode]) == 0
        return [e["return"] for e in json.loads(capsys.readouterr().out)["episodes"]]

    inline = run("--mode", "inline")
    assert run("--mode", "async") == inline
    assert run("--mode", "inline", "--planners", "1") != inline
