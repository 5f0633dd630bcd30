"""Where the plant and the workers run, and the plant loop's priority (issue 22, item 4)."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap

import psutil
import pytest

import plants
from anytime_mcts import ConfigError, SSPConfig
from anytime_mcts.app.cli import main
from anytime_mcts.runtime import Runtime, RuntimeConfig, planner_spec

pytestmark = pytest.mark.skipif(not sys.platform.startswith("linux"), reason="Linux scheduling")

CPUS = sorted(os.sched_getaffinity(0))


def _may_raise_priority() -> bool:
    """Root or CAP_SYS_NICE: the right to a niceness below 0 and to SCHED_FIFO."""
    probe = "import os; os.setpriority(os.PRIO_PROCESS, 0, -1)"
    return subprocess.run([sys.executable, "-c", probe], capture_output=True).returncode == 0


@pytest.mark.slow  # a real-clock episode
@pytest.mark.skipif(len(CPUS) < 2, reason="needs two CPUs to place the plant and the worker")
def test_the_plant_and_the_worker_run_where_they_are_told_and_the_plant_gets_back_its_own():
    plant = plants.make("Pendulum-v1")
    spec = planner_spec(SSPConfig(**plant.planning, max_tree_bytes=1 << 20))
    privileged = _may_raise_priority()
    cfg = RuntimeConfig(
        clock="real", max_steps=10, standby=False, plant_cpus=(CPUS[0],),
        worker_cpus=(CPUS[1],), plant_nice=-3 if privileged else 5, realtime=privileged,
    )  # fmt: skip
    before = (os.sched_getaffinity(0), os.getpriority(os.PRIO_PROCESS, 0), os.sched_getscheduler(0))
    seen: list[tuple[set[int], int, int, set[int], int]] = []

    def look(row, state):
        worker = psutil.Process(rt.controller.supervisor.active.process.pid)
        seen.append(
            (os.sched_getaffinity(0), os.getpriority(os.PRIO_PROCESS, 0),
             os.sched_getscheduler(0), set(worker.cpu_affinity()), worker.nice())
        )  # fmt: skip

    with Runtime(plant, spec, cfg, on_step=look) as rt:
        (ep,) = rt.run(1, 0)
    assert ep.steps == 10 and seen
    plant_cpus, nice, policy, worker_cpus, worker_nice = seen[-1]
    assert plant_cpus == {CPUS[0]} and worker_cpus == {CPUS[1]}
    assert nice == cfg.plant_nice and worker_nice == before[1]  # the workers keep the caller's
    assert policy & ~os.SCHED_RESET_ON_FORK == (os.SCHED_FIFO if privileged else before[2])
    after = (os.sched_getaffinity(0), os.getpriority(os.PRIO_PROCESS, 0), os.sched_getscheduler(0))
    assert after[0] == before[0] and after[2] == before[2]
    # A niceness lowered below the caller's comes back; a raised one only with the right.
    assert after[1] == before[1] or (not privileged and after[1] == 5)


def test_cpus_out_of_reach_are_one_line(capsys):
    outside = max(CPUS) + 1
    with pytest.raises(ConfigError, match=rf"^worker_cpus is {outside}; allowed: CPUs of "):
        RuntimeConfig(worker_cpus=(outside,))
    with pytest.raises(ConfigError, match=r"^plant_cpus is empty; allowed: CPUs of "):
        RuntimeConfig(plant_cpus=())
    assert main(["run", "--max-steps", "2", "--plant-cpus", str(outside)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith(f"anytime-mcts: error: plant_cpus is {outside}; allowed: CPUs of ")
    with pytest.raises(SystemExit):
        main(["run", "--worker-cpus", "1-x"])
    assert "argument --worker-cpus: '1-x'; allowed: CPUs such as 0 or 0,2-3" in (
        capsys.readouterr().err
    )
    with pytest.raises(ConfigError, match=r"^plant_nice is -21; allowed: an integer from -20"):
        RuntimeConfig(plant_nice=-21)


def test_a_priority_the_process_has_no_right_to_is_refused_in_one_line():
    # An unprivileged process (root drops to nobody first): both requests are refused, with
    # what is allowed, and the process is left as it was.
    code = textwrap.dedent(
        """
        import os
        from anytime_mcts import ConfigError
        from anytime_mcts.runtime._sched import PlantPlacement
        if os.geteuid() == 0:
            os.setgid(65534)
            os.setuid(65534)
        nice = os.getpriority(os.PRIO_PROCESS, 0)
        for kw in ({"nice": -5, "realtime": False}, {"nice": None, "realtime": True}):
            try:
                PlantPlacement.apply(None, **kw)
                print("allowed")
            except ConfigError as err:
                print(err)
        print(os.getpriority(os.PRIO_PROCESS, 0) == nice, os.sched_getscheduler(0) == 0)
        from anytime_mcts.runtime._sched import check_nice_right
        try:
            check_nice_right(nice - 5, nice, "worker_nice")
            print("allowed")
        except ConfigError as err:
            print(err)
        """
    )
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=60
    ).stdout.splitlines()
    if out and out[0] == "allowed":
        pytest.skip("this process may raise priorities even unprivileged (CAP_SYS_NICE)")
    assert out[0].startswith("plant_nice -5 was refused: a niceness below the process's ")
    assert out[0].endswith("needs root or CAP_SYS_NICE; allowed here: 0 to 19")
    assert out[1].startswith("realtime was refused: SCHED_FIFO at priority 10 needs root")
    assert out[2] == "True True"
    assert out[3].startswith("worker_nice -5 was refused: a niceness below the caller's 0 ")
    assert out[3].endswith("allowed without them: 0 to 19")


@pytest.mark.slow
def test_the_workers_run_at_the_niceness_they_are_given_and_a_bad_one_is_one_line():
    # A normal user may make the searches nicer than the plant loop (every core busy).
    plant = plants.make("Pendulum-v1")
    spec = planner_spec(SSPConfig(**plant.planning, max_tree_bytes=1 << 20))
    nice = os.getpriority(os.PRIO_PROCESS, 0)
    cfg = RuntimeConfig(clock="sim", sims_per_step=5, max_steps=3, planners=2, worker_nice=nice + 5)
    with Runtime(plant, spec, cfg) as rt:
        links = rt.controller.supervisor.links
        niceness = [psutil.Process(link.workers.active.process.pid).nice() for link in links]
        (ep,) = rt.run(1, 0)
    assert niceness == [nice + 5, nice + 5] and ep.steps == 3
    assert os.getpriority(os.PRIO_PROCESS, 0) == nice  # the plant's own is the caller's
    with pytest.raises(ConfigError, match=r"^worker_nice is 20; allowed: an integer from -20"):
        RuntimeConfig(worker_nice=20)
