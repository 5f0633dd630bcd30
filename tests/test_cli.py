"""The command line: episodes with the simulated clock, benchmarks, errors."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest
from contracts import shm_names

import plants
from anytime_mcts import ConfigError, ModelError
from anytime_mcts.app.cli import main


def _run_json(capsys, *argv):
    assert main(list(argv)) == 0
    return json.loads(capsys.readouterr().out)


def test_run_prints_the_documented_json_and_repeats_itself(capsys):
    argv = [
        "run",
        "--plant",
        "Pendulum-v1",
        "--planner",
        "ssp",
        "--clock",
        "sim",
        "--sims-per-step",
        "20",
        "--episodes",
        "2",
        "--seed",
        "3",
        "--mode",
        "inline",
        "--max-steps",
        "60",
        "--json",
    ]
    first = _run_json(capsys, *argv)
    assert {"plant", "planner", "clock", "sims_per_step", "episodes", "mean_return", "ci95"} <= set(
        first
    )
    assert [e["seed"] for e in first["episodes"]] == [3, 4]
    for ep in first["episodes"]:
        assert {"seed", "return", "steps", "decisions", "tau_hist"} <= set(ep)
        assert ep["steps"] == 60
        assert sum(ep["tau_hist"].values()) == ep["decisions"]
        assert all(1 <= int(t) <= 10 for t in ep["tau_hist"])
        assert ep["corrections"] == 0  # the model is exact
    assert first["mean_return"] == pytest.approx(np.mean([e["return"] for e in first["episodes"]]))
    assert _run_json(capsys, *argv) == first


@pytest.mark.slow
def test_run_in_a_fresh_process_gives_the_same_output():
    argv = [
        sys.executable,
        "-m",
        "anytime_mcts.app.cli",
        "run",
        "--plant",
        "MountainCarContinuous-v0",
        "--planner",
        "pw_hoot",
        "--clock",
        "sim",
        "--sims-per-step",
        "10",
        "--max-steps",
        "40",
        "--json",
    ]
    a = subprocess.run(argv, capture_output=True, text=True, check=True).stdout
    b = subprocess.run(argv, capture_output=True, text=True, check=True).stdout
    assert a == b
    out = json.loads(a)
    assert out["episodes"][0]["tau_hist"] == {"1": out["episodes"][0]["decisions"]}


def test_bench_planner_smoke(capsys):
    out = _run_json(
        capsys,
        "bench",
        "planner",
        "--plant",
        "Pendulum-v1",
        "--planner",
        "ssp",
        "--depth",
        "50",
        "--seconds",
        "0.3",
        "--sims-per-decision",
        "500",
        "--json",
    )
    assert out["sims_per_s"] > 0 and out["model_steps_per_s"] > out["sims_per_s"]
    assert out["warmup_s"] >= 0 and out["segments"] >= 1
    assert out["config"]["depth"] == 50 and out["config"]["tau_max"] == 10


@pytest.mark.slow
def test_bench_planner_with_two_planners_runs_two_searches_at_once_after_one_alone(capsys):
    out = _run_json(
        capsys, "bench", "planner", "--plant", "Pendulum-v1", "--depth", "20", "--seconds",
        "0.3", "--sims-per-decision", "200", "--planners", "2", "--json",
    )  # fmt: skip
    assert out["planners"] == 2 and len(out["per_planner"]) == 2
    assert all(r > 0 for r in out["per_planner"]) and out["alone_sims_per_s"] > 0
    assert out["sims_per_s"] == pytest.approx(sum(out["per_planner"]))
    assert out["scaling"] == pytest.approx(out["sims_per_s"] / out["alone_sims_per_s"])
    assert "raw_scaling" not in out  # a compiled model has no bare frames to compare


@pytest.mark.slow
def test_bench_planner_measures_an_emulated_plants_frames_against_the_bare_emulator(capsys):
    """A model with raw_frames (MuJoCo's, ALE's) is measured against its bare rate, and the
    plant's frame skip sets the decision budget (20 simulations, not 2,000). With two
    planners, the bare rates of both processes say what the cores give this work."""
    out = _run_json(
        capsys, "bench", "planner", "--plant", "InvertedPendulum-v5", "--seconds", "0.3",
        "--planners", "2", "--json",
    )  # fmt: skip
    assert out["frames_per_s"] > 0 and out["raw_frames_per_s"] > 0
    assert 0.0 < out["frames_ratio"] < 2.0
    assert out["sims_per_decision"] == 20
    raw = out["per_planner_raw_frames_per_s"]
    assert len(raw) == 2 and all(r > 0 for r in raw)
    assert out["raw_scaling"] == pytest.approx(sum(raw) / out["raw_frames_per_s"])


def test_bench_planner_python_driver(capsys):
    out = _run_json(
        capsys,
        "bench",
        "planner",
        "--plant",
        "Pendulum-v1",
        "--driver",
        "python",
        "--seconds",
        "0.3",
        "--sims-per-decision",
        "200",
        "--json",
    )
    assert out["driver"] == "python" and out["sims_per_s"] > 0


def test_unknown_plant_names_close_matches(capsys):
    with pytest.raises(
        ConfigError, match=r"unknown plant 'Pendulum-v2'.*did you mean.*Pendulum-v1"
    ):
        plants.make("Pendulum-v2")
    assert main(["run", "--plant", "Pendulm-v1"]) == 2
    assert "did you mean" in capsys.readouterr().err


def test_inline_runs_refuse_a_telemetry_file_they_would_not_write(capsys, tmp_path):
    out = tmp_path / "t.jsonl"
    argv = ["run", "--plant", "Pendulum-v1", "--clock", "sim", "--mode", "inline", "--telemetry",
            str(out)]  # fmt: skip
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [
        "anytime-mcts: error: --telemetry is written by the async runtime; use --mode async"
    ]
    assert not out.exists()


def test_plant_rejects_actions_outside_its_space_and_steps_after_the_end():
    plant = plants.make("Pendulum-v1")
    plant.reset(0)
    with pytest.raises(ModelError, match=r"action 2.5 is outside the box \[-2.0, 2.0\]"):
        plant.step(2.5)
    with pytest.raises(ModelError, match="outside the box"):
        plant.step(float("nan"))
    before = plant.state()
    plant.step(0.0)
    assert not np.array_equal(before, plant.state())
    for _ in range(199):
        plant.step(0.0)
    with pytest.raises(ModelError, match="step after the episode ended"):
        plant.step(0.0)


def test_bench_quality_smoke(capsys):
    out = _run_json(
        capsys,
        "bench",
        "quality",
        "--plants",
        "MountainCarContinuous-v0",
        "--compare",
        "ssp",
        "pw",
        "--episodes",
        "2",
        "--sims-per-step",
        "5",
        "--max-steps",
        "30",
        "--json",
    )
    rows = out["rows"]
    assert [(r["plant"], r["planner"]) for r in rows] == [
        ("MountainCarContinuous-v0", "ssp"),
        ("MountainCarContinuous-v0", "pw"),
    ]
    for r in rows:
        assert r["episodes"] == 2 and r["mean_steps"] <= 30
        assert 0.0 <= r["terminated_rate"] <= 1.0


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--episodes", "0"], "argument --episodes: '0'; allowed: an integer >= 1"),
        (["--seed", "-1"], "argument --seed: '-1'; allowed: an integer >= 0"),
        (["--hz", "0"], "argument --hz: '0'; allowed: a number > 0"),
        (["--hz", "-10"], "argument --hz: '-10'; allowed: a number > 0"),
        (["--max-steps", "-1"], "argument --max-steps: '-1'; allowed: an integer >= 1"),
        (["--tolerance", "-1"], "argument --tolerance: '-1'; allowed: a number >= 0"),
        (["--first-wait", "0"], "argument --first-wait: '0'; allowed: auto, or a number > 0"),
        (["--depth", "0"], "argument --depth: '0'; allowed: an integer >= 1"),
        (["--sims-per-step", "nan"], "argument --sims-per-step: 'nan'; allowed: an integer >= 1"),
        (["--scale", "inf"], "argument --scale: 'inf'; allowed: a number > 0"),
        (["--planners", "0"], "argument --planners: '0'; allowed: auto, or an integer from 1"),
        (["--planners", "two"], "argument --planners: 'two'; allowed: auto, or an integer"),
        (["--planners", "65"], "argument --planners: '65'; allowed: auto, or an integer from"),
    ],
)
def test_bad_arguments_are_one_line_and_exit_2(capsys, argv, message):
    with pytest.raises(SystemExit) as exit_info:
        main(["run", *argv])
    assert exit_info.value.code == 2
    err = capsys.readouterr().err
    (line,) = err.strip().splitlines()
    assert line.startswith(f"anytime-mcts run: error: {message}")


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--plant-opt", "actuator_noise=abc"], "actuator_noise is 'abc'; allowed: a number"),
        (["--plant-opt", "params={bad json"], "params is '{bad json'; allowed: a JSON object"),
        (["--plant-opt", "bogus=1"], "Pendulum-v1 has no option 'bogus'; allowed: "),
        (["--planner", "uct", "--mode", "async"], "proposal 'untried' (UCT) needs discrete"),
        (["--telemetry", "/nonexistent/dir/t.jsonl"], "--telemetry '/nonexistent/dir/t.jsonl'"),
    ],
)
def test_bad_options_are_one_config_error_line_before_any_work(capsys, argv, message):
    assert main(["run", "--max-steps", "2", *argv]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(f"anytime-mcts: error: {message}"), err


@pytest.mark.slow
def test_bench_controller_smoke(capsys):
    out = _run_json(
        capsys, "bench", "controller", "--plant", "Pendulum-v1", "--depth", "10", "--hz", "20",
        "40", "--calls", "30", "--json", "--timing",
    )  # fmt: skip
    assert out["calls"] == 30 and out["load"] == 0
    for rate in ("20hz", "40hz"):
        r = out[rate]
        assert 0 < r["act_p50_us"] <= r["act_p99_us"] <= r["act_p999_us"] <= r["act_max_us"]
        assert r["act_max_us"] < 1e6  # act never waits on the real clock
        # The floor beside it: one read of the reply slot, timed at each step.
        assert 0 < r["floor_p50_us"] <= r["floor_p99_us"] <= r["floor_p999_us"] < 1e6
        assert r["episodes"] == 1 and r["decisions"] >= 3 and r["misses"] >= 0
        assert r["worst_stall_ms"] > 0 and r["host_steal_ms"] >= 0
        # --timing: where the time went, every miss with a cause.
        assert sum(r["miss_causes"].values()) == r["misses"]
        assert r["published_before_deadline_p50_ms"] > 0
        assert r["offers_taken"] <= r["decisions"]


@pytest.mark.slow
def test_bench_runtime_smoke(capsys):
    out = _run_json(
        capsys, "bench", "runtime", "--plant", "Pendulum-v1", "--depth", "10", "--hz", "20",
        "--seconds", "1", "--sims-per-step", "10", "--sim-steps", "250", "--json", "--load", "1",
    )  # fmt: skip
    assert out["load"] == 1  # one burner beside it, and none after (the tests of load)
    assert out["sim_steps"] >= 250 and out["handoffs"] >= 250  # two episodes of 200 steps
    assert out["ticks"] >= 20 and out["deadline_misses"] >= 0
    assert sum(out["miss_causes"].values()) == out["deadline_misses"]
    assert 0 <= out["offers_taken"] <= out["ticks"]
    assert out["host_steal_ms"] >= 0  # what the host took from this machine meanwhile
    assert out["published_before_deadline_p50_ms"] > 0  # decisions come before their ticks
    assert out["read_after_publish_p99_ms"] >= 0
    for key in ("handoff_p50_us", "handoff_p99_us", "handoff_p999_us", "handoff_max_us"):
        assert 0 < out[key] < 1e6
    assert out["handoff_p50_us"] <= out["handoff_p99_us"] <= out["handoff_max_us"]
    # The floor beside it: bare replies through the same channel, no search.
    assert 0 < out["handoff_floor_p50_us"] <= out["handoff_floor_p99_us"] < 1e6
    assert out["throughput_ratio"] > 0
    # The worker's worst stall covers at least one chunk of simulations (a real gap between
    # two budget checks), and it is reported against the period.
    assert 0 < out["worker_stall_max_ms"] < 1e4
    assert out["worker_stall_period_fraction"] == out["worker_stall_max_ms"] / 50.0


@pytest.mark.slow
def test_bench_soak_smoke(capsys):
    out = _run_json(
        capsys, "bench", "soak", "--plant", "Pendulum-v1", "--depth", "10", "--minutes", "0.05",
        "--json", "--plant-opt", 'params={"m": 1.3}', "--adapt", "m",  # fits after publications
    )  # fmt: skip
    assert out["episodes"] >= 1 and out["steps"] >= 200
    assert out["restarts"] == 0 and out["shm_left"] == [] and out["fds_left"] <= 0
    assert len(out["rss_worker_mb"]) == 2 and out["rss_worker_mb"][0] > 10
    assert out["tick_lateness_max_ms"] >= out["tick_lateness_p99_ms"] >= 0
    assert out["worker_stall_max_ms"] > 0


def test_bench_load_runs_low_priority_burners_and_leaves_none_behind():
    import psutil

    from anytime_mcts.app.bench import load

    me = psutil.Process()
    before = set(me.children())  # a resource tracker of an earlier test, say
    with load(2):
        burners = [p for p in me.children() if p not in before]
        assert len(burners) == 2
        assert all(p.nice() == 19 for p in burners if p.is_running())
    _, alive = psutil.wait_procs(burners, timeout=5.0)
    assert not alive and set(me.children()) <= before


def test_the_handoff_floor_times_bare_replies_and_leaves_nothing_behind():
    """bench runtime's floor: replies through a real channel from a real process, each
    timed from its write to its read, and neither process nor segment left."""
    import psutil

    from anytime_mcts.app.bench import handoff_floor

    me = psutil.Process()
    before, segments = set(me.children()), shm_names()
    times = handoff_floor(200, gap=1e-4)
    assert len(times) == 200 and times == sorted(times)
    assert times[0] > 0 and times[-1] < 5.0
    left = [
        p
        for p in me.children()
        if p not in before and "resource_tracker" not in " ".join(p.cmdline())
    ]
    assert not left and shm_names() <= segments


@pytest.mark.slow
def test_the_handoff_floors_echo_ends_with_a_killed_benchmark():
    import subprocess
    import sys
    import time

    import psutil

    code = (
        "from anytime_mcts.app.bench import handoff_floor\n"
        "if __name__ == '__main__':\n    handoff_floor(10**9)\n"
    )
    proc = subprocess.Popen([sys.executable, "-c", code])
    end = time.monotonic() + 60
    echo: list[psutil.Process] = []
    while time.monotonic() < end and not echo:
        children = psutil.Process(proc.pid).children()
        echo = [p for p in children if "resource_tracker" not in " ".join(p.cmdline())]
        time.sleep(0.05)
    assert echo, "the echo process never started"
    time.sleep(2.0)  # it imports and replies
    proc.kill()  # no finally runs: the echo sees its parent gone
    proc.wait()
    _, alive = psutil.wait_procs(echo, timeout=5.0)
    assert not [p for p in alive if p.status() != psutil.STATUS_ZOMBIE]


@pytest.mark.slow
def test_bench_loads_burners_end_with_a_killed_benchmark():
    import subprocess
    import sys
    import time

    import psutil

    code = "from anytime_mcts.app.bench import load\nwith load(1):\n    input()\n"
    proc = subprocess.Popen([sys.executable, "-c", code], stdin=subprocess.PIPE)
    end = time.monotonic() + 30
    while time.monotonic() < end and not psutil.Process(proc.pid).children():
        time.sleep(0.02)
    (burner,) = psutil.Process(proc.pid).children()
    proc.kill()  # no finally runs: the burner sees its parent gone
    proc.wait()
    proc.stdin.close()
    _, alive = psutil.wait_procs([burner], timeout=5.0)
    assert not [p for p in alive if p.status() != psutil.STATUS_ZOMBIE]


def test_compile_puts_the_search_in_the_cache_and_names_a_bad_id(capsys):
    # That a second process then loads instead of compiling: tests/test_kernels.py.
    assert main(["compile", "Pendulum-v1"]) == 0
    assert capsys.readouterr().out == "the search for Pendulum-v1 is in the cache\n"
    assert main(["compile", "Pendulumm-v1"]) == 2
    assert "unknown plant 'Pendulumm-v1'; did you mean Pendulum-v1" in capsys.readouterr().err
