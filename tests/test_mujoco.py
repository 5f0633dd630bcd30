"""gymnasium's MuJoCo environments as plants and their planning models (the mujoco extra)."""

from __future__ import annotations

import re
import sys
import warnings
from typing import Any, ClassVar

import numpy as np
import pytest
from contracts import ModelContract, PlantContract, _random_actions, deadlines_met

import plants
import plants.mujoco as pm
from anytime_mcts import ConfigError, ModelError, normals, preset
from anytime_mcts import _tree as T
from anytime_mcts._rng import new_rng
from anytime_mcts.app.compose import planner_config
from anytime_mcts.runtime import drift_of, planner_spec, run_episode_inline


class TestInvertedPendulum(PlantContract, ModelContract):
    env_id = "InvertedPendulum-v5"
    steps = 1000


class TestInvertedDoublePendulum(PlantContract, ModelContract):
    env_id = "InvertedDoublePendulum-v5"
    steps = 1000


class TestReacher(PlantContract, ModelContract):  # two actuators: vector actions
    env_id = "Reacher-v5"
    steps = 1000


class TestHalfCheetah(PlantContract, ModelContract):  # six actuators
    env_id = "HalfCheetah-v5"
    steps = 1000
    episode_steps = 1001


# A model given the plant's other parameters is the plant again, bit for bit.
_HEAVY = {"body_mass:pole2": 5.0, "dof_damping:hinge2": 0.2, "actuator_gear:slide": 400.0}


class TestInvertedDoublePendulumWithOtherParameters(ModelContract):
    env_id = "InvertedDoublePendulum-v5"
    options: ClassVar[dict[str, Any]] = {"params": _HEAVY, "model_params": _HEAVY}
    steps = 300


def test_the_fit_recovers_masses_of_mujoco_models_from_40_transitions():
    from anytime_mcts.runtime import estimator_for

    reacher = plants.make("Reacher-v5").model_spec.build()
    heavier = {k: 2.8 * reacher.parameter_values[k] for k in reacher.adapt_default}
    for env_id, params in (
        ("InvertedDoublePendulum-v5", {"body_mass:pole2": 5.0}),
        ("Reacher-v5", heavier),
    ):
        plant = plants.make(env_id, params=params)
        model = plant.model_spec.build()
        est = estimator_for(plant, model, "auto")
        assert est is not None and set(params) <= set(est.names)
        state = plant.reset(0)
        for a in _random_actions(plant.action_space, 40, 1):
            result = plant.step(a)
            after = plant.state()
            est.add(state, a, after)
            state = plant.reset(1) if result.terminated else after
        fit = est.fit(est.snapshot())
        truth = {**model.parameter_values, **params}
        for name in est.names:
            assert fit.values[name] == pytest.approx(truth[name], rel=1e-6), name
        assert est.adopt(fit) is not None


def _env_steps(plant: Any, state: np.ndarray, actions: list[Any], gamma: float):
    """The plant's own env.step from ``state``, one base step per action: (states,
    discounted return, steps run, terminated)."""
    u = plant.env.unwrapped
    pm.mujoco.mj_setState(u.model, u.data, state, pm.STATE_SPEC)
    total, disc, states = 0.0, 1.0, []
    for t, a in enumerate(actions):
        _, r, terminated, _, _ = u.step(np.array(a, np.float32).reshape(u.action_space.shape))
        total += disc * r
        disc *= gamma
        states.append(pm.full_state(u.model, u.data))
        if terminated:
            return states, total, t + 1, True
    return states, total, len(actions), False


@pytest.mark.parametrize("env_id", sorted(pm.NATIVE))
@pytest.mark.parametrize("generic", [False, True])
def test_hold_and_rollout_are_the_environments_steps(env_id, generic, monkeypatch):
    """``generic``: the base step written out here is taken away, so the model calls the
    environment's own step (the path of every other MuJoCo id)."""
    if generic:
        monkeypatch.setattr(pm, "NATIVE", {})
    plant = plants.make(env_id, model="exact")
    model = plant.model_spec.build()
    assert (model._native is None) == generic
    dim = plant.action_space.dim
    shape = () if dim == 1 else (dim,)
    rng = np.random.default_rng(0)

    def draw(*n: int) -> Any:  # actions the plant can send: float32 values
        a = rng.uniform(-1, 1, n + shape).astype(np.float32).astype(np.float64)
        return a if n or shape else float(a)

    for seed in range(20):
        start = plant.reset(seed)
        a = draw()
        k = int(rng.integers(1, 8))
        state, total, ran, done = model.hold(start, a, k, 0.97)
        states, want, want_ran, want_done = _env_steps(plant, start, [a] * k, 0.97)
        assert (ran, done) == (want_ran, want_done)
        assert total == want and state.tobytes() == states[-1].tobytes()
        actions = list(draw(30))
        got = model.rollout(start, np.array(actions), 1, 30, 0.97)
        _, want, want_ran, _ = _env_steps(plant, start, actions, 0.97)
        assert got == (want, want_ran)
    plant.close()


def test_the_state_carries_the_solvers_warm_start():
    """Two datas with one physics state and different histories step apart once a joint
    limit binds, unless the warm start travels with the state."""
    plant = plants.make("InvertedPendulum-v5")
    model = plant.model_spec.build()
    state = plant.reset(0)
    u = plant.env.unwrapped
    size = pm.mujoco.mj_stateSize(u.model, pm.mujoco.mjtState.mjSTATE_FULLPHYSICS)
    assert state.shape == (size + u.model.nv,)
    for _ in range(60):  # push the cart into the end of its rail
        state, _, _ = model.step(state, 3.0)
    assert np.any(state[size:] != 0.0)  # the solver ran: its warm start is in the state


def test_a_vector_action_of_the_wrong_size_and_a_missing_extra_are_one_line(monkeypatch):
    plant = plants.make("Reacher-v5")
    model = plant.model_spec.build()
    start = plant.reset(0)
    assert plant.action_space.dim == 2
    for bad in ([0.1], [0.1, 0.2, 0.3], [0.1, np.nan], 0.5):
        with pytest.raises(ModelError, match=r"^Reacher-v5 action must be 2 finite numbers, got"):
            model.step(start, bad)
    plant.close()
    monkeypatch.setattr(pm, "mujoco", None)
    monkeypatch.setitem(sys.modules, "mujoco", None)  # as if not installed: import fails
    with pytest.raises(
        ConfigError, match=r"^InvertedPendulum-v5: .*pip install 'anytime-mcts\[mujoco\]'$"
    ):
        plants.make("InvertedPendulum-v5")


def test_params_set_the_plants_physics_only():
    plant = plants.make("InvertedPendulum-v5", params={"body_mass:pole": 20.0})
    assert not plant.exact
    model = plant.model_spec.build()
    state = plant.reset(3)
    predicted, _, _ = model.step(state, 1.0)
    plant.step(1.0)
    assert not np.array_equal(predicted, plant.state())  # the model keeps the nominal mass
    with pytest.raises(ConfigError, match=r"has no parameter 'mass'; settable: body_mass:cart"):
        plants.make("InvertedPendulum-v5", params={"mass": 2.0})
    with pytest.raises(ConfigError, match=r"push is .* for a plant with a state vector"):
        plants.make("InvertedPendulum-v5", push={"step": 3, "delta": [0.0, 1.0]})


def test_actuator_noise_reaches_the_plant():
    noisy = plants.make("InvertedPendulum-v5", actuator_noise=0.5)
    exact = plants.make("InvertedPendulum-v5")
    assert not noisy.exact
    noisy.reset(1), exact.reset(1)
    for a in _random_actions(exact.action_space, 3, 0):
        noisy.step(a), exact.step(a)
    assert not np.array_equal(noisy.state(), exact.state())


def test_a_model_with_noise_draws_the_plants_actuator_noise_from_the_planners_stream():
    """``model_noise=true`` hands the actuator noise to the MuJoCo model, which steps many
    base steps per call and so draws it itself: with the planner's stream, each base step
    applies the action plus N(0, noise**2), in stream order, as the plant does; without a
    stream it is the nominal model."""
    plant = plants.make("InvertedPendulum-v5", actuator_noise=0.3, model_noise=True)
    model = plant.model_spec.build()
    assert isinstance(model, pm.MujocoModel) and model.stochastic and model.noise == 0.3
    for seed in range(5):
        start = plant.reset(seed)
        a, k = 0.2 * seed - 0.4, 3 + seed
        noise = 0.3 * normals(new_rng(seed), k)
        want = _env_steps(plant, start, [float(np.float32(a + n)) for n in noise], 0.9)
        state, total, ran, done = model.hold(start, a, k, 0.9, rng=new_rng(seed))
        assert (total, ran, done) == want[1:] and state.tobytes() == want[0][-1].tobytes()
        nominal = _env_steps(plant, start, [float(np.float32(a))] * k, 0.9)
        plain = model.hold(start, a, k, 0.9)
        assert plain[1:] == nominal[1:] and plain[0].tobytes() == nominal[0][-1].tobytes()
        assert plain[0].tobytes() != state.tobytes()
        actions = [0.5, -0.5, 0.25]
        noise = 0.3 * normals(new_rng(seed), 6)
        per_step = [
            float(np.float32(x + n)) for x, n in zip(np.repeat(actions, 2), noise, strict=True)
        ]
        got = model.rollout(start, np.array(actions), 2, 6, 0.9, rng=new_rng(seed))
        assert got == _env_steps(plant, start, per_step, 0.9)[1:3]
    with pytest.raises(ConfigError, match=r"noise is -1.0; allowed: a finite number >= 0"):
        pm.MujocoModel("InvertedPendulum-v5", noise=-1.0)
    plant.close()


def test_the_search_samples_the_noisy_mujoco_models_outcomes():
    """With the noisy model an edge leads to several sampled states (state widening); with
    the nominal one, to one; and the noisy search is the same from the same seed."""
    outcomes = {}
    for noisy in (True, False):
        plant = plants.make("InvertedPendulum-v5", actuator_noise=0.3, model_noise=noisy)
        cfg = preset("ssp", **plant.planning, tau_min=1, tau_max=plant.tau_range[1])
        edges = []
        for _ in range(2):
            planner = planner_spec(cfg).build(plant.model_spec.build(), 4)
            planner.reset(plant.reset(0))
            planner.improve(300)
            edges.append([(e.action, e.tau, e.visits) for e in planner.root_edges()])
        assert edges[0] == edges[1]
        tree = planner._tree
        outcomes[noisy] = int(tree.node_i[: tree.num_nodes, T.N_OUTCOMES].max())
        plant.close()
    assert outcomes[True] > 1 and outcomes[False] == 1, outcomes


@pytest.mark.slow
@pytest.mark.parametrize(
    "options", [{}, {"params": {"body_mass:pole": 6.0}}, {"actuator_noise": 0.3}]
)
def test_ssp_keeps_the_pendulum_up_on_the_exact_and_on_a_mismatched_plant(options):
    """A random policy drops it within about ten steps; the planner holds it for 150 on
    the exact plant, on one whose pole is 20% heavier than the model's (5 kg nominal),
    and under actuator noise."""
    plant = plants.make("InvertedPendulum-v5", **options)
    cfg = preset("ssp", **plant.planning, tau_min=plant.tau_range[0], tau_max=plant.tau_range[1])
    model = plant.model_spec.build()
    result = run_episode_inline(
        plant, model, planner_spec(cfg).build, sims_per_step=300, seed=2, max_steps=150,
        drift=drift_of(plant, plant.preempt),
    )  # fmt: skip
    assert result.steps == 150 and not result.terminated, result
    assert (result.corrections == 0) == (options == {})


@pytest.mark.slow
def test_rollouts_that_apply_no_force_see_the_inverted_pendulums_margin():
    """Uniform random forces drop the pole within a few steps from any state, so every leaf
    looked alike; with no force it falls in a time that grows with its margin to the angle
    that ends the episode. The default rollout applies none: at 30 simulations a step (the
    first decision too) it
    keeps the pole up for 300 steps from each of seeds 1-4, where uniform rollouts drop it
    in three of them (at 246, 102 and 57 steps)."""
    plant = plants.make("InvertedPendulum-v5")
    cfg = preset("ssp", **plant.planning, tau_min=plant.tau_range[0], tau_max=plant.tau_range[1])
    default = plant.model_spec.build()
    assert default.default_rollout.__func__ is pm.MujocoModel._rest_rollout
    steps = {}
    for name, model in (("rest", default), ("uniform", pm.MujocoModel("InvertedPendulum-v5"))):
        steps[name] = [
            run_episode_inline(
                plant, model, planner_spec(cfg).build, sims_per_step=30, seed=seed,
                max_steps=300, first_wait=plant.control_period,
            ).steps
            for seed in range(1, 5)
        ]  # fmt: skip
    assert steps["rest"] == [300] * 4, steps
    assert sum(n < 300 for n in steps["uniform"]) >= 2, steps
    plant.close()


def test_the_lqr_rollout_balances_the_double_pendulum_and_reports_its_actions():
    """The model's default rollout: the LQR controller holds the double pendulum for 1,000
    steps from seeded starts (gymnasium's threshold is 9,100), and the actions it wrote are
    the ones that reproduce its return through the model's own steps."""
    plant = plants.make("InvertedDoublePendulum-v5")
    model = plant.model_spec.build()
    for seed in range(3):
        start = plant.reset(seed)
        actions = np.full(1000, np.nan)
        total, ran = model.default_rollout(start, 1000, 1.0, actions)
        assert ran == 1000 and total > 9300
        assert np.all(np.abs(actions) <= 1.0)
        assert model.rollout(start, actions[:50], 1, 50, 0.9) == model.default_rollout(
            start, 50, 0.9, np.empty(50)
        )
    with pytest.raises(ConfigError, match=r"policy is 'pid'; allowed: 'lqr', 'rest' or None"):
        pm.MujocoModel("InvertedDoublePendulum-v5", "pid")
    assert not hasattr(pm.MujocoModel("InvertedDoublePendulum-v5"), "default_rollout")
    plant.close()


def test_the_rest_rollout_applies_no_torque_and_reports_it():
    """Reacher's default rollout: the middle of the box (zero torque) on every actuator; its
    return is that of those actions through the model's own rollout, and better than
    uniform random torques, whose control cost is 0.67 a step on average."""
    plant = plants.make("Reacher-v5")
    model = plant.model_spec.build()
    start = plant.reset(0)
    actions = np.full((30, 2), np.nan)
    total, ran = model.default_rollout(start, 30, 0.99, actions)
    assert ran == 30 and np.array_equal(actions, np.zeros((30, 2)))
    assert (total, ran) == model.rollout(start, np.zeros((30, 2)), 1, 30, 0.99)
    random = np.random.default_rng(0).uniform(-1, 1, (30, 2))
    assert total > model.rollout(start, random, 1, 30, 0.99)[0] + 10
    plant.close()


@pytest.mark.slow
@pytest.mark.parametrize(
    "options", [{}, {"actuator_noise": 0.1}, {"params": {"body_mass:pole2": 5.0}}]
)
def test_ssp_with_the_lqr_rollout_balances_the_double_pendulum(options):
    """On the exact plant, under actuator noise and with the upper pole 19% heavier than
    the model's (4.2 kg): 20 simulations a step (the first decision too) keep the double
    pendulum up for 200 steps
    with the LQR rollout; with random rollouts (the model without its policy) the same
    search drops it within 30."""
    plant = plants.make("InvertedDoublePendulum-v5", **options)
    cfg = preset("ssp", **plant.planning, tau_min=plant.tau_range[0], tau_max=plant.tau_range[1])
    results = {}
    for policy in ("lqr", None):
        model = pm.MujocoModel("InvertedDoublePendulum-v5", policy)
        results[policy] = run_episode_inline(
            plant, model, planner_spec(cfg).build, sims_per_step=20, seed=1, max_steps=200,
            first_wait=plant.control_period,
        )  # fmt: skip
    assert results["lqr"].steps == 200 and not results["lqr"].terminated, results["lqr"]
    assert results["lqr"].total_return > 9.0 * 200
    assert results[None].terminated and results[None].steps < 30, results[None]
    plant.close()


_UNSTABLE = """
import numpy as np
import plants.mujoco as pm
pm.require_mujoco("InvertedPendulum-v5")  # MuJoCo's warnings become Python's
m = pm.mujoco.MjModel.from_xml_string(
    '<mujoco><worldbody><body><joint type="hinge"/><geom size="0.1"/></body></worldbody></mujoco>'
)
for _ in range(2):  # the same warning twice
    d = pm.mujoco.MjData(m)
    d.qvel[:] = np.nan
    pm.mujoco.mj_step(m, d)
"""


def test_a_mujoco_warning_made_an_error_does_not_abort_the_process():
    """With -W error the warning cannot be raised out of MuJoCo's C callback (MuJoCo
    aborts the process when it does): it is one line on stderr instead."""
    import subprocess

    code = _UNSTABLE + "print('ok')"
    proc = subprocess.run(
        [sys.executable, "-W", "error", "-c", code], capture_output=True, text=True, timeout=300
    )
    assert proc.returncode == 0 and proc.stdout == "ok\n", proc.stderr[-2000:]
    assert proc.stderr.splitlines() == [
        "MuJoCo: Nan, Inf or huge value in QVEL at DOF 0. The simulation is unstable. "
        "Time = 0.0000."
    ]  # once, though it happened twice


def test_mujocos_warnings_are_pythons_once_each_and_leave_no_log_file(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    monkeypatch.setattr(pm, "_shown", set())
    with warnings.catch_warnings(record=True) as seen:
        warnings.simplefilter("always")
        exec(_UNSTABLE, {})
    assert [str(w.message) for w in seen if w.category is pm.MujocoWarning] == [
        "MuJoCo: Nan, Inf or huge value in QVEL at DOF 0. The simulation is unstable. "
        "Time = 0.0000."
    ]
    assert list(tmp_path.iterdir()) == []  # MuJoCo's own handler appends to MUJOCO_LOG.TXT


def test_half_cheetahs_upstream_deprecation_is_not_shown(tmp_path, monkeypatch):
    """gymnasium's half_cheetah.xml sets settotalmass, deprecated in MuJoCo but in force
    (the masses add up to 14): plant and model load the same file, nothing to tell."""
    import gymnasium as gym

    monkeypatch.chdir(tmp_path)
    pm.require_mujoco("HalfCheetah-v5")  # what plants.make does before gym.make
    with warnings.catch_warnings(record=True) as seen:
        warnings.simplefilter("always")
        env = gym.make("HalfCheetah-v5")
    assert abs(env.unwrapped.model.body_mass.sum() - 14.0) < 1e-9
    env.close()
    assert [w for w in seen if w.category is pm.MujocoWarning] == []


def _random_torque_returns(plant: Any, seeds: range) -> list[float]:
    rng = np.random.default_rng(0)
    out = []
    for seed in seeds:
        plant.reset(seed)
        total, done = 0.0, False
        while not done:
            result = plant.step(rng.uniform(-1.0, 1.0, 2))
            total += result.reward
            done = result.terminated or result.truncated
        out.append(total)
    return out


def _no_torque_returns(plant: Any, seeds: range) -> list[float]:
    out = []
    for seed in seeds:
        plant.reset(seed)
        total, done = 0.0, False
        while not done:
            result = plant.step(plant.action_space.middle())
            total += result.reward
            done = result.terminated or result.truncated
        out.append(total)
    return out


@pytest.mark.slow
@pytest.mark.parametrize("clock", ["sim", "real"])
@pytest.mark.parametrize(
    "options",
    [{}, {"params": {"body_mass:body0": 0.1, "body_mass:body1": 0.1}}],
    ids=["exact", "heavier-arm"],
)
def test_ssp_reaches_with_vector_actions_in_both_clocks(clock, options, tmp_path):
    """Reacher's two torques through the whole runtime (worker process, shared memory,
    telemetry), on the exact plant and on one whose arm is 2.8 times heavier than the
    model's, meeting every deadline. In the simulated clock (100 simulations a step, what
    any machine gives) the search does better than no torque at all (measured: -7.7
    against -12.0 on seeds 0-1, -6.8 heavier); in the real clock what it can search
    depends on the machine (beside a CPU-bound process, about a third less: -10.4 against
    no torque's -12.0 in one run), and it does far better than uniform random torques
    (-44)."""
    from anytime_mcts.app.compose import planner_config
    from anytime_mcts.runtime import Runtime, RuntimeConfig

    plant = plants.make("Reacher-v5", **options)
    rcfg = RuntimeConfig(clock=clock, sims_per_step=100, standby=False)
    path = tmp_path / "telemetry.jsonl"
    with (
        open(path, "w") as stream,
        Runtime(plant, planner_spec(planner_config(plant, "ssp")), rcfg, stream) as rt,
    ):
        episodes = rt.run(2, seed=0)
    baseline = _no_torque_returns(plant, range(2))
    random = _random_torque_returns(plant, range(2))
    plant.close()
    import json

    rows = [json.loads(line) for line in path.read_text().splitlines()]
    assert all(e.steps == 50 for e in episodes), episodes
    # Where each miss's time went, first: pytest shortens a long message from its middle.
    misses = [r for r in rows if r.get("event") == "miss"]
    assert all(deadlines_met(e, plant.control_period) for e in episodes), (misses, episodes)
    got = [e.total_return for e in episodes]
    if clock == "sim":
        assert np.mean(got) > np.mean(baseline) + 2.0, (got, baseline)
    else:
        assert np.mean(got) > np.mean(random) + 15.0, (got, random)
    assert all((e.corrections > 0) == bool(options) for e in episodes)
    actions = np.array([r["action"] for r in rows if "lateness_ms" in r])  # rows, not events
    assert actions.shape == (100, 2) and np.all(np.abs(actions) <= 1.0)
    # Torques, more than one (a short search may hold the incumbent plan's action again,
    # the very same vector); no torque once at the target.
    pushed = actions[np.any(actions != 0.0, axis=1)]
    assert len(np.unique(pushed, axis=0)) >= 2, actions


def test_an_unregistered_mujoco_id_plans_over_seconds_of_its_own_control_period():
    # Walker2d-v5 steps 8 ms a base step: half a second of horizon, holds of 24 to 96 ms.
    walker = plants.make("Walker2d-v5")
    assert walker.control_period == pytest.approx(0.008)
    assert walker.tau_range == (3, 12) and walker.planning["depth"] == 62
    assert walker.max_steps == 1000 and walker.action_space.dim == 6
    cfg = planner_config(walker, "ssp")
    assert (cfg.tau_min, cfg.tau_max, cfg.depth) == (3, 12, 62)
    walker.close()
    # The rule at other periods: Ant-v5's 50 ms, and a period longer than the horizon.
    assert plants.time_scale_defaults(0.05) == ((1, 2), {"depth": 10, "gamma": 0.99})
    assert plants.time_scale_defaults(0.015) == ((2, 7), {"depth": 33, "gamma": 0.99})
    assert plants.time_scale_defaults(1.0) == ((1, 1), {"depth": 10, "gamma": 0.99})
    assert plants.time_scale_defaults(1.0, 4) == ((1, 1), {"depth": 4, "gamma": 0.99})
    # Registered ids keep their own settings.
    assert plants.make("Reacher-v5").tau_range == (1, 4)


@pytest.mark.parametrize("env_id", sorted(pm.TERMS))
@pytest.mark.parametrize("options", [{}, {"frames": 1}])
@pytest.mark.parametrize("noise", [0.0, 0.3])
def test_batched_rollouts_and_holds_are_the_base_steps_one_at_a_time(env_id, options, noise):
    """The ids of TERMS run hold and rollout through mujoco.rollout; with their terms taken
    away the same model steps one base step at a time: the same bits, termination and the
    state it ends in (warm start included) among them, with and without the planner's
    noise, on the exact and on a coarse model."""
    model = pm.MujocoModel(env_id, noise=noise, **options)
    plant = plants.make(env_id)
    rng = np.random.default_rng(0)
    ended = 0
    for seed in range(12):
        start = plant.reset(seed)
        a = rng.uniform(-1, 1, (60, 6)).astype(np.float32).astype(np.float64)
        stream = new_rng(seed)
        k = int(rng.integers(1, 120))  # long holds: the walker falls within some
        got_hold = model.hold(start, a[0], k, 0.97, stream.copy())
        got_roll = model.rollout(start, a, 2, 100, 0.97, stream.copy())
        terms, model._terms = model._terms, None
        try:
            want_hold = model.hold(start, a[0], k, 0.97, stream.copy())
            want_roll = model.rollout(start, a, 2, 100, 0.97, stream.copy())
        finally:
            model._terms = terms
        assert got_hold[1:] == want_hold[1:] and got_roll == want_roll
        assert got_hold[0].tobytes() == want_hold[0].tobytes()
        ended += got_hold[3] + (got_roll[1] < 100)
    assert (ended > 0) == (env_id == "Walker2d-v5")  # terminations were checked
    plant.close()


@pytest.mark.parametrize(
    ("env_id", "options", "bound"),
    [
        ("Walker2d-v5", {"frames": 1}, 0.02),
        ("Walker2d-v5", {"frames": 2, "integrator": "implicitfast"}, 0.06),
        ("HalfCheetah-v5", {"frames": 2, "integrator": "implicitfast"}, 0.3),
    ],
)
def test_a_coarse_model_predicts_a_base_step_of_the_exact_one_within_its_bound(
    env_id, options, bound
):
    """One base step of a coarse model from states of the plant's own trajectory, against
    the exact model's: the mean error of qpos and qvel, each over its spread on those
    states, within the bound the docs give (docs/plants.md); the coarse model is coarser."""
    plant = plants.make(env_id)
    exact = pm.MujocoModel(env_id)
    coarse = pm.MujocoModel(env_id, **options)
    assert coarse.frame_skip == options.get("frames", exact.frame_skip)
    nq, nv = exact._model.nq, exact._model.nv
    rng = np.random.default_rng(0)
    pairs, state = [], plant.reset(0)
    for t in range(300):
        a = rng.uniform(-1, 1, 6).astype(np.float32).astype(np.float64)
        pairs.append((state, a))
        done = plant.step(a).terminated
        state = plant.reset(t) if done else plant.state()

    def physical(model: Any) -> np.ndarray:
        return np.array([model.step(s, a)[0][1 : 1 + nq + nv] for s, a in pairs])

    want, got = physical(exact), physical(coarse)
    error = np.mean(np.abs(got - want) / (want.std(axis=0) + 1e-9))
    assert 0.0 < error < bound
    plant.close()


def test_a_bad_model_option_is_one_line():
    for model, what in (
        ("coarse", "model is 'coarse'; allowed: 'exact' or a JSON object of frames"),
        ({"frame": 1}, "model is {'frame': 1}; allowed: 'exact'"),
        ({"frames": 0}, "frames is 0; allowed: an integer >= 1 or None"),
        ({"frames": 1.5}, "frames is 1.5; allowed"),
        ({"integrator": "rk4"}, "integrator is 'rk4'; allowed: 'Euler', 'RK4'"),
        ({"iterations": -1}, "iterations is -1; allowed: an integer >= 1"),
        ({"contacts": "no"}, "contacts is 'no'; allowed: true or false"),
    ):
        with pytest.raises(ConfigError, match="^Walker2d-v5: " + re.escape(what)):
            plants.make("Walker2d-v5", model=model)
    with pytest.raises(ConfigError, match=r"^CartPole-v1 has no option 'model'"):
        plants.make("CartPole-v1", model="exact")
    exact = plants.make("HalfCheetah-v5", model="exact")
    assert exact.exact and "integrator" not in exact.model_spec.kwargs
    coarse = plants.make("HalfCheetah-v5", model={"frames": 1, "contacts": False})
    assert not coarse.exact
    built = coarse.model_spec.build()
    assert built.frame_skip == 1 and built._model.opt.timestep == pytest.approx(0.05)
    assert built._model.opt.disableflags & int(pm.mujoco.mjtDisableBit.mjDSBL_CONTACT)
    refit = built.with_parameters(**{"body_mass:torso": 7.0})
    assert refit.options == built.options and refit.frame_skip == 1
