"""A loop the user owns: the Controller and EnvController, in both clocks."""

from __future__ import annotations

import gc
import io
import json
import os
import pathlib
import signal
import threading
import time
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
from contracts import deadlines_met, shm_names

import plants
from anytime_mcts import ConfigError, StateError
from anytime_mcts.app.compose import planner_config
from anytime_mcts.runtime import Controller, Runtime, RuntimeConfig, planner_spec


def _spec() -> Any:
    return planner_spec(planner_config(plants.make("Pendulum-v1"), "ssp").replace(depth=30))


def _own_loop(
    ctl: plants.EnvController, seed: int, steps: int, params: dict[str, float], period=0.0
) -> tuple[float, list[Any]]:
    """The user's loop: it steps its own environment, at ``period`` seconds a step (0: as
    fast as the controller answers), and asks for each action."""
    env = gym.make("Pendulum-v1")
    for name, value in params.items():
        setattr(env.unwrapped, name, value)
    env.reset(seed=seed)
    total, action = 0.0, ctl.reset_env(env, seed=seed)
    actions, t0 = [action], time.monotonic()
    for k in range(steps):
        _, reward, terminated, truncated, _ = env.step(action)
        total += float(reward)
        if terminated or truncated or k + 1 == steps:
            break
        if period:
            time.sleep(max(0.0, t0 + (k + 1) * period - time.monotonic()))
        action = ctl.act_env(env)
        actions.append(action)
    env.close()
    return total, actions


@pytest.mark.slow
@pytest.mark.parametrize("params", [{}, {"m": 1.3}], ids=["exact", "heavier"])
def test_a_users_loop_in_the_simulated_clock_is_runtime_run_bit_for_bit(params):
    # The user's env is the plant; the model is built for the nominal pendulum, so the
    # heavier one is a plant that is not the model (corrections, and a refit model).
    spec = _spec()
    rcfg = RuntimeConfig(clock="sim", sims_per_step=30, max_steps=80, standby=False)
    with Runtime(plants.make("Pendulum-v1", params=params), spec, rcfg) as rt:
        expected = rt.run(2, seed=4)
    before = shm_names()
    with plants.EnvController("Pendulum-v1", spec, rcfg) as ctl:
        got = []
        for seed in (4, 5):
            total, _ = _own_loop(ctl, seed, 80, params)
            got.append((total, ctl.summary()))
    del ctl  # its semaphores go with it
    gc.collect()
    assert shm_names() <= before
    for (total, summary), ep in zip(got, expected, strict=True):
        assert total == ep.total_return
        assert summary["decisions"] == ep.decisions and summary["tau_hist"] == ep.tau_hist
        assert (summary["corrections"], summary["misses"]) == (ep.corrections, ep.misses)
    if params:
        assert got[0][1]["corrections"] > 0 and got[0][1]["adoptions"] == 1


@pytest.mark.slow
def test_a_users_loop_on_its_own_thread_in_real_time_late_steps_and_repeated_calls():
    # Opened here, driven from another thread (a ROS executor's, a game's): one step two
    # periods late, one step asked twice, and one step right after the one before (a loop
    # that catches up: a new state, so a new step). Every call gets an action at once.
    plant = plants.make("Pendulum-v1")
    rcfg = RuntimeConfig(clock="real")
    with Controller(plant, _spec(), rcfg) as ctl:
        period = ctl.period
        out: dict[str, Any] = {}

        def loop() -> None:
            state = plant.reset(7)
            action = ctl.reset(state, seed=7)
            t0, late = time.monotonic(), 0.0
            calls = []
            for k in range(1, 60):
                plant.step(action)
                state = plant.state()
                if k == 20:
                    late = 2 * period  # this step comes two periods late
                if k != 41:  # step 41 comes at once after step 40
                    time.sleep(max(0.0, t0 + k * period + late - time.monotonic()))
                started = time.perf_counter()
                action = ctl.act(state)
                calls.append(time.perf_counter() - started)
                if k == 30:
                    assert ctl.act(state) == action  # the same step again
                assert -2.0 <= action <= 2.0
            out.update(summary=ctl.summary(), calls=calls)

        t = threading.Thread(target=loop)
        t.start()
        t.join(60)
        assert not t.is_alive()
    summary = out["summary"]
    assert summary["steps"] == 59 and summary["repeats"] == 1
    assert summary["decisions"] >= 59 // 10  # tau is at most 10
    assert sum(summary["tau_hist"].values()) == summary["decisions"]


@pytest.mark.slow
def test_the_worker_killed_under_a_users_loop_is_replaced_and_actions_keep_coming():
    plant = plants.make("Pendulum-v1")
    tel = io.StringIO()
    with Controller(plant, _spec(), RuntimeConfig(clock="real"), telemetry=tel) as ctl:
        victim = ctl.supervisor.active
        assert victim is not None and ctl.supervisor.spare is not None
        state = plant.reset(3)
        action = ctl.reset(state, seed=3)
        t0 = time.monotonic()
        with pytest.warns(RuntimeWarning, match=r"worker \d+ failed .*; replaced"):
            for k in range(1, 80):
                plant.step(action)
                if k == 20:
                    os.kill(victim.process.pid, signal.SIGKILL)
                time.sleep(max(0.0, t0 + k * ctl.period - time.monotonic()))
                action = ctl.act(plant.state())
                assert -2.0 <= action <= 2.0
        summary = ctl.summary()
    events = [json.loads(line) for line in tel.getvalue().splitlines()]
    assert summary["restarts"] == 1 and summary["steps"] == 79
    assert any(e.get("event") == "takeover" for e in events)
    assert summary["decisions"] >= 79 // 10


@pytest.mark.slow
@pytest.mark.parametrize(
    ("bad", "message"),
    [
        ([0.1, 0.2], r"state is \[0.1, 0.2\]; allowed: 2 finite floats \(shape \(2,\)\)"),
        ([np.nan, 0.0], r"state is \[nan, 0.0\]; allowed: 2 finite floats"),
        ("up", r"state is 'up'; allowed: 2 finite floats"),
    ],
)
def test_bad_calls_are_one_line_and_leave_nothing_behind(bad, message):
    before = shm_names()
    plant = plants.make("Pendulum-v1")
    ctl = Controller(plant, _spec(), RuntimeConfig(clock="sim", sims_per_step=10, standby=False))
    state = plant.reset(0)
    with pytest.raises(StateError, match=r"act needs an episode: call reset\(state\) first"):
        ctl.act(state)
    if bad == [0.1, 0.2]:  # Pendulum's model state is (theta, theta_dot): 2 floats
        bad = [0.1, 0.2, 0.3]
        message = message.replace(r"\[0.1, 0.2\]", r"\[0.1, 0.2, 0.3\]")
    with pytest.raises(ConfigError, match=message):
        ctl.reset(bad)
    ctl.reset(state, seed=0)
    with pytest.raises(ConfigError, match=message):
        ctl.act(bad)
    with pytest.raises(ConfigError, match=r"seed is -1; allowed: an integer >= 0"):
        ctl.reset(state, seed=-1)
    ctl.act(state)  # what went before changed nothing
    ctl.close()
    ctl.close()
    with pytest.raises(StateError, match="the controller is closed; open a new one"):
        ctl.act(state)
    del ctl
    gc.collect()
    assert shm_names() <= before


@pytest.mark.slow
def test_a_time_that_is_not_a_number_is_one_line():
    plant = plants.make("Pendulum-v1")
    with Controller(plant, _spec(), RuntimeConfig(clock="real", standby=False)) as ctl:
        state = plant.reset(0)
        with pytest.raises(ConfigError, match=r"time is nan; allowed: a finite number"):
            ctl.reset(state, time=float("nan"))
        ctl.reset(state, time=1000.0)  # the caller's clock, any origin
        time.sleep(ctl.period)
        with pytest.raises(ConfigError, match=r"time is 'now'; allowed: a finite number"):
            ctl.act(state, time="now")
        assert -2.0 <= ctl.act(state, time=1000.0 + ctl.period) <= 2.0


def test_an_ale_game_is_refused_by_env_controller_in_one_line():
    with pytest.raises(ConfigError, match=r"ALE/Pong-v5: act_env reads a gymnasium"):
        plants.EnvController("ALE/Pong-v5")


EXAMPLES = pathlib.Path(__file__).resolve().parents[1] / "scripts" / "examples"


@pytest.mark.slow
def test_the_own_loop_examples_run_and_report_their_episodes():
    import subprocess
    import sys

    argv = [sys.executable, str(EXAMPLES / "own_loop.py"), "--episodes", "2", "--steps", "30",
            "--jitter", "0.2", "--json"]  # fmt: skip
    proc = subprocess.run(argv, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    episodes = json.loads(proc.stdout)["episodes"]
    assert [e["seed"] for e in episodes] == [0, 1]
    assert all(e["steps"] == 29 and e["decisions"] >= 3 for e in episodes)  # 30 actions
    argv = [sys.executable, str(EXAMPLES / "asyncio_loop.py"), "--episodes", "1", "--steps",
            "30"]  # fmt: skip
    proc = subprocess.run(argv, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.startswith("episode 1/1 seed=0 return=")
    bad = subprocess.run(
        [sys.executable, str(EXAMPLES / "own_loop.py"), "--jitter", "1.5"],
        capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert bad.returncode == 2 and "--jitter is 1.5; allowed: a number from 0 to below 1" in (
        bad.stderr
    )


@pytest.mark.slow
def test_a_caller_whose_steps_come_early_has_its_deadlines_moved_earlier_by_as_much():
    # The worker counts deadlines from each observation's time: a step 10 ms early (a
    # timer jittered by 20%) dates the observations 10 ms earlier from then on, so that
    # the next decisions are published before their steps may come.
    plant = plants.make("Pendulum-v1")
    with Controller(plant, _spec(), RuntimeConfig(clock="real", standby=False)) as ctl:
        period, state = ctl.period, plant.reset(0)
        ctl.reset(state, seed=0, time=100.0)
        stamps = [100.0 + period, 100.0 + 1.8 * period, 100.0 + 2.8 * period]
        for t in stamps:
            ctl.act(state, time=t)
        channel = ctl.supervisor.links[0].channel
        seen = [channel.read_observation(ctl.episode_id, k).time for k in (1, 2, 3)]
    gaps = [seen[1] - seen[0], seen[2] - seen[1]]
    assert gaps == pytest.approx([0.8 * period - 0.2 * period, period], abs=1e-9)


@pytest.mark.slow
def test_a_reset_returns_no_sooner_than_the_time_the_deadlines_are_counted_from():
    # Step 0 starts when reset returns, and the workers count the deadlines of the steps
    # after it from observation 0's time. With steps that came 20% early, that time lies
    # 20% of a period before the return: a reset that returned as soon as the first
    # decision was published (a margin before it) had a jittered loop's step 1 come
    # before its decision.
    plant = plants.make("Pendulum-v1")
    with Controller(plant, _spec(), RuntimeConfig(clock="real", standby=False)) as ctl:
        period, state = ctl.period, plant.reset(0)
        ctl.reset(state, seed=0, time=100.0)
        for t in (100.0 + period, 100.0 + 1.8 * period):
            ctl.act(state, time=t)
        t0 = ctl.clock.now()
        ctl.reset(plant.reset(1), seed=1)
        t1 = ctl.clock.now()
        start = ctl.supervisor.links[0].channel.read_observation(ctl.episode_id, 0).time
    # The first decision had first_wait: auto, the plant's longest hold.
    assert start >= t0 + plant.tau_range[1] * period
    assert start + 0.2 * period <= t1 + 1e-9


@pytest.mark.slow
@pytest.mark.parametrize("planners", [1, 2])
def test_a_plant_that_reads_the_first_decision_late_still_finds_it(planners):
    # The plant waits for every worker's first decision of an episode; a worker publishes
    # nothing after it until the plant's first observation comes. Before, a plant kept
    # from its core for longer than the first edge (the host taking its vCPU; here a sleep
    # of 8 periods before its first read) found a later decision or an offer in the reply
    # slot and waited for ever: seen with 2 workers, where the plant reads the second
    # worker's slot only once the first worker has answered.
    from anytime_mcts.runtime._channel import REPLY_DECISION

    class LateReader(Controller):
        def _first_decision(self, step: int, seed: int) -> Any:
            time.sleep(8 * self.period)
            for link in self.supervisor.links:
                r = link.channel.read_reply()[1]
                if (r.episode, r.for_step, r.kind) != (self.episode_id, step, REPLY_DECISION):
                    raise AssertionError(f"the reply slot holds {r}")
            return super()._first_decision(step, seed)

    plant = plants.make("Pendulum-v1")
    # Holds of one step: the decision for step 1 is due one period after the first.
    spec = planner_spec(planner_config(plant, "ssp").replace(depth=30, tau_max=1))
    # The first decision has one period (not the plant's longest hold), 8 before the read.
    rcfg = RuntimeConfig(clock="real", planners=planners, standby=False, first_wait=0.05)
    with LateReader(plant, spec, rcfg) as ctl:
        action = ctl.reset(plant.reset(0), seed=0)
        for _ in range(3):
            plant.step(action)
            time.sleep(ctl.period)
            action = ctl.act(plant.state())
        # Once the plant has the first decisions, the next ones come before their steps
        # (a worker that held them until the plant's first observation missed step 1).
        summary = ctl.summary()
        assert summary["decisions"] + summary["misses"] == 4, summary
        assert deadlines_met(summary, ctl.period), summary
        ctl.reset(plant.reset(1), seed=1)  # and the next episode's
