"""The library as its users meet it: the command's defaults are the API's, workers need no
``__main__`` guard, misuse is a state error, not a configuration one."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time

import gymnasium as gym
import numpy as np
import pytest
from contracts import cli_returns, shm_names

import plants
from anytime_mcts import ConfigError, PlannerStateError, SSPPlanner, StateError, preset
from anytime_mcts.app.cli import build_parser
from anytime_mcts.app.commands import run_config
from anytime_mcts.runtime import (
    Controller,
    Runtime,
    RuntimeConfig,
    default_planner,
    planner_spec,
    run_episode_inline,
)
from plants._registry import _REGISTRY

# Every registered id, a generic gymnasium id, an unregistered MuJoCo id and an ALE game.
IDS = (*sorted(_REGISTRY), "CartPole-v1", "Walker2d-v5", "ALE/Pong-v5")


@pytest.mark.filterwarnings("ignore::plants.SlowModelWarning")
@pytest.mark.parametrize("env_id", IDS)
def test_the_command_with_no_flags_plans_as_the_api_does_by_default(env_id):
    plant = plants.make(env_id)
    try:
        cfg, rcfg = run_config(build_parser().parse_args(["run", "--plant", env_id]), plant)
        assert planner_spec(cfg) == default_planner(plant)
        assert rcfg == RuntimeConfig()
        assert rcfg.clock == "real" and rcfg.preempt == "auto"
    finally:
        plant.close()


@pytest.mark.slow
def test_runtime_controller_and_env_controller_fill_in_the_same_defaults():
    plant = plants.make("Pendulum-v1", actuator_noise=0.5)
    cfg, rcfg = run_config(build_parser().parse_args(["run", "--plant", "Pendulum-v1"]), plant)
    with Runtime(plant) as rt:
        assert rt.planner == planner_spec(cfg)
        assert rt.config == rcfg
        assert rt.controller.preempt == plant.preempt == 0.005  # the plant's own threshold
    with plants.EnvController("Pendulum-v1", actuator_noise=0.5) as ctl:
        assert ctl.planner == planner_spec(cfg) and ctl.config == rcfg
        assert ctl.preempt == plant.preempt


@pytest.mark.parametrize(
    ("env_id", "options", "seed"),
    [("Pendulum-v1", {"actuator_noise": 0.5}, 7790), ("InvertedPendulum-v5", {}, 0)],
)
@pytest.mark.slow
def test_runtime_with_its_defaults_returns_what_the_command_returns_bit_for_bit(
    env_id, options, seed
):
    argv = ["--plant", env_id, "--clock", "sim", "--sims-per-step", "20", "--max-steps", "40",
            "--episodes", "2", "--seed", str(seed)]  # fmt: skip
    for key, value in options.items():
        argv += ["--plant-opt", f"{key}={value}"]
    command = cli_returns(*argv)
    plant = plants.make(env_id, **options)
    with Runtime(plant, config=RuntimeConfig(clock="sim", sims_per_step=20, max_steps=40)) as rt:
        api = [ep.total_return for ep in rt.run(2, seed)]
    assert api == command
    inline = [
        run_episode_inline(plant, sims_per_step=20, seed=s, max_steps=40).total_return
        for s in (seed, seed + 1)
    ]
    if env_id == "Pendulum-v1":  # the inline default pre-empts too: a noisy plant is cut
        assert inline == command


@pytest.mark.slow
def test_an_env_controller_loop_on_a_noisy_plant_is_the_runtime_bit_for_bit():
    """A user's gymnasium loop with the plant's actuator noise, simulated clock: the same
    returns, pre-emptions and all, as the runtime's own loop on plants.make's noisy plant."""
    cfg = RuntimeConfig(clock="sim", sims_per_step=20, max_steps=40, standby=False)
    env = gym.make("Pendulum-v1")
    with plants.EnvController("Pendulum-v1", config=cfg, actuator_noise=0.5) as ctl:
        env.reset(seed=7790)
        noise = np.random.default_rng([7790, 0x5EED])  # as the noisy plant draws it
        action, total = ctl.reset(ctl.state_of(env), seed=7790), 0.0
        for _ in range(40):
            a = np.array(float(action) + noise.normal(0.0, 0.5), np.float32).reshape(1)
            total += env.step(a)[1]
            action = ctl.act(ctl.state_of(env))
        cuts = ctl.summary()["preemptions"]
    with Runtime(plants.make("Pendulum-v1", actuator_noise=0.5), config=cfg) as rt:
        (ep,) = rt.run(1, 7790)
    assert ep.steps == 40 and total == ep.total_return
    assert cuts == ep.preemptions > 0


@pytest.mark.slow
def test_observe_sends_the_next_steps_state_at_once_and_act_then_only_picks_up():
    plant = plants.make("Pendulum-v1", actuator_noise=0.5)
    cfg = RuntimeConfig(clock="sim", sims_per_step=20, standby=False)
    runs = []
    for observe in (True, False):
        with Controller(plant, config=cfg) as ctl:
            with pytest.raises(StateError, match=r"^observe needs an episode: call reset"):
                ctl.observe(plant.reset(7790))
            action, actions = ctl.reset(plant.reset(7790), seed=7790), []
            for k in range(1, 30):
                plant.step(action)
                if observe:
                    ctl.observe(plant.state())
                    sent = ctl.supervisor.links[0].channel.read_observation(ctl.episode_id, k)
                    assert sent is not None and np.array_equal(sent.state, plant.state())
                action = ctl.act(plant.state())
                actions.append(action)
            runs.append((actions, ctl.summary()["preemptions"]))
    assert runs[0] == runs[1]  # the simulated clock: the same run, observed early or not


def test_a_pendulum_with_noise_is_cut_by_default_and_not_with_preempt_none():
    plant = plants.make("Pendulum-v1", actuator_noise=0.5)
    cut = run_episode_inline(plant, sims_per_step=20, seed=7790, max_steps=60)
    never = run_episode_inline(plant, sims_per_step=20, seed=7790, max_steps=60, drift=None)
    assert cut.preemptions > 0 and never.preemptions == 0


GUARD_FREE = """\
import plants
from anytime_mcts.runtime import Runtime, RuntimeConfig

plant = plants.make("Pendulum-v1")
with Runtime(plant, config=RuntimeConfig(clock={clock!r}, sims_per_step=10, max_steps=20,
                                         standby=False)) as rt:
    (ep,) = rt.run(1, seed=0)
print("steps", ep.steps, "misses", ep.misses)
"""


@pytest.mark.slow
@pytest.mark.parametrize("clock", ["sim", "real"])
@pytest.mark.parametrize("how", ["script", "stdin"])
def test_a_script_without_a_main_guard_and_python_stdin_open_a_runtime(tmp_path, clock, how):
    before = shm_names()
    source = GUARD_FREE.format(clock=clock)
    if how == "script":
        script = tmp_path / "plan.py"
        script.write_text(source)
        proc = subprocess.run([sys.executable, str(script)], capture_output=True, text=True,
                              timeout=300)  # fmt: skip
    else:
        proc = subprocess.run([sys.executable, "-"], input=source, capture_output=True,
                              text=True, timeout=300, cwd=tmp_path)  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.splitlines()[-1].startswith("steps 20 misses ")
    assert "freeze_support" not in proc.stderr
    assert shm_names() <= before


@pytest.mark.slow
def test_a_worker_imports_a_planner_from_the_callers_folder_without_a_guard(tmp_path):
    (tmp_path / "my_planner.py").write_text(
        textwrap.dedent("""\
        def make(model, seed, depth):
            from anytime_mcts import SSPPlanner, preset
            return SSPPlanner(model, preset("ssp", depth=depth, tau_max=3), seed=seed)
        """)
    )
    (tmp_path / "main.py").write_text(
        textwrap.dedent("""\
        import plants
        from anytime_mcts.runtime import PlannerSpec, Runtime, RuntimeConfig
        spec = PlannerSpec("my_planner:make", {"depth": 10})
        cfg = RuntimeConfig(clock="sim", sims_per_step=10, max_steps=10, standby=False)
        with Runtime(plants.make("Pendulum-v1"), spec, cfg) as rt:
            (ep,) = rt.run(1, seed=0)
        print(ep.steps, max(ep.tau_hist))
        """)
    )
    proc = subprocess.run([sys.executable, "main.py"], cwd=tmp_path, capture_output=True,
                          text=True, timeout=300)  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    steps, tau = map(int, proc.stdout.split())
    assert steps == 10 and tau <= 3


KILLED = """\
import os, signal, time, warnings
import plants
from anytime_mcts.runtime import Controller, RuntimeConfig

plant = plants.make("Pendulum-v1")
with Controller(plant, config=RuntimeConfig(clock="real")) as ctl:
    victim = ctl.supervisor.active.process.pid
    action = ctl.reset(plant.reset(3), seed=3)
    t0 = time.monotonic()
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        for k in range(1, 60):
            plant.step(action)
            if k == 15:
                os.kill(victim, signal.SIGKILL)
            time.sleep(max(0.0, t0 + k * ctl.period - time.monotonic()))
            action = ctl.act(plant.state())
    s = ctl.summary()
print(s["restarts"], s["misses"], s["steps"], s["worst_stall_ms"], len(caught))
"""


@pytest.mark.slow
def test_a_worker_killed_under_a_guard_free_script_is_replaced_at_one_miss_at_most(tmp_path):
    before = shm_names()
    script = tmp_path / "killed.py"
    script.write_text(KILLED)
    proc = subprocess.run([sys.executable, str(script)], capture_output=True, text=True,
                          timeout=300)  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    restarts, misses, steps, stall, warned = proc.stdout.split()
    assert (int(restarts), int(steps), int(warned)) == (1, 59, 1)
    # The spare takes over at the tick the loss is seen. When that tick ended the edge in
    # force, the killed worker owed its decision and the tick is one miss (the miss
    # policy, docs/runtime.md); the spare decides the next one. More is the host's only
    # when a stall outlasted the margin's cap (half of the 50 ms period), as
    # tests/contracts.deadlines_met has it. Seen in CI: 1 miss with an 8.6 ms stall.
    assert int(misses) <= 1 or float(stall) > 25.0, proc.stdout
    assert shm_names() <= before


def test_a_planner_factory_in_the_main_module_is_one_line(tmp_path):
    script = tmp_path / "main_factory.py"
    script.write_text(
        textwrap.dedent("""\
        import plants
        from anytime_mcts.runtime import PlannerSpec, Runtime
        def make(model, seed):
            raise AssertionError("never called")
        Runtime(plants.make("Pendulum-v1"), PlannerSpec("__main__:make"))
        """)
    )
    proc = subprocess.run([sys.executable, str(script)], capture_output=True, text=True,
                          timeout=300)  # fmt: skip
    assert proc.returncode == 1
    last = proc.stderr.strip().splitlines()[-1]
    assert last == (
        "anytime_mcts._errors.ConfigError: planner factory '__main__:make' is in the script "
        "being run, which worker processes do not import; move make to a module of its own "
        "(e.g. my_planner.py beside the script) and name it 'my_planner:make'"
    )


def test_misuse_of_an_objects_state_is_a_state_error_not_a_config_error():
    plant = plants.make("Pendulum-v1")
    state = plant.reset(0)
    ctl = Controller(plant, config=RuntimeConfig(clock="sim", sims_per_step=10, standby=False))
    with pytest.raises(StateError, match=r"^act needs an episode: call reset\(state\) first$"):
        ctl.act(state)
    ctl.close()
    with pytest.raises(StateError, match=r"^the controller is closed; open a new one$") as info:
        ctl.act(state)
    assert not isinstance(info.value, ConfigError)
    with pytest.raises(StateError, match="the controller is closed"):
        ctl.reset(state)

    planner = SSPPlanner(plants.pendulum_model(), preset("ssp", depth=10, tau_max=3), seed=0)
    planner.reset(state)
    planner.improve(50)
    decision = planner.decide()
    planner.advance(decision)
    with pytest.raises(PlannerStateError) as second:
        planner.advance(decision)
    assert isinstance(second.value, StateError) and not isinstance(second.value, ConfigError)


def test_a_preempt_threshold_for_a_plant_without_a_drift_scale_is_one_line():
    plant = plants.make("Reacher-v5")
    assert plant.drift_scale is None
    with pytest.raises(ConfigError, match=r"^preempt is 0.1: Reacher-v5 has no drift scale"):
        Controller(plant, config=RuntimeConfig(preempt=0.1))
    with pytest.raises(ConfigError, match=r"^preempt is 'sometimes'; allowed: auto, a number"):
        RuntimeConfig(preempt="sometimes")  # type: ignore[arg-type]


@pytest.mark.slow
def test_a_killed_parent_of_a_guard_free_script_leaves_no_worker_and_no_shared_memory(tmp_path):
    import psutil

    before = shm_names()
    script = tmp_path / "long.py"
    script.write_text(GUARD_FREE.format(clock="real").replace("max_steps=20", "max_steps=2000"))
    proc = subprocess.Popen([sys.executable, str(script)], stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL)  # fmt: skip
    parent = psutil.Process(proc.pid)
    try:
        deadline = time.monotonic() + 120
        while not any("spawn_main" in " ".join(c.cmdline()) for c in parent.children()):
            assert time.monotonic() < deadline, "no worker started"
            time.sleep(0.1)
        time.sleep(1.0)  # the episode is under way
        children = parent.children(recursive=True)
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout=10)
        _, alive = psutil.wait_procs(children, timeout=10)
        assert not alive
    finally:
        if proc.poll() is None:
            proc.kill()
    deadline = time.monotonic() + 10  # the resource tracker unlinks once the parent is gone
    while not shm_names() <= before and time.monotonic() < deadline:
        time.sleep(0.1)
    assert shm_names() <= before
