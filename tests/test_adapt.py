"""The model learns the plant: physical parameters, their fit, and planning on the refit model."""

from __future__ import annotations

import io
import json
import math
from typing import Any, ClassVar

import numpy as np
import pytest
from contracts import ModelContract

import plants
from anytime_mcts import ConfigError, Discrete, SSPConfig, SSPPlanner, refit
from anytime_mcts.app.cli import main
from anytime_mcts.runtime import (
    Estimator,
    Runtime,
    RuntimeConfig,
    drift_of,
    estimator_for,
    planner_spec,
    run_episode_inline,
)

PENDULUM_TRUTH = {"m": 1.3, "l": 0.8, "g": 12.0}


class TestPendulumWithOtherParameters(ModelContract):
    """A model given the plant's parameters is the plant again, bit for bit."""

    env_id = "Pendulum-v1"
    options: ClassVar[dict[str, Any]] = {"params": PENDULUM_TRUTH, "model_params": PENDULUM_TRUTH}


class TestMountainCarWithOtherPower(ModelContract):
    env_id = "MountainCarContinuous-v0"
    options: ClassVar[dict[str, Any]] = {
        "params": {"power": 0.0012},
        "model_params": {"power": 0.0012},
    }


def _transitions(plant: Any, n: int, seed: int = 0) -> list[tuple[Any, Any, Any]]:
    """Transitions of ``plant`` under ``n`` uniform random actions (a float torque or an
    index); a step that ends the episode starts another and gives no transition."""
    rng = np.random.default_rng(seed)
    state, rows = plant.reset(seed), []
    space = plant.action_space
    for _ in range(n):
        if isinstance(space, Discrete):
            a: Any = int(rng.integers(space.n))
        else:
            a = float(np.float32(rng.uniform(space.low, space.high)))
        if plant.step(a).terminated:
            state = plant.reset(len(rows))
            continue
        after = plant.state()
        rows.append((state, a, after))
        state = after
    return rows


def _fit(plant: Any, names: tuple[str, ...], n: int, seed: int = 3):
    est = Estimator(plant.model_spec.build(), names, plant.drift_scale, plant.actuator_noise)
    for row in _transitions(plant, n, seed):
        est.add(*row)
    return est, est.fit(est.snapshot())


@pytest.mark.parametrize(
    ("names", "known"), [(("m", "g"), "l"), (("m", "l"), "g"), (("l", "g"), "m")]
)
def test_the_fit_recovers_two_pendulum_parameters_from_40_transitions(names, known):
    # The third is the model's and the plant's: Pendulum's dynamics see g / l and m l^2.
    truth = {k: v for k, v in PENDULUM_TRUTH.items() if k != known}
    plant = plants.make("Pendulum-v1", params=truth)
    _, fit = _fit(plant, names, 40)
    for name in names:
        assert fit.values[name] == pytest.approx(truth[name], rel=1e-6)
        assert fit.std[name] < 1e-6 * truth[name]


def test_a_fit_in_slices_goes_on_where_it_stopped_and_ends_where_a_whole_one_does():
    # The real clock's worker fits in slices between its searches: here, one iteration a
    # slice. Fits on other transitions coming in between do not disturb the one under way.
    plant = plants.make("Pendulum-v1", params={"m": 1.3})
    _, fit = _fit(plant, ("m", "g"), 40)
    assert fit is not None
    sliced = Estimator(plant.model_spec.build(), ("m", "g"), plant.drift_scale)
    rows = _transitions(plant, 40, 3)
    for row in rows:
        sliced.add(*row)
    slices = 0
    while sliced.step(stop=lambda: True) is None:
        slices += 1
        assert sliced.due and sliced.adoptions == 0 and slices < 40
        sliced.add(*rows[slices % len(rows)])  # kept for the next fit, not this one
    assert slices >= 2  # it was sliced
    assert sliced.adoptions == 1 and sliced.last is not None
    assert sliced.last.transitions == 40
    for name in ("m", "g"):
        assert sliced.values[name] == pytest.approx(fit.values[name], rel=1e-7)


def test_all_three_pendulum_parameters_are_not_determined_and_never_adopted():
    plant = plants.make("Pendulum-v1", params={"m": 1.3})
    est, fit = _fit(plant, ("m", "l", "g"), 40)
    assert all(math.isinf(s) for s in fit.std.values())
    assert est.adopt(fit) is None and est.values == {"m": 1.0, "l": 1.0, "g": 10.0}


def test_the_fit_from_noisy_actions_is_unbiased_and_its_interval_is_honest():
    # Actuator noise 0.2 on a plant with m = 1.3, 20 start states: the mean estimate is the
    # truth within 1% (a biased fit, one that took the clipped noisy torques at the bounds
    # for the commanded ones, was 4% low), and every fit is within 4 of its deviations.
    plant = plants.make("Pendulum-v1", params={"m": 1.3}, actuator_noise=0.2)
    for n in (40, 200):
        fits = [_fit(plant, ("m", "g"), n, seed=seed)[1] for seed in range(20)]
        assert np.mean([f.values["m"] for f in fits]) == pytest.approx(1.3, rel=0.01)
        assert np.mean([f.values["g"] for f in fits]) == pytest.approx(10.0, rel=0.01)
        assert all(abs(f.values["m"] - 1.3) < 4 * f.std["m"] for f in fits)


def _episodes(plant: Any, n: int, est: Estimator | None, sims: int = 60, steps: int = 120,
              tolerance: float = 0.0):  # fmt: skip
    model = plant.model_spec.build()
    cfg = SSPConfig(**plant.planning)
    return [
        run_episode_inline(
            plant,
            model,
            planner_spec(cfg).build,
            sims_per_step=sims,
            seed=40 + k,
            max_steps=steps,
            drift=drift_of(plant, plant.preempt),
            estimator=est,
            tolerance=tolerance,
        )
        for k in range(n)
    ]


@pytest.mark.parametrize("noise", [0.0, 0.5])
def test_no_fit_is_adopted_on_the_exact_plant_over_five_episodes(noise):
    plant = plants.make("Pendulum-v1", actuator_noise=noise)
    est = estimator_for(plant, plant.model_spec.build(), "auto")
    assert est is not None
    episodes = _episodes(plant, 5, est)
    assert est.fits >= 5  # it did fit, all along (less often as fits change nothing)
    assert est.adoptions == 0 and all(ep.adoptions == 0 for ep in episodes)
    assert episodes[-1].parameters == {"m": 1.0, "g": 10.0}


def test_a_wrong_mass_is_learned_within_40_steps_and_kept_across_episodes():
    plant = plants.make("Pendulum-v1", params={"m": 1.3})
    est = estimator_for(plant, plant.model_spec.build(), "auto")
    # A refit m is 1.3 within 1e-8, not to the last bit: corrections past 1e-6 count.
    first, second = _episodes(plant, 2, est, steps=40, tolerance=1e-6)
    assert first.adoptions == 1 and second.adoptions == 0
    assert first.parameters is not None and first.parameter_std is not None
    assert first.parameters["m"] == pytest.approx(1.3, rel=0.03)
    assert first.parameters["g"] == pytest.approx(10.0, rel=0.03)
    assert first.parameter_std["m"] < 0.01
    # The second episode plans on the refit model from its start: no state differs from
    # its prediction by more than 1e-6 (the first had corrections until the adoption).
    assert first.corrections > 0 and second.corrections == 0


def test_the_decision_after_an_adoption_is_searched_on_the_refit_model():
    plant = plants.make("Pendulum-v1", params={"m": 1.3})
    built: list[dict[str, float]] = []

    def make_planner(model: Any, seed: int) -> SSPPlanner:
        built.append(dict(model.parameter_values))
        return SSPPlanner(model, SSPConfig(**plant.planning), seed=seed)

    model = plant.model_spec.build()
    est = estimator_for(plant, model, "auto")
    ep = run_episode_inline(
        plant, model, make_planner, sims_per_step=60, seed=1, max_steps=60, estimator=est
    )
    assert ep.adoptions == 1
    assert built[0]["m"] == 1.0 and built[1]["m"] == pytest.approx(1.3, rel=1e-6)
    assert len(built) == 2


def _adoptions(telemetry: str) -> list[dict[str, Any]]:
    lines = [json.loads(x) for x in telemetry.splitlines() if x]
    return [x for x in lines if x.get("event") == "adopted"]


def _corrections_after(telemetry: str, step: int) -> list[int]:
    rows = [json.loads(x) for x in telemetry.splitlines() if x.startswith('{"episode"')]
    return [r["corrections"] for r in rows if r["step"] >= step]


@pytest.mark.parametrize("clock", ["sim", pytest.param("real", marks=pytest.mark.slow)])
def test_the_runtime_learns_a_wrong_mass_and_plans_on_it_in_both_clocks(clock):
    plant = plants.make("Pendulum-v1", params={"m": 1.3})
    spec = planner_spec(SSPConfig(**plant.planning))
    # Corrections past 1e-6: the refit model is the plant to 1e-8, not to the last bit.
    rcfg = RuntimeConfig(
        clock=clock, sims_per_step=60, max_steps=80, preempt=plant.preempt, tolerance=1e-6
    )
    out = io.StringIO()
    with Runtime(plant, spec, rcfg, telemetry=out) as rt:
        (ep,) = rt.run(1, 7)
    (adopted,) = _adoptions(out.getvalue())
    assert adopted["values"]["m"] == pytest.approx(1.3, rel=0.03)
    assert adopted["step"] <= 40 and ep.adoptions == 1
    assert ep.parameters is not None and ep.parameters["m"] == pytest.approx(1.3, rel=0.03)
    # From the decision after the adoption on, the refit model predicts every state.
    counts = _corrections_after(out.getvalue(), adopted["seen"] + plant.tau_range[1] + 1)
    assert counts and len(set(counts)) == 1
    assert ep.misses == 0 or clock == "real"


@pytest.mark.slow
def test_inline_and_async_learn_the_same_and_return_the_same():
    plant = plants.make("Pendulum-v1", params={"g": 12.0})
    cfg = SSPConfig(**plant.planning)
    est = estimator_for(plant, plant.model_spec.build(), "auto")
    inline = _episodes(plant, 2, est, sims=60, steps=60)
    rcfg = RuntimeConfig(clock="sim", sims_per_step=60, max_steps=60, preempt=plant.preempt)
    with Runtime(plant, planner_spec(cfg), rcfg) as rt:
        run = rt.run(2, 40)
    assert [e.total_return for e in run] == [e.total_return for e in inline]
    assert [e.parameters for e in run] == [e.parameters for e in inline]
    assert [e.adoptions for e in run] == [e.adoptions for e in inline] == [1, 0]


def test_adapt_off_learns_nothing_and_names_what_it_fits():
    plant = plants.make("Pendulum-v1", params={"m": 1.3})
    model = plant.model_spec.build()
    assert estimator_for(plant, model, "off") is None
    est = estimator_for(plant, model, ("m",))
    assert est is not None and est.names == ("m",)


@pytest.mark.filterwarnings("ignore::plants.SlowModelWarning")
def test_the_generic_model_declares_the_environments_floats_and_fits_the_named_ones():
    cart = plants.make("CartPole-v1", params={"force_mag": 12.0})
    model = cart.model_spec.build()
    assert {"gravity", "masspole", "force_mag", "length"} <= set(model.parameters)
    assert estimator_for(cart, model, "auto") is None  # auto: the user names them
    est = Estimator(model, ("force_mag",))
    for row in _transitions(cart, 40):
        est.add(*row)
    fit = est.fit(est.snapshot())
    assert fit.values["force_mag"] == pytest.approx(12.0, rel=1e-6)
    assert (est.adopt(fit) is not None and est.model.parameter_values["force_mag"] == 12.0) or (
        est.model.parameter_values["force_mag"] == pytest.approx(12.0, rel=1e-6)
    )


@pytest.mark.parametrize(
    ("values", "message"),
    [
        ({"mass": 1.0}, r"^Pendulum-v1 has no parameter 'mass'; its parameters: m, l, g$"),
        ({"m": 0.0}, r"^parameter m of Pendulum-v1 is 0\.0; allowed: a number in \[0\.1, 10\]$"),
        ({"g": math.nan}, r"^parameter g of Pendulum-v1 is nan; allowed: a number in \[1, 30\]$"),
        ({"l": "1"}, r"^parameter l of Pendulum-v1 is '1'; allowed: a number in \[0\.1, 10\]$"),
    ],
)
def test_a_bad_parameter_is_one_line(values, message):
    with pytest.raises(ConfigError, match=message):
        refit(plants.pendulum_model(), values)
    with pytest.raises(ConfigError, match=message):
        plants.make("Pendulum-v1", model_params=values)


def test_bad_adapt_options_are_one_line(capsys):
    with pytest.raises(ConfigError, match=r"^adapt names 'mass', which Pendulum-v1 does not"):
        estimator_for(plants.make("Pendulum-v1"), plants.pendulum_model(), ("mass",))
    with pytest.raises(ConfigError, match=r"^adapt is 'sometimes'; allowed: auto, off, or"):
        RuntimeConfig(adapt="sometimes")  # type: ignore[arg-type]
    argv = ["run", "--plant", "Pendulum-v1", "--clock", "sim", "--mode", "inline", "--max-steps",
            "3"]  # fmt: skip
    with pytest.raises(SystemExit) as exit_:
        main([*argv, "--adapt", "m,,g"])
    assert exit_.value.code == 2
    err = capsys.readouterr().err
    allowed = "allowed: auto, off, or NAME,NAME,..."
    assert err == f"anytime-mcts run: error: argument --adapt: 'm,,g'; {allowed}\n"
    assert main([*argv, "--adapt", "power"]) == 2
    err = capsys.readouterr().err.strip()
    assert err == (
        "anytime-mcts: error: adapt names 'power', which Pendulum-v1 does not declare; its "
        "parameters: m, l, g"
    )


def test_run_json_reports_what_was_learned(capsys):
    argv = ["run", "--plant", "Pendulum-v1", "--clock", "sim", "--mode", "inline", "--episodes",
            "2", "--max-steps", "40", "--plant-opt", 'params={"m": 1.3}', "--json"]  # fmt: skip
    assert main(argv) == 0
    out = json.loads(capsys.readouterr().out)
    first, second = out["episodes"]
    assert first["adoptions"] == 1 and second["adoptions"] == 0
    assert first["parameters"]["m"] == pytest.approx(1.3, rel=0.03)
    assert set(first["parameter_std"]) == {"m", "g"}
    assert main([*argv[:-1], "--adapt", "off"]) == 0
    text = capsys.readouterr().out
    assert "m=" not in text and "adopted" not in text


@pytest.mark.slow
def test_the_demo_learns_a_heavier_pendulum_and_says_so(tmp_path):
    import re
    import subprocess
    import sys

    argv = [sys.executable, "-m", "anytime_mcts.app.cli", "demo", "--no-push", "--out",
            str(tmp_path), "--plant-opt", 'params={"m": 1.3}']  # fmt: skip
    proc = subprocess.run(argv, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    refit = re.search(r"model refit at step (\d+): m=(\S+) g=(\S+)", proc.stdout)
    assert refit, proc.stdout
    assert int(refit[1]) <= 40 and float(refit[2]) == pytest.approx(1.3, rel=0.03)
    assert "planned on m=1.3 g=10 at the end (1 fit(s) adopted" in proc.stdout
    events = [json.loads(x) for x in (tmp_path / "telemetry.jsonl").read_text().splitlines()]
    assert [e["values"]["m"] for e in events if e.get("event") == "adopted"] == [
        pytest.approx(1.3, rel=0.03)
    ]
