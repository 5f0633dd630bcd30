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
from contracts import deadlines_met, reply

import plants
from anytime_mcts import Box, ConfigError, ModelError
from anytime_mcts.app.compose import planner_config
from anytime_mcts.runtime import (
    Runtime,
    RuntimeConfig,
    estimator_for,
    planner_spec,
    run_episode_inline,
)
from anytime_mcts.runtime._edges import predict
from anytime_mcts.runtime._parallel import Member, RootParallel, merge, plan_after, planner_seed
from anytime_mcts.runtime._protocol import edge_key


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


def _pendulum_group(seed: int) -> tuple[RootParallel, Any]:
    plant = plants.make("Pendulum-v1")
    cfg = dataclasses.replace(planner_config(plant, "ssp"), depth=20)
    model = plant.model_spec.build()
    make = planner_spec(cfg).build
    group = RootParallel([make(model, planner_seed(seed, i)) for i in range(2)], model)
    group.reset(plant.reset(seed))
    return group, model


def test_the_winners_plan_reaches_a_planner_that_lacked_its_edge_and_its_search_starts_from_it():
    for seed in range(20):  # a root where the two trees propose different edges
        group, _ = _pendulum_group(seed)
        group.improve(40)
        d = group.decide()
        loser = 1 - group.winner
        if edge_key(group._candidates[loser]) != edge_key(d):
            break
    else:
        pytest.fail("no seed of 20 where the two planners' candidates differ")
    winner = group.planners[group.winner]
    plan = winner.incumbent_plan()
    assert np.all(plan[: d.tau] == d.action)  # the winner's plan begins with its edge
    expected = plan_after(winner, d)
    np.testing.assert_array_equal(expected, plan[d.tau :])
    group.advance(d)
    other = group.planners[loser]
    np.testing.assert_array_equal(other.incumbent_plan(), expected)  # handed over
    # Its next search starts from it: the first edge holds the plan's first action as
    # long as the plan holds it, and that simulation's return becomes the plan's.
    other.improve(1)
    (edge,) = other.root_edges()
    run = int(np.argmax(expected[:, 0] != expected[0, 0])) or len(expected)
    assert edge.action == expected[0, 0]
    assert edge.tau == min(run, other.tau_limit)
    # and the winner keeps its own subtree and plan, shifted past the edge
    np.testing.assert_array_equal(winner.incumbent_plan(), expected)


def test_a_plan_that_does_not_begin_with_the_decision_is_not_handed_over():
    group, _ = _pendulum_group(0)
    group.improve(40)
    d = group.decide()
    p = group.planners[group.winner]
    other = D(-float(np.asarray(d.action)) if float(np.asarray(d.action)) else 1.0, d.tau)
    assert plan_after(p, other) is None  # its plan starts with another action
    assert plan_after(Fake(d), d) is None  # a planner that shares no plan


def test_a_member_that_lost_starts_from_the_plan_handed_over_with_the_decision():
    group, model = _pendulum_group(1)
    member = Member(group.planners[0], model)
    state = np.asarray(group.planners[0].root_state)
    member.reset(state)
    member.improve(40)
    own = member.decide()
    member.advance(own)
    foreign = D(-float(own.action) if float(own.action) else 1.0, own.tau)
    plan = np.linspace(-1.0, 1.0, 12).reshape(-1, 1)
    assert member.follow(foreign, plan) is False
    np.testing.assert_array_equal(member.planner.incumbent_plan(), plan)
    np.testing.assert_allclose(
        member.planner.root_state, predict(model, state, foreign.action, foreign.tau)
    )


def test_the_channel_carries_a_plan_beside_the_estimate_and_hands_it_for_one_decision():
    from anytime_mcts.runtime._channel import Channel

    ch = Channel.create(64, action_dim=2, estimate_len=4, plan_len=2 * 5)
    try:
        plan = np.arange(10.0).reshape(5, 2)
        estimate = (1.0, 7.0, 1.3, 0.01)
        ch.send_reply(
            reply(
                for_step=5,
                decision_id=9,
                start_step=5,
                tau=3,
                action=np.array([0.5, -0.5]),
                sims=10,
                estimate=estimate,
                plan=plan.tobytes(),
            )
        )
        _, r = ch.read_reply()
        assert r.estimate == estimate
        np.testing.assert_array_equal(np.frombuffer(r.plan).reshape(5, 2), plan)
        assert ch.read_plan(9) is None  # nothing handed over yet
        ch.send_plan(9, r.plan)
        np.testing.assert_array_equal(ch.read_plan(9), plan)
        assert ch.read_plan(10) is None  # a plan is for its own decision only
        with pytest.raises(ModelError, match="2 estimate values; the channel carries 4"):
            ch.send_reply(
                reply(
                    for_step=5,
                    decision_id=9,
                    start_step=5,
                    tau=3,
                    sims=10,
                    estimate=(1.0, 2.0),
                    plan=plan.tobytes(),
                )
            )
        ch.clear_reply()
        assert ch.read_reply()[1].episode == 0
    finally:
        ch.close()


# -- several planning workers in the runtime --------------------------------------------


@pytest.mark.slow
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
        sup = rt.controller.supervisor
        assert len(sup.links) == 2 and sup.spare is None  # the other worker stands in
        got = rt.run(2, seed=4)
        # The worker whose candidate lost re-rooted from the winner's plan, as in RootParallel.
        assert sum(link.channel.read_reply()[1].seeded for link in sup.links) > 0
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


@pytest.mark.slow
def test_a_planning_worker_that_dies_costs_no_decision_and_is_replaced_in_the_background():
    plant = plants.make("Pendulum-v1")
    tel = io.StringIO()
    rcfg = RuntimeConfig(clock="real", planners=2, max_steps=200, scale=0.5)
    with Runtime(plant, planner_spec(planner_config(plant, "ssp")), rcfg, telemetry=tel) as rt:
        victim = rt.controller.supervisor.links[1].workers.active
        assert victim is not None and rt.controller.supervisor.spare is None
        timer = threading.Timer(2.0, os.kill, (victim.process.pid, signal.SIGKILL))
        timer.start()
        try:
            with pytest.warns(RuntimeWarning, match=r"worker \d+ failed .*; replaced"):
                (ep,) = rt.run(1, seed=0)
        finally:
            timer.cancel()
        replacement = rt.controller.supervisor.links[1].workers.active
        # Every merge has a loser (continuous actions: the candidates differ), which
        # re-roots from the winner's plan.
        links = rt.controller.supervisor.links
        assert sum(link.reply.seeded for link in links if link.reply is not None) > 0
    events = [json.loads(line) for line in tel.getvalue().splitlines()]
    events = [e for e in events if "event" in e]
    at = {e["event"]: i for i, e in reversed(list(enumerate(events)))}  # first of each
    lost, takeover = events[at["worker_lost"]], events[at["takeover"]]
    assert lost["worker"] == victim.id and ep.restarts == 1
    assert ep.steps == 200 and deadlines_met(ep, rt.controller.period), ep
    # The other worker went on deciding alone (which candidate wins a merge is the
    # searches' business: on a busy machine one may win them all), and the replacement
    # took over in the background.
    survivor = rt.controller.supervisor.links[0].workers.active.id
    between = [e for e in events[at["worker_lost"] : at["takeover"]] if e["event"] == "decision"]
    assert between and {d["worker"] for d in between} == {survivor}
    assert takeover["worker"] == replacement.id != victim.id
    winners = {e["worker"] for e in events if e["event"] == "decision"}
    assert winners <= {survivor, victim.id, replacement.id}


@pytest.mark.parametrize("bad", [0, -1, 1.5, True, "2", 65])
def test_a_bad_number_of_planners_is_one_line(bad):
    with pytest.raises(ConfigError, match=r"planners is .*; allowed: an integer from 1 to 64"):
        RuntimeConfig(planners=bad)


@pytest.mark.slow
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
