"""Planning when the plant is not the model: the simulated clock keeps deciding under
corrections, drift cuts an edge in both clocks, incumbent-plan rollouts, Predictive Sampling."""

from __future__ import annotations

import re
from typing import Any

import numpy as np
import pytest
from contracts import PlannerContract

import plants
from anytime_mcts import PSConfig, PSPlanner, SSPPlanner, preset
from anytime_mcts.cli import planner_config
from anytime_mcts.runtime import (
    Drift,
    HoldCap,
    Runtime,
    RuntimeConfig,
    drift_of,
    planner_spec,
    run_episode_inline,
)


class TestSSPPlannerContract(PlannerContract):
    def make(self, model: Any, seed: int) -> Any:
        return SSPPlanner(model, preset("ssp", depth=5, tau_max=3), seed=seed)


class TestSSPOpenLoopContract(PlannerContract):
    def make(self, model: Any, seed: int) -> Any:
        return SSPPlanner(model, preset("ssp", depth=5, tau_max=3, open_loop=True), seed=seed)


class TestPSPlannerContract(PlannerContract):
    def make(self, model: Any, seed: int) -> Any:
        return PSPlanner(model, PSConfig(depth=5, knot_steps=1, samples=8), seed=seed)


@pytest.mark.parametrize(
    "options", [{"actuator_noise": 0.5}, {"params": {"m": 1.3}}], ids=["noise", "mass"]
)
def test_simulated_clock_keeps_deciding_under_corrections(options):
    # Before: every step was a correction, each rebuild left no simulation for the decision
    # due at the end of the edge, and the first action was held for the whole episode.
    plant = plants.make("Pendulum-v1", **options)
    cfg = planner_config(plant, "ssp").replace(depth=20)
    ep = run_episode_inline(
        plant, plant.model_spec.build(), planner_spec(cfg).build, sims_per_step=20, seed=7200,
        max_steps=100,
    )  # fmt: skip
    assert ep.corrections >= 90
    assert ep.misses == 0
    assert ep.decisions >= 100 // cfg.tau_max


def pushed_pendulum() -> Any:
    """Pendulum-v1 whose angular velocity gets one kick of 3 rad/s after step 13 (0-based)."""
    return plants.make("Pendulum-v1", push={"step": 13, "delta": [0.0, 3.0]})


class Recording:
    """An SSP planner that records the roots it was corrected to."""

    def __init__(self, planner: SSPPlanner) -> None:
        self.planner, self.corrected = planner, []

    def __getattr__(self, name: str) -> Any:
        return getattr(self.planner, name)

    def correct(self, state: Any) -> None:
        self.corrected.append(np.array(state))
        self.planner.correct(state)


def _edge_starts(actions: list[float]) -> list[int]:
    """Steps (0-based) at which the applied action changed."""
    return [k for k in range(1, len(actions)) if actions[k] != actions[k - 1]]


CFG = preset("ssp", depth=20, tau_min=10, tau_max=10)


def test_a_push_mid_edge_cuts_it_at_the_next_step_simulated_clock():
    plant = pushed_pendulum()
    made: list[Recording] = []

    def make(model: Any, seed: int) -> Recording:
        made.append(Recording(SSPPlanner(model, CFG, seed=seed)))
        return made[-1]

    actions: list[float] = []
    states: list[np.ndarray] = []

    def on_step(k: int, action: Any, reward: float) -> None:
        actions.append(float(action))
        states.append(plant.state())

    drift = drift_of(plant, plant.preempt)
    ep = run_episode_inline(
        plant, plant.model_spec.build(), make, sims_per_step=30, seed=1, max_steps=30,
        on_step=on_step, drift=drift,
    )  # fmt: skip
    assert ep.preemptions == 1
    # Edges at 0 and 10; the kick lands in step 13, so the next edge starts at step 14
    # (the state after step 13), then runs its full ten steps.
    assert _edge_starts(actions) == [10, 14, 24]
    pushed = states[13]  # the state after step 13: the one the next decision searched from
    assert any(np.array_equal(c, pushed) for c in made[0].corrected)
    # Without the drift rule the edge runs to its end.
    plain = run_episode_inline(
        pushed_pendulum(), plant.model_spec.build(), planner_spec(CFG).build,
        sims_per_step=30, seed=1, max_steps=30,
    )  # fmt: skip
    assert plain.preemptions == 0 and plain.decisions == 3


@pytest.mark.parametrize("clock", ["sim", "real"])
def test_a_push_mid_edge_cuts_it_at_the_next_step_in_the_runtime(clock):
    plant = pushed_pendulum()
    rows: list[Any] = []
    rcfg = RuntimeConfig(
        clock=clock, sims_per_step=30, scale=0.25, max_steps=30, preempt=plant.preempt,
        standby=False,
    )  # fmt: skip
    with Runtime(plant, planner_spec(CFG), rcfg, on_step=lambda row, s: rows.append(row)) as rt:
        (ep,) = rt.run(1, seed=1)
    assert ep.preemptions == 1 and ep.misses == 0
    assert _edge_starts([r.action for r in rows]) == [10, 14, 24]


def test_drift_rule_validates_and_measures_scaled_distance():
    d = Drift(0.1, (2.0, 10.0))
    assert d.distance(np.array([1.0, 0.0]), np.array([0.8, 1.5])) == pytest.approx(0.15)
    assert d.exceeded(np.array([1.0, 0.0]), np.array([0.8, 1.5]))
    msg = "preempt threshold is 0.0; allowed: a number > 0"
    with pytest.raises(Exception, match=re.escape(msg)):
        Drift(0.0, (1.0,))
    msg = "preempt is -1.0; allowed: a number > 0, or None"
    with pytest.raises(Exception, match=re.escape(msg)):
        RuntimeConfig(preempt=-1.0)


def test_incumbent_plan_rollouts_value_the_upright_pendulum_better():
    # With the paper's uniform rollouts every leaf below the upright pendulum is knocked
    # down by random torques; following the incumbent plan keeps the continuation good.
    model = plants.pendulum_model()

    def best_return(explore: float) -> float:
        planner = SSPPlanner(model, preset("ssp", depth=50, rollout_explore=explore), seed=0)
        planner.reset(np.array([0.05, 0.0]))
        planner.improve(2000)
        return float(planner._tree.meta_f[2])  # the incumbent's return from the root

    assert best_return(0.0) > -5.0


def test_hold_cap_follows_the_cuts_and_lets_the_planner_know():
    planner = SSPPlanner(plants.pendulum_model(), preset("ssp", depth=20, tau_max=10), seed=0)
    cap = HoldCap(planner)
    cap.completed()
    assert cap.cap is None and planner.tau_limit == 10  # no drift seen: the config stands
    cap.cut(2)
    assert cap.cap == 2 and planner.tau_limit == 2
    cap.completed()
    assert planner.tau_limit == 3
    cap.cut(0)  # cut before a step ran: at least one step
    assert planner.tau_limit == 1
    planner.reset(np.array([np.pi, 0.0]))
    planner.improve(300)
    assert {e.tau for e in planner.root_edges()} == {1}
    planner.limit_tau(None)
    assert planner.tau_limit == 10


def test_open_loop_search_is_the_stored_state_search_on_an_exact_model():
    plant = plants.make("Pendulum-v1")
    model = plant.model_spec.build()
    runs = [
        run_episode_inline(
            plant,
            model,
            planner_spec(preset("ssp", depth=20, open_loop=ol)).build,
            sims_per_step=30,
            seed=3,
            max_steps=60,
        )
        for ol in (False, True)
    ]
    assert runs[0] == runs[1]


def test_drift_rule_shortens_holds_on_a_noisy_plant_and_changes_nothing_on_an_exact_one():
    def episode(options: dict[str, Any], preempt: float | None) -> Any:
        plant = plants.make("Pendulum-v1", **options)
        cfg = planner_config(plant, "ssp").replace(depth=20)
        return run_episode_inline(
            plant, plant.model_spec.build(), planner_spec(cfg).build, sims_per_step=20,
            seed=7200, max_steps=100, drift=drift_of(plant, preempt),
        )  # fmt: skip

    def mean_tau(ep: Any) -> float:
        return sum(t * n for t, n in ep.tau_hist.items()) / sum(ep.tau_hist.values())

    exact = plants.make("Pendulum-v1")
    assert episode({}, exact.preempt) == episode({}, None)
    noisy, plain = (
        episode({"actuator_noise": 0.5}, exact.preempt),
        episode({"actuator_noise": 0.5}, None),
    )
    assert noisy.preemptions > 0 and noisy.misses == 0
    assert mean_tau(noisy) < 0.6 * mean_tau(plain)
