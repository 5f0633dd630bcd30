"""Every plant obeys the contracts; noise, mismatch, stickiness and the registry."""

from __future__ import annotations

import re
from typing import Any, ClassVar

import numpy as np
import pytest
from contracts import ModelContract, PlantContract
from hypothesis import given
from hypothesis import strategies as st

import plants
from anytime_mcts import ConfigError, ModelError, SSPPlanner, preset
from anytime_mcts._tree import N_OUTCOMES
from anytime_mcts.runtime import planner_spec, run_episode_inline

pytestmark = pytest.mark.filterwarnings("ignore::plants.SlowModelWarning")


class TestPendulum(PlantContract, ModelContract):
    env_id = "Pendulum-v1"


class TestMountainCarContinuous(PlantContract, ModelContract):
    env_id = "MountainCarContinuous-v0"
    episode_steps = 1000


class TestAcrobot(PlantContract, ModelContract):
    env_id = "Acrobot-v1"
    options: ClassVar[dict[str, Any]] = {"max_episode_steps": 50}
    steps = 120


class TestCartPole(PlantContract, ModelContract):
    env_id = "CartPole-v1"
    steps = 200


class TestPong(PlantContract, ModelContract):
    env_id = "ALE/Pong-v5"
    options: ClassVar[dict[str, Any]] = {"sticky": 0.0, "max_frames": 500}
    distinct_starts = False  # the game starts the same; seeds drive only the sticky draws
    steps = 150

    def bad_states(self):
        plant = plants.make(self.env_id, **self.options)
        good = plant.reset(0)
        plant.close()
        return [good[:100], good[:-7] + b"garbage", np.zeros(3), "pong"]


def test_corrupted_ale_state_says_so():
    model = plants.make("ALE/Pong-v5", sticky=0.0).model_spec.build()
    with pytest.raises(ModelError, match=r"corrupted ALE state \(5 bytes\): its CRC-32"):
        model.step(b"12345", 0)
    good = plants.make("ALE/Pong-v5", sticky=0.0).reset(0)
    flipped = bytearray(good)
    flipped[len(good) // 2] ^= 1
    with pytest.raises(ModelError, match="CRC-32 does not match"):
        model.step(bytes(flipped), 0)


def test_ale_base_step_is_frame_skip_frames_and_period_follows():
    plant = plants.make("ALE/Freeway-v5", frame_skip=4, sticky=0.0)
    plant.reset(0)
    ale = plant.env.unwrapped.ale
    before = ale.getEpisodeFrameNumber()
    plant.step(0)
    assert ale.getEpisodeFrameNumber() - before == 4
    assert plant.control_period == pytest.approx(4 / 60)
    assert plant.planning["depth"] == 300 // 4


@pytest.mark.slow
def test_sticky_plant_drifts_from_its_model_and_corrections_follow():
    cfg = preset("pw", depth=6)  # uniformly proposed actions change often
    results = {}
    for sticky in (0.0, 0.5):
        plant = plants.make("ALE/Freeway-v5", sticky=sticky, max_frames=2000)
        model = plant.model_spec.build()
        r = run_episode_inline(
            plant, model, planner_spec(cfg).build, sims_per_step=3, seed=0, max_steps=60
        )
        results[sticky] = r.corrections
        plant.close()
    assert results[0.0] == 0
    assert results[0.5] > 0


def test_a_sticky_model_repeats_the_last_action_on_the_frames_its_draws_say():
    """Known answer, frame by frame: the stochastic model's sticky frames are where the
    planner's stream drew below ``sticky``, and such a frame repeats the last action
    applied (the one in the state) as the ALE does."""
    from anytime_mcts import uniforms
    from anytime_mcts._rng import new_rng
    from plants.atari import AtariModel

    plant = plants.make("ALE/Pong-v5", frame_skip=1, sticky=0.0)
    start = plant.reset(0)
    for _ in range(60):  # the serve: the paddles move from here on
        plant.step(0)
    plant.step(2)  # RIGHT (up): the last action applied is 2
    state = plant.state()
    nominal = AtariModel("pong", frame_skip=1)
    sticky = AtariModel("pong", frame_skip=1, sticky=0.5)
    assert sticky.stochastic and not nominal.stochastic
    plan = [3, 2] * 6  # up and down, 4 frames each: every switch may stick
    outcomes = []
    for seed in range(6):
        rng, draws = new_rng(seed), uniforms(new_rng(seed), 4 * len(plan))
        got, expected, total, reward, last = state, state, 0.0, 0.0, 2
        for k, a in enumerate(plan):
            got, r, ran, _ = sticky.hold(got, a, 4, 1.0, rng=rng)
            reward += r
            assert ran == 4
            for u in draws[4 * k : 4 * k + 4]:
                last = last if u < 0.5 else a  # a sticky frame repeats the last applied
                expected, r, _ = nominal.step(expected, last)
                total += r
        assert got == expected and reward == total
        outcomes.append(got)
    exact = state
    for a in plan:
        exact = nominal.hold(exact, a, 4, 1.0)[0]
    assert exact not in outcomes and len(set(outcomes)) > 1  # the draws matter
    # Without the stream it is the nominal model; the plant's state starts from NOOP.
    assert sticky.hold(state, 3, 40, 1.0) == nominal.hold(state, 3, 40, 1.0)
    assert start[-5] == 0 and state[-5] == 2
    plant.close()


@pytest.mark.slow
def test_model_noise_hands_the_plants_stickiness_to_the_planner():
    with pytest.raises(ConfigError, match=r"model_noise is True; allowed: true \(with sticky"):
        plants.make("ALE/Pong-v5", sticky=0.0, model_noise=True)
    plant = plants.make("ALE/Pong-v5", max_frames=500, model_noise=True)
    model = plant.model_spec.build()
    assert model.stochastic and model.sticky == 0.25
    assert not plants.make("ALE/Pong-v5").model_spec.build().stochastic
    cfg = preset("ssp", depth=8, tau_max=4)
    outcomes = {}
    for name, m in (("sticky", model), ("nominal", plants.make("ALE/Pong-v5").model_spec.build())):
        runs = []
        for _ in range(2):
            planner = SSPPlanner(m, cfg, seed=3)
            planner.reset(plant.reset(0))
            planner.improve(60)
            runs.append(planner.decide())
        assert runs[0] == runs[1]  # deterministic from the seed
        tree = planner._tree
        outcomes[name] = int(tree.node_i[: tree.num_nodes, N_OUTCOMES].max())
    # The search samples several next states of an edge only for the sticky model.
    assert outcomes["sticky"] > 1 and outcomes["nominal"] == 1
    plant.close()


def test_a_model_that_draws_its_own_noise_is_checked():
    from conftest import HoldModel, PeakModel

    bad = HoldModel(3)
    bad.stochastic = "yes"
    with pytest.raises(ConfigError, match="the model's stochastic is 'yes'; allowed: True"):
        SSPPlanner(bad, preset("ssp"))
    compiled = PeakModel()
    compiled.stochastic = True
    with pytest.raises(ConfigError, match="runs in Python; this one also has a step_kernel"):
        SSPPlanner(compiled, preset("ssp"))


def test_actuator_noise_and_parameter_mismatch_make_the_plant_differ():
    nominal = plants.make("Pendulum-v1")
    noisy = plants.make("Pendulum-v1", actuator_noise=0.3)
    heavy = plants.make("Pendulum-v1", params={"m": 1.5})
    assert nominal.exact and not noisy.exact and not heavy.exact
    starts = {id(p): p.reset(3) for p in (nominal, noisy, heavy)}
    assert all(np.array_equal(s, starts[id(nominal)]) for s in starts.values())
    for _ in range(20):
        for p in (nominal, noisy, heavy):
            p.step(1.0)
    assert not np.array_equal(nominal.state(), noisy.state())
    assert not np.array_equal(nominal.state(), heavy.state())
    # Noise is seeded by reset: the same seed repeats the same noisy run.
    noisy.reset(3)
    again = [noisy.step(1.0).reward for _ in range(5)]
    noisy.reset(3)
    assert again == [noisy.step(1.0).reward for _ in range(5)]
    model = nominal.model_spec.build()
    r = run_episode_inline(
        noisy,
        model,
        planner_spec(preset("ssp", depth=20)).build,
        sims_per_step=5,
        seed=0,
        max_steps=30,
    )
    assert r.corrections > 0


def test_bad_plant_options_are_named():
    with pytest.raises(ConfigError, match=r"has no parameter 'mass'; settable: .*m"):
        plants.make("Pendulum-v1", params={"mass": 2.0})
    with pytest.raises(ConfigError, match="actuator_noise needs continuous actions"):
        plants.make("CartPole-v1", actuator_noise=0.1)
    with pytest.raises(
        ConfigError, match=r"Pendulum-v1 has no option 'sticky'; allowed: max_episode_steps, "
    ):
        plants.make("Pendulum-v1", sticky=0.1)
    with pytest.raises(ConfigError, match="has no option 'actuator_noise'; allowed: frame_skip"):
        plants.make("ALE/Pong-v5", actuator_noise=0.1)
    for bad, message in [
        ({"actuator_noise": "abc"}, "actuator_noise is 'abc'; allowed: a number >= 0"),
        ({"actuator_noise": True}, "actuator_noise is True; allowed: a number >= 0"),
        ({"params": "{bad json"}, "params is '{bad json'; allowed: a JSON object"),
        ({"params": {"m": "x"}}, "params is {'m': 'x'}; allowed: a JSON object"),
        ({"max_episode_steps": 0}, "max_episode_steps is 0; allowed: an integer >= 1"),
    ]:
        with pytest.raises(ConfigError, match=re.escape(message)):
            plants.make("Pendulum-v1", **bad)
    with pytest.raises(ConfigError, match=r"sticky is 1.5; allowed: 0 <= sticky < 1"):
        plants.make("ALE/Pong-v5", sticky=1.5)
    with pytest.raises(ConfigError, match=r"unknown plant 'ALE/Pongg-v5'.*ALE/Pong-v5"):
        plants.make("ALE/Pongg-v5")


def test_generic_model_warns_once_and_the_fast_models_stay_default():
    import plants._registry as registry

    registry._warned.discard("Acrobot-v1")
    with pytest.warns(plants.SlowModelWarning, match="Acrobot-v1 has no fast model"):
        plants.make("Acrobot-v1")
    plants.make("Acrobot-v1")  # no second warning (filterwarnings=error would raise)
    assert plants.make("Pendulum-v1").model_spec.factory == "plants.classic:pendulum_model"


def test_a_user_registers_a_model_in_a_few_lines():
    plants.register(
        "CartPole-v1",
        "plants.generic:gym_step_model",
        tau_range=(1, 4),
        planning={"depth": 30},
    )
    try:
        plant = plants.make("CartPole-v1")
        assert plant.tau_range == (1, 4) and plant.planning == {"depth": 30}
        assert plant.model_spec.factory == "plants.generic:gym_step_model"
    finally:
        plants._registry._REGISTRY.pop("CartPole-v1")


def test_a_push_kicks_the_state_once_per_episode_and_bad_pushes_are_named():
    plain = plants.make("Pendulum-v1")
    pushed = plants.make("Pendulum-v1", push={"step": 2, "delta": [0.0, 1.5]})
    assert plain.exact and not pushed.exact
    for _ in range(2):  # the same in every episode
        assert np.array_equal(plain.reset(5), pushed.reset(5))
        for k in range(4):
            plain.step(0.0)
            pushed.step(0.0)
            if k < 2:
                assert np.array_equal(plain.state(), pushed.state())
        assert pushed.state()[1] > plain.state()[1] + 1.0
    with pytest.raises(ConfigError, match=r"push is .*; allowed: \{'step': an integer >= 0"):
        plants.make("Pendulum-v1", push={"step": -1, "delta": [0.0, 1.0]})
    with pytest.raises(ConfigError, match="2 finite numbers"):
        plants.make("Pendulum-v1", push={"step": 3, "delta": [1.0]})


@pytest.mark.filterwarnings("ignore::DeprecationWarning")  # the v4 ids are out of date
def test_unknown_plants_suggest_only_what_can_be_made_here():
    # phys2d/Pendulum-v0 needs jax, which is not installed here; the MuJoCo ids are (the
    # mujoco extra).
    with pytest.raises(
        ConfigError, match=r"unknown plant 'Pendulum-v0'; did you mean Pendulum-v1"
    ) as err:
        plants.make("Pendulum-v0")
    suggested = str(err.value).split("did you mean ")[1].rstrip("?").split(", ")
    assert "phys2d/Pendulum-v0" not in suggested and "InvertedPendulum-v5" in suggested
    for env_id in suggested:
        plants.make(env_id).close()
    with pytest.raises(ConfigError, match="phys2d/Pendulum-v0 cannot be made here: "):
        plants.make("phys2d/Pendulum-v0")


@given(
    period=st.floats(1e-4, 10.0, allow_nan=False),
    episode=st.one_of(st.none(), st.integers(1, 100_000)),
)
def test_every_unregistered_ids_defaults_follow_its_period(period, episode):
    """The rule of time_scale_defaults at any period and episode length: a horizon of
    HORIZON_S (at least MIN_DEPTH base steps, at most an episode), holds of at most
    LONGEST_HOLD_S and at least SHORTEST_HOLD_S where a base step is shorter than that."""
    from plants import _registry as reg

    (lo, hi), planning = plants.time_scale_defaults(period, episode)
    depth = planning["depth"]
    assert 1 <= lo <= hi <= depth
    assert depth == min(max(reg.MIN_DEPTH, round(reg.HORIZON_S / period)), episode or 10**9)
    assert hi == 1 or hi * period <= reg.LONGEST_HOLD_S + period / 2
    assert lo == 1 or (lo - 1) * period < reg.SHORTEST_HOLD_S  # no longer than it needs
    assert lo == hi or lo * period >= reg.SHORTEST_HOLD_S - 1e-9  # unless capped, as long


@pytest.mark.parametrize("env_id", ["CartPole-v1", "Acrobot-v1", "MountainCar-v0"])
def test_a_generic_id_gets_the_defaults_of_its_own_period(env_id):
    plant = plants.make(env_id)
    steps = plant.env.spec.max_episode_steps
    tau, planning = plants.time_scale_defaults(plant.control_period, steps)
    assert plant.tau_range == tau and plant.planning == planning
    plant.close()


def test_a_bad_period_is_one_line():
    for bad in (0.0, -1.0, float("nan"), float("inf")):
        with pytest.raises(ConfigError, match=r"^period is .*; allowed: a finite number"):
            plants.time_scale_defaults(bad)
