"""Planning when the plant is not the model: the simulated clock keeps deciding under
corrections, drift cuts an edge in both clocks, incumbent-plan rollouts, Predictive Sampling."""

from __future__ import annotations

import pathlib
import pickle
import re
import sys
from typing import Any

import numpy as np
import pytest
from conftest import DeadZoneModel, DeadZoneModelPython
from contracts import PlannerContract, deadlines_met

import plants
from anytime_mcts import ActionNoise, ConfigError, PSConfig, PSPlanner, SSPPlanner, preset
from anytime_mcts.app.compose import planner_config
from anytime_mcts.runtime import (
    Drift,
    Runtime,
    RuntimeConfig,
    drift_of,
    planner_spec,
    run_episode_inline,
)
from anytime_mcts.runtime._edges import HoldCap


class TestSSPPlannerContract(PlannerContract):
    def make(self, model: Any, seed: int) -> Any:
        return SSPPlanner(model, preset("ssp", depth=5, tau_max=3), seed=seed)


class TestSSPOpenLoopContract(PlannerContract):
    def make(self, model: Any, seed: int) -> Any:
        return SSPPlanner(model, preset("ssp", depth=5, tau_max=3, open_loop=True), seed=seed)


class TestSSPStochasticModelContract(PlannerContract):
    def make(self, model: Any, seed: int) -> Any:
        return SSPPlanner(ActionNoise(model, 0.1), preset("ssp", depth=5, tau_max=3), seed=seed)


class TestPSPlannerContract(PlannerContract):
    def make(self, model: Any, seed: int) -> Any:
        return PSPlanner(model, PSConfig(depth=5, knot_steps=1, samples=8), seed=seed)


class TestRandomShootingExampleContract(PlannerContract):
    """The README's example of a planner of your own obeys the same rules."""

    def make(self, model: Any, seed: int) -> Any:
        sys.path.insert(0, str(pathlib.Path(__file__).parents[1] / "scripts" / "examples"))
        try:
            import random_shooting
        finally:
            sys.path.pop(0)
        return random_shooting.make(model, seed, horizon=5, tau_max=3)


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
    # Without the drift rule (drift None; the default is the plant's own) the edge runs to
    # its end.
    plain = run_episode_inline(
        pushed_pendulum(), plant.model_spec.build(), planner_spec(CFG).build,
        sims_per_step=30, seed=1, max_steps=30, drift=None,
    )  # fmt: skip
    assert plain.preemptions == 0 and plain.decisions == 3


@pytest.mark.slow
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
    assert ep.preemptions == 1 and deadlines_met(ep, rt.controller.period), ep
    assert _edge_starts([r.action for r in rows]) == [10, 14, 24]


def test_drift_rule_validates_and_measures_scaled_distance():
    d = Drift(0.1, (2.0, 10.0))
    assert d.distance(np.array([1.0, 0.0]), np.array([0.8, 1.5])) == pytest.approx(0.15)
    assert d.exceeded(np.array([1.0, 0.0]), np.array([0.8, 1.5]))
    msg = "preempt threshold is 0.0; allowed: a number > 0"
    with pytest.raises(Exception, match=re.escape(msg)):
        Drift(0.0, (1.0,))
    msg = "preempt is -1.0; allowed: auto, a number > 0, or None"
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


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_upright_pendulum_root_value_is_near_zero(seed):
    # Keeping the still, upright pendulum up costs almost nothing over the 50-step horizon.
    # The paper's mean backups average in every exploring simulation below the root edge
    # (each new edge is a random torque that knocks the pendulum down): about -90. With a
    # deterministic model the best return through an edge is achievable, and it is the
    # edge's value.
    model = plants.pendulum_model()

    def root_value(backup: str) -> float:
        planner = SSPPlanner(model, preset("ssp", depth=50, backup=backup), seed=seed)
        planner.reset(np.array([0.05, 0.0]))
        planner.improve(2000)
        return planner.decide().value

    assert root_value("auto") >= -10.0
    assert root_value("mean") < -50.0  # what the known answer rules out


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


def _taus(model: Any, config: Any, seeds: int = 16, sims: int = 3000) -> list[int]:
    out = []
    for seed in range(seeds):
        planner = SSPPlanner(model, config, seed=seed)
        planner.reset(np.zeros(1) if hasattr(model, "state_dim") else 0.0)
        planner.improve(sims)
        out.append(int(planner.decide().tau))
    return out


@pytest.mark.slow
@pytest.mark.parametrize("model", [DeadZoneModel, DeadZoneModelPython], ids=["compiled", "python"])
def test_stochastic_model_charges_a_long_open_loop_hold(model):
    # Without noise, holding an action of the dead zone for the whole horizon keeps x at 0:
    # the long hold is optimal and picked. With noise on the action the same hold wanders
    # off, short holds can steer back, and the search must see it: state widening with
    # Bellman backups picks a short hold in every seed. (The paper's mean backups pick the
    # long hold in 13 of 16 seeds with the noise: exploration below a short hold drags
    # its mean down.)
    cfg = preset("ssp", tau_max=3, depth=3, gamma=1.0)
    assert _taus(model(), cfg) == [3] * 16
    assert all(t < 3 for t in _taus(ActionNoise(model(), 0.5), cfg))


def test_stochastic_search_has_no_bias_towards_short_holds():
    # Where re-deciding is worth nothing (the reward depends on the action alone), short and
    # long holds are worth the same under noise. One stored sample per edge, or open-loop
    # nodes, with Bellman's max over children both fall for the luckiest sample and pick
    # short holds (mean tau 2.5 and 4.1 of 10); state widening does not (about 8.7).
    from conftest import PeakModel

    cfg = preset("ssp", tau_max=10, depth=10, gamma=1.0)
    assert np.mean(_taus(ActionNoise(PeakModel(), 0.3), cfg)) >= 7.0


def test_a_long_hold_is_valued_at_its_expectation_under_noise():
    # Only 3-step holds: each root edge's value must be the expected return of holding its
    # action under the noise. Reusing the rewards of the few outcomes that state widening
    # keeps would overrate every edge by about 0.28 and the decided one by about 0.35.
    cfg = preset("ssp", tau_min=3, tau_max=3, depth=3, gamma=1.0)
    rng = np.random.default_rng(0)
    noise = 0.5 * rng.standard_normal((100_000, 3))

    def expected(a: float) -> float:
        u = a + noise
        x = np.cumsum(np.where(u > 0.3, u - 0.3, np.where(u < -0.3, u + 0.3, 0.0)), axis=1)
        return float(-np.abs(x).sum(axis=1).mean())

    errors, decided = [], []
    for seed in range(3):
        planner = SSPPlanner(ActionNoise(DeadZoneModel(), 0.5), cfg, seed=seed)
        planner.reset(np.zeros(1))
        planner.improve(4000)
        errors += [e.value - expected(e.action) for e in planner.root_edges() if e.visits >= 50]
        d = planner.decide()
        decided.append(d.value - expected(d.action))
    assert abs(np.mean(errors)) < 0.12, errors
    assert max(decided) < 0.2, decided


def test_action_noise_is_validated_and_reaches_the_worker_model():
    for bad in (0.0, -1.0, float("nan"), float("inf"), True, "0.1"):
        with pytest.raises(ConfigError, match="action_noise is"):
            ActionNoise(DeadZoneModel(), bad)  # type: ignore[arg-type]
    from conftest import HoldModel

    with pytest.raises(ConfigError, match="needs box actions"):
        ActionNoise(HoldModel(3), 0.1)
    with pytest.raises(ConfigError, match=r"model_noise is True; allowed: true \(with actuator"):
        plants.make("Pendulum-v1", model_noise=True)
    with pytest.raises(ConfigError, match="model_noise is 'yes'"):
        plants.make("Pendulum-v1", actuator_noise=0.2, model_noise="yes")
    plant = plants.make("Pendulum-v1", actuator_noise=0.2, model_noise=True)
    spec = pickle.loads(pickle.dumps(plant.model_spec))  # what a worker process gets
    model = spec.build()
    assert model.action_noise == 0.2 and model.state_dim == 2
    # The nominal prediction (the runtime's drift watch) stays deterministic.
    s = np.array([0.3, -0.2])
    nominal = plants.make("Pendulum-v1").model_spec.build()
    assert np.array_equal(model.step(s, 1.0)[0], nominal.step(s, 1.0)[0])


def test_stochastic_model_plans_deterministically_in_the_runtime():
    plant = plants.make("Pendulum-v1", actuator_noise=0.5, model_noise=True)
    cfg = planner_config(plant, "ssp").replace(depth=20)
    runs = [
        run_episode_inline(
            plant,
            plant.model_spec.build(),
            planner_spec(cfg).build,
            sims_per_step=20,
            seed=7200,
            max_steps=60,
        )
        for _ in range(2)
    ]
    assert runs[0].total_return == runs[1].total_return
    assert runs[0].misses == 0 and runs[0].decisions >= 60 // cfg.tau_max
