"""The asynchronous runtime with real processes and real shared memory: runs in both clocks."""

from __future__ import annotations

import io
import json
import pathlib
import sys

import numpy as np
import pytest
from contracts import deadlines_met, shm_names

import plants
from anytime_mcts.app.compose import planner_config
from anytime_mcts.runtime import (
    PlannerSpec,
    Runtime,
    RuntimeConfig,
    planner_spec,
    run_episode_inline,
)

ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "scripts" / "examples"))  # random_shooting, for the workers too


@pytest.mark.parametrize("loop", ["uvloop", pytest.param("asyncio", marks=pytest.mark.slow)])
@pytest.mark.parametrize(
    "options",
    [{}, pytest.param({"actuator_noise": 0.2}, marks=pytest.mark.slow)],
    ids=["exact", "noisy"],
)
def test_simulated_clock_run_is_the_inline_run_bit_for_bit(loop, options):
    plant = plants.make("Pendulum-v1", **options)
    cfg = planner_config(plant, "ssp").replace(depth=30)
    model = plant.model_spec.build()
    inline = [
        run_episode_inline(
            plant, model, planner_spec(cfg).build, sims_per_step=30, seed=s, max_steps=80
        )
        for s in (4, 5)
    ]
    rcfg = RuntimeConfig(clock="sim", sims_per_step=30, loop=loop, max_steps=80, standby=False)
    with Runtime(plant, planner_spec(cfg), rcfg) as rt:
        name = rt.controller.supervisor.links[0].channel.name.lstrip("/")
        assert name in shm_names()
        runs = [rt.run(2, seed=4), rt.run(2, seed=4)]
    assert name not in shm_names()
    for run in runs:
        for a, b in zip(run, inline, strict=True):
            assert (a.total_return, a.steps, a.decisions, a.tau_hist) == (
                b.total_return,
                b.steps,
                b.decisions,
                b.tau_hist,
            )
            assert (a.corrections, a.misses) == (b.corrections, b.misses)
    if options:
        assert sum(r.corrections for r in inline) > 0


@pytest.mark.slow
def test_real_clock_meets_its_deadlines_and_writes_telemetry(tmp_path):
    plant = plants.make("Pendulum-v1")
    cfg = planner_config(plant, "ssp")
    path = tmp_path / "telemetry.jsonl"
    with open(path, "w") as stream:
        rcfg = RuntimeConfig(clock="real", max_steps=40, standby=False)
        with Runtime(plant, planner_spec(cfg), rcfg, stream) as rt:
            (ep,) = rt.run(1, seed=0)
    assert ep.steps == 40 and deadlines_met(ep, rt.controller.period), ep
    rows = [json.loads(line) for line in path.read_text().splitlines()]
    steps = [r for r in rows if "lateness_ms" in r]  # rows, not events
    assert [r["step"] for r in steps] == list(range(1, 41))
    keys = {
        "time",
        "step",
        "action",
        "tau",
        "sims",
        "lateness_ms",
        "misses",
        "corrections",
        "restarts",
    }
    assert keys <= set(steps[0])
    assert all(r["sims"] > 100 for r in steps)  # each decision had a real search behind it
    times = [r["time"] for r in steps]
    assert np.allclose(np.diff(times), 0.05)  # 20 Hz ticks on absolute deadlines


@pytest.mark.slow
def test_a_non_mcts_planner_runs_through_the_protocol():
    plant = plants.make("Pendulum-v1")
    spec = PlannerSpec("random_shooting:make", {"horizon": 20, "tau_max": 4})
    rcfg = RuntimeConfig(clock="sim", sims_per_step=5, max_steps=30, standby=False)
    with Runtime(plant, spec, rcfg) as rt:
        (ep,) = rt.run(1, seed=0)
    assert ep.steps == 30
    assert set(ep.tau_hist) <= {1, 2, 3, 4} and ep.decisions >= 30 // 4


@pytest.mark.parametrize("first_wait", ["auto", 0.05, 0.12])
def test_the_first_decision_gets_first_wait_of_simulations(first_wait):
    # The plant waits for an episode's first decision: auto is its longest hold (Pendulum's
    # 10 base steps of 50 ms), a number that many seconds; the simulated clock gives that
    # many periods of sims_per_step, the async run and the inline run alike.
    plant = plants.make("Pendulum-v1")
    rcfg = RuntimeConfig(clock="sim", sims_per_step=20, max_steps=5, first_wait=first_wait)
    buf = io.StringIO()
    with Runtime(plant, config=rcfg, telemetry=buf) as rt:
        (ep,) = rt.run(1, seed=0)
    first = json.loads(buf.getvalue().splitlines()[0])
    assert first["step"] == 1
    assert first["sims"] == {"auto": 200, 0.05: 20, 0.12: 48}[first_wait]
    inline = run_episode_inline(plant, sims_per_step=20, seed=0, max_steps=5, first_wait=first_wait)
    assert (inline.total_return, inline.tau_hist) == (ep.total_return, ep.tau_hist)


def test_runtime_config_validation():
    from anytime_mcts import ConfigError

    with pytest.raises(ConfigError, match="clock is 'wall'; allowed: sim, real"):
        RuntimeConfig(clock="wall")
    with pytest.raises(ConfigError, match="miss_policy is 'skip'"):
        RuntimeConfig(miss_policy="skip")
    for bad in (0, -1.0, float("nan"), "soon", True):
        with pytest.raises(ConfigError, match=r"first_wait is .*; allowed: auto, or a number > 0"):
            RuntimeConfig(first_wait=bad)
