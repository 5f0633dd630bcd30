"""Workers and the runtime's processes: failures, restarts, signals, a killed parent, a
full disk, with nothing left behind."""

from __future__ import annotations

import gc
import json
import os
import pathlib
import signal
import time
from typing import Any

import pytest
from contracts import cli, shm_names

import plants
from anytime_mcts.app.compose import planner_config
from anytime_mcts.runtime import (
    PlannerSpec,
    Runtime,
    RuntimeConfig,
    WorkerLost,
    planner_spec,
)


@pytest.mark.slow
def test_a_worker_exception_is_survived(tmp_path):
    plant = plants.make("Pendulum-v1")
    cfg = planner_config(plant, "ssp")
    fields = {k: getattr(cfg, k) for k in cfg.__dataclass_fields__}
    spec = PlannerSpec(
        "faulty:crashing", {"after": 40, "marker": str(tmp_path / "crashed"), **fields}
    )
    path = tmp_path / "telemetry.jsonl"
    with open(path, "w") as stream:
        rcfg = RuntimeConfig(clock="sim", sims_per_step=10, max_steps=60)
        with (
            pytest.warns(RuntimeWarning, match="planner crashed on purpose; replaced .1 of"),
            Runtime(plant, spec, rcfg, stream) as rt,
        ):
            (ep,) = rt.run(1, seed=0)
    assert ep.steps == 60 and ep.restarts == 1
    events = [json.loads(line) for line in path.read_text().splitlines() if '"event"' in line]
    assert [e["event"] for e in events] == ["worker_lost", "worker_started"]
    assert events[0]["exitcode"] == 1
    assert events[0]["error"] == "RuntimeError: planner crashed on purpose"


# Real clock: one restart, so that the failing replacement is the warm spare (a worker
# started on demand compiles for seconds while the plant goes on with misses).
@pytest.mark.slow
@pytest.mark.parametrize(("clock", "cap"), [("sim", 2), ("real", 1)])
def test_a_crash_looping_model_fails_the_run_with_its_error(clock, cap):
    plant = plants.make("Pendulum-v1")
    cfg = planner_config(plant, "ssp").replace(depth=10)
    fields = {k: getattr(cfg, k) for k in cfg.__dataclass_fields__}
    spec = PlannerSpec("faulty:always_crashing", {"after": 5, **fields})
    rcfg = RuntimeConfig(clock=clock, sims_per_step=10, max_restarts=cap)
    before = shm_names()
    with (
        pytest.warns(RuntimeWarning, match="the model diverged on purpose"),
        pytest.raises(WorkerLost, match=rf"failed {cap + 1} times in one episode \(max_restarts "
                      rf"{cap}\); last: FloatingPointError: the model diverged on purpose") as err,
        Runtime(plant, spec, rcfg) as rt,
    ):  # fmt: skip
        sup = rt.controller.supervisor
        procs = [w.process for w in (sup.active, sup.spare) if w is not None]
        rt.run(1, seed=0)
    assert 'raise FloatingPointError("the model diverged on purpose")' in err.value.worker_traceback
    assert not any(p.is_alive() for p in procs)
    del rt, err, sup  # the semaphores go with the runtime's objects
    gc.collect()
    assert shm_names() <= before


@pytest.mark.slow
def test_a_plant_exception_stops_the_run_cleanly():
    from faulty import FailingPlant

    plant = FailingPlant(plants.make("Pendulum-v1"), fail_at=7)
    cfg = planner_config(plant.inner, "ssp")
    rcfg = RuntimeConfig(clock="sim", sims_per_step=10, standby=False)
    with (
        pytest.raises(ValueError, match="the plant broke on purpose"),
        Runtime(plant, planner_spec(cfg), rcfg) as rt,
    ):
        name = rt.controller.supervisor.links[0].channel.name.lstrip("/")
        worker = rt.controller.supervisor.active.process
        rt.run(1, seed=0)
    assert name not in shm_names()
    assert not worker.is_alive()


@pytest.mark.slow
def test_the_spare_is_ready_before_the_first_episode():
    """A spare that still compiles while the first real-clock episode runs takes the
    worker's core: the runtime starts both workers together and waits for both."""
    plant = plants.make("Pendulum-v1")
    rcfg = RuntimeConfig(clock="real", max_steps=5, standby=True)
    with Runtime(plant, planner_spec(planner_config(plant, "ssp")), rcfg) as rt:
        active, spare = rt.controller.supervisor.active, rt.controller.supervisor.spare
        assert active is not None and spare is not None
        assert active.ready.is_set() and spare.ready.is_set()
        assert active.process.is_alive() and spare.process.is_alive()


def _children(pid: int) -> list[int]:
    out = []
    for task in pathlib.Path(f"/proc/{pid}/task").iterdir():
        out += [int(c) for c in (task / "children").read_text().split()]
    return out


def _wait_for_lines(path: pathlib.Path, n: int, timeout: float = 120.0) -> None:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if path.exists() and len(path.read_text().splitlines()) >= n:
            return
        time.sleep(0.05)
    raise AssertionError(f"{path} never reached {n} lines")


@pytest.mark.slow
def test_sigkill_of_the_worker_is_survived_within_a_second(tmp_path):
    tel = tmp_path / "t.jsonl"
    before = shm_names()
    proc = cli("run", "--plant", "Pendulum-v1", "--clock", "real", "--max-steps", "120",
                "--telemetry", str(tel), "--json")  # fmt: skip
    _wait_for_lines(tel, 20)
    workers = _children(proc.pid)

    # The active worker is the one using a core.
    def cpu(pid):
        fields = pathlib.Path(f"/proc/{pid}/stat").read_text().split()
        return int(fields[13]) + int(fields[14])

    active = max((w for w in workers if pathlib.Path(f"/proc/{w}/stat").exists()), key=cpu)
    os.kill(active, signal.SIGKILL)
    out, err = proc.communicate(timeout=120)
    assert proc.returncode == 0, err
    result = json.loads(out)
    ep = result["episodes"][0]
    assert ep["steps"] == 120 and ep["restarts"] == 1
    rows = [json.loads(line) for line in tel.read_text().splitlines()]
    lost = next(r for r in rows if r.get("event") == "worker_lost")
    started = next(r for r in rows if r.get("event") == "worker_started")
    assert started["time"] - lost["time"] < 1.0
    assert shm_names() <= before


def _status(p: Any) -> str | None:
    import psutil

    try:
        return str(p.status())
    except psutil.NoSuchProcess:
        return None


@pytest.mark.slow
@pytest.mark.parametrize("clock", ["real", "sim"])
def test_sigkill_of_the_parent_leaves_no_worker_and_no_shared_memory(tmp_path, clock):
    import psutil

    tel = tmp_path / "t.jsonl"
    before = shm_names()
    proc = cli("run", "--plant", "Pendulum-v1", "--clock", clock, "--episodes", "50",
                "--sims-per-step", "3000", "--telemetry", str(tel))  # fmt: skip
    _wait_for_lines(tel, 10)
    children = psutil.Process(proc.pid).children(recursive=True)
    workers = [c for c in children if "spawn_main" in " ".join(c.cmdline())]
    assert len(workers) >= 2  # the active worker and the spare
    proc.kill()
    t0 = time.monotonic()
    _, alive = psutil.wait_procs(workers, timeout=1.0)
    # Orphans are reparented; a reaper that is slow to collect them leaves zombies, which
    # have exited all the same.
    running = [p for p in alive if _status(p) not in (psutil.STATUS_ZOMBIE, None)]
    assert not running, f"{len(running)} workers still running {time.monotonic() - t0:.1f} s later"
    proc.communicate(timeout=10)
    # The resource tracker (the last child) removes the segment and semaphores once the
    # workers are gone.
    psutil.wait_procs(children, timeout=5.0)
    end = time.monotonic() + 5.0
    while not shm_names() <= before and time.monotonic() < end:
        time.sleep(0.05)
    assert shm_names() <= before


@pytest.mark.slow
@pytest.mark.parametrize(
    ("sig", "clock"),
    [
        (signal.SIGTERM, "real"),
        (signal.SIGINT, "real"),
        (signal.SIGHUP, "real"),
        (signal.SIGTERM, "sim"),
    ],
)
def test_a_signal_stops_the_run_within_a_second_and_releases_everything(tmp_path, sig, clock):
    tel = tmp_path / "t.jsonl"
    before = shm_names()
    proc = cli("run", "--plant", "Pendulum-v1", "--clock", clock, "--episodes", "50",
                "--sims-per-step", "3000", "--telemetry", str(tel))  # fmt: skip
    _wait_for_lines(tel, 10)
    t0 = time.monotonic()
    proc.send_signal(sig)
    proc.communicate(timeout=30)
    elapsed = time.monotonic() - t0
    assert elapsed < 1.0, elapsed
    assert proc.returncode == 128 + sig
    assert shm_names() <= before
    lines = tel.read_text().splitlines()
    assert json.loads(lines[-2]) == {"event": "stopped", "signal": signal.Signals(sig).name}
    summary = json.loads(lines[-1])["summary"]  # written when stopped too
    assert summary["stopped_by"] == signal.Signals(sig).name
    assert summary["stopped_in"] == f"episode {summary['episodes'] + 1}"


@pytest.mark.slow
@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM, signal.SIGHUP])
def test_a_signal_while_starting_is_one_line_and_leaves_nothing(tmp_path, sig):
    import psutil

    before = shm_names()
    tel = tmp_path / "telemetry.jsonl"
    proc = cli(
        "run", "--plant", "Pendulum-v1", "--clock", "real", "--max-steps", "5",
        "--telemetry", str(tel),
    )  # fmt: skip
    # Wait for the workers to be spawned (they load the search before they are ready).
    end = time.monotonic() + 60
    while time.monotonic() < end and len(psutil.Process(proc.pid).children()) < 2:
        time.sleep(0.02)
    children = psutil.Process(proc.pid).children(recursive=True)
    proc.send_signal(sig)
    _, err = proc.communicate(timeout=30)
    assert proc.returncode == 128 + sig
    assert err.strip().splitlines() == [f"anytime-mcts: stopped by {signal.Signals(sig).name}"]
    _, alive = psutil.wait_procs(children, timeout=5.0)
    assert not [p for p in alive if _status(p) not in (psutil.STATUS_ZOMBIE, None)]
    assert shm_names() <= before
    # The telemetry ends with the summary: no episode, and where the run stopped.
    summary = json.loads(tel.read_text().splitlines()[-1])["summary"]
    assert summary["episodes"] == 0
    assert summary["stopped_by"] == signal.Signals(sig).name
    assert summary["stopped_in"] == "start-up"


@pytest.mark.slow
@pytest.mark.skipif(not pathlib.Path("/dev/full").exists(), reason="needs Linux's /dev/full")
def test_a_full_disk_under_the_telemetry_is_one_line_at_the_first_step_and_leaves_nothing():
    """/dev/full refuses every write with ENOSPC, as a full disk does."""
    import psutil

    before = shm_names()
    proc = cli(
        "run", "--plant", "Pendulum-v1", "--clock", "sim", "--sims-per-step", "10",
        "--max-steps", "150", "--episodes", "50", "--telemetry", "/dev/full",
    )  # fmt: skip
    end = time.monotonic() + 60
    while time.monotonic() < end and not psutil.Process(proc.pid).children():
        time.sleep(0.02)
    children = psutil.Process(proc.pid).children(recursive=True)
    out, err = proc.communicate(timeout=120)
    assert proc.returncode == 1
    assert err.strip().splitlines() == [
        "anytime-mcts: error: telemetry '/dev/full': No space left on device; the run stopped"
    ]
    assert "episode 1/50" not in out  # found at the first step, not after an episode
    _, alive = psutil.wait_procs(children, timeout=5.0)
    assert not [p for p in alive if _status(p) not in (psutil.STATUS_ZOMBIE, None)]
    assert shm_names() <= before
