"""The asynchronous runtime with real processes and real shared memory."""

from __future__ import annotations

import gc
import json
import math
import os
import pathlib
import re
import signal
import struct
import subprocess
import sys
import time
from typing import Any

import numpy as np
import pytest
from contracts import deadlines_met, shm_names

import plants
from anytime_mcts.app.compose import planner_config
from anytime_mcts.runtime import (
    PlannerSpec,
    Runtime,
    RuntimeConfig,
    WorkerLost,
    planner_spec,
    run_episode_inline,
)
from anytime_mcts.runtime._channel import Channel, _Slot
from anytime_mcts.runtime._deadlines import OFFER_AFTER

ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "scripts" / "examples"))  # random_shooting, for the workers too


@pytest.mark.parametrize("loop", ["uvloop", "asyncio"])
@pytest.mark.parametrize("options", [{}, {"actuator_noise": 0.2}], ids=["exact", "noisy"])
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


def _stalling_run(
    tmp_path, every: int, stall: float, episodes: int, margin=None, publish="anytime",
    params=None, **planner,
):  # fmt: skip
    """Real-clock Pendulum episodes (60 steps) of a planner that stops for ``stall``
    seconds in every ``every``-th slice (``planner``: more of ``faulty.stalling``'s
    arguments, or SSPConfig fields), on a plant with ``params`` (the model's, unfitted,
    when given): the episodes and the telemetry's lines."""
    plant = plants.make("Pendulum-v1", **({} if params is None else {"params": params}))
    cfg = planner_config(plant, "ssp")
    fields = {k: getattr(cfg, k) for k in cfg.__dataclass_fields__}
    kwargs = {**fields, "every": every, "stall": stall, **planner}
    spec = PlannerSpec("faulty:stalling", kwargs)
    path = tmp_path / "telemetry.jsonl"
    with open(path, "w") as stream:
        rcfg = RuntimeConfig(
            clock="real", max_steps=60, standby=False, margin=margin, publish=publish,
            adapt="auto" if params is None else "off",
        )  # fmt: skip
        with Runtime(plant, spec, rcfg, stream) as rt:
            result = rt.run(episodes, seed=0)
    return result, path.read_text().splitlines()


@pytest.mark.slow
def test_the_margin_is_learned_from_the_workers_stalls_and_no_decision_is_missed(tmp_path):
    """A worker that stops for 8 ms every few slices (as one that another process keeps
    from its core): a fixed margin of 10% of the period (5 ms at 20 Hz) is shorter than the
    stall; the learned one grows past it, within half a period, and decisions are in time
    (the margin is set for two late in a thousand; one in the 24 here is let pass, for a
    stall that another process on the machine lengthens past what was learned)."""
    (first, ep), lines = _stalling_run(tmp_path, 6, 0.008, episodes=2)
    # A fixed margin of 5 ms missed 2 and 1 here (RuntimeConfig(margin=0.005), one run).
    assert first.steps == ep.steps == 60 and first.misses + ep.misses <= 1, (first, ep)
    assert ep.margin_ms is not None and 1.25 * 8.0 <= ep.margin_ms <= 25.0, ep
    rows = [json.loads(line) for line in lines if '"lateness_ms"' in line]
    # Rows show the margin of the decision in force; an episode the largest it heard (its
    # last decision, meant for after its end, is in force at no row).
    assert 1.25 * 8.0 <= max(r["margin_ms"] for r in rows) <= max(first.margin_ms, ep.margin_ms)
    assert rows[0]["margin_ms"] == pytest.approx(5.0)  # the first decision: 10% of a period
    assert rows[-1]["episode"] == 2


@pytest.mark.slow
def test_telemetry_says_where_the_time_of_each_decision_and_miss_went(tmp_path):
    # A worker that stops for 30 ms (more than half a 50 ms period) every 20 slices, with a
    # fixed margin of 1 ms and no offers: it misses, and the telemetry shows why (a
    # decision meant for the missed step, taken a tick later).
    (ep,), lines = _stalling_run(tmp_path, 20, 0.03, episodes=1, margin=0.001, publish="final")
    events = [json.loads(x) for x in lines if '"event"' in x]
    decisions = [e for e in events if e["event"] == "decision"]
    misses = [e for e in events if e["event"] == "miss"]
    assert len(decisions) == ep.decisions - 1  # the first is waited for, before tick 0
    assert len(misses) == ep.misses >= 1
    assert all(d["read_ms"] >= 0 and d["woke_late_ms"] >= 0 for d in decisions)
    # Publication to read is the deadline to the read: the wake-up's lateness and more.
    assert all(d["late_ms"] + d["read_ms"] >= d["woke_late_ms"] for d in decisions)
    # The decisions meant for a missed step, taken a tick or more later: the worker's
    # (published after the deadline) or the channel's (stamped before it, seen after).
    taken_late = {d["meant_for"] for d in decisions if d["meant_for"] < d["step"]}
    assert any(m["step"] in taken_late for m in misses)
    assert all(m["margin_ms"] == pytest.approx(1.0) for m in misses)  # the margin in force


@pytest.mark.slow
def test_an_offer_stands_in_for_a_decision_that_comes_late(tmp_path):
    """Anytime publication: holds of 1-2 steps, and a worker that stops for 20 ms in the
    last slice before a deadline when it is shorter than 1.5 ms (three deadlines in four),
    with a fixed margin of 1 ms. Publishing only the decision, those decisions are late;
    with offers, the plant takes the best decision so far there, and misses nothing (one
    is let pass, for a busy machine)."""
    stalls = {
        "every": 1, "stall": 0.02, "near": 0.0015, "episodes": 1, "margin": 0.001,
        "tau_max": 2,
    }  # fmt: skip
    (final,), _ = _stalling_run(tmp_path, publish="final", **stalls)
    (anytime,), lines = _stalling_run(tmp_path, publish="anytime", **stalls)
    assert final.offers == 0 and final.misses >= 8, final
    assert anytime.misses <= 1 and anytime.offers >= 8, anytime
    events = [json.loads(x) for x in lines if '"event": "decision"' in x]
    taken = [e for e in events if e["offer"]]
    assert len(taken) == anytime.offers
    # An offer is published before its deadline (the decision it stands in for, after).
    assert all(e["meant_for"] == e["step"] and e["late_ms"] < 0 for e in taken), taken


@pytest.mark.slow
def test_offers_come_on_a_plant_that_corrects_every_step_of_an_expensive_model(tmp_path):
    """A plant 30% heavier than the model, so that every observation corrects (re-roots)
    the tree, and a model so expensive that a worker runs one simulation in 8 ms: fewer
    than the offers' minimum between two corrections, more over a three-step hold. The
    search a correction re-roots keeps its plan and still counts toward an offer: the
    worker offers in every hold, and a stall of 30 ms before each deadline (the decision
    late) costs no miss. (Counted from each correction, no offer came, as on Reacher with
    a heavier arm, and each such stall was a miss.)"""
    (ep,), lines = _stalling_run(
        tmp_path, 1, 0.03, episodes=1, margin=0.001, params={"m": 1.3}, near=0.0015,
        pace=0.008, tau_min=3, tau_max=3,
    )  # fmt: skip
    # Counted from each correction: 1 decision, 57 misses, no offer (one run).
    assert ep.offers >= 10 and ep.misses <= 1, ep  # one let pass, for a busy machine
    assert ep.steps == 60 and ep.corrections >= 50, ep  # a correction at (nearly) every step
    rows = [json.loads(x) for x in lines if '"lateness_ms"' in x]
    assert np.median([r["sims"] for r in rows]) < OFFER_AFTER, [r["sims"] for r in rows]


def test_the_learned_margin_grows_with_the_stalls_and_shrinks_back_when_they_stop():
    from anytime_mcts.runtime._deadlines import Budget, learned_margin

    class Clock:
        t = 0.0

        def now(self):
            return self.t

    clock = Clock()
    budget = Budget(clock)

    def checks(n, gap, stall_every=0, stall=0.0):
        for i in range(n):
            clock.t += stall if stall_every and i % stall_every == 0 else gap
            budget.exhausted(0)

    least, most = 0.005, 0.025
    checks(Budget.GAPS, 0.0005)  # a quiet machine: chunks of half a millisecond
    assert learned_margin(budget.gaps, least, most) == least
    checks(Budget.GAPS, 0.0005, stall_every=50, stall=0.012)  # 12 ms stalls, 1 in 50
    grown = learned_margin(budget.gaps, least, most)
    assert 0.012 < grown <= most
    checks(Budget.GAPS // 2, 0.0005)  # half the kept gaps quiet again: still stalls
    assert least < learned_margin(budget.gaps, least, most) <= grown
    checks(Budget.GAPS // 2, 0.0005)  # all of them: back to the least
    assert learned_margin(budget.gaps, least, most) == least


def test_the_learned_margin_makes_at_most_the_share_of_decisions_late_that_it_is_given():
    from anytime_mcts.runtime._deadlines import learned_margin

    quiet = np.full(2000, 0.0005)  # chunks of half a millisecond
    assert learned_margin(quiet, 0.002, 0.01) == 0.002  # the least
    busy = quiet.copy()
    busy[::100] = 0.005  # one scheduler slice in a hundred checks: 9% of the time
    # 20 stalls of 5 ms in 1.09 s: late past m with chance 20 (5 ms - m) / 1.09 s = 1%.
    m = 0.005 - 0.01 * 1.09 / 20
    assert learned_margin(busy, 0.002, 0.01, share=0.01) == pytest.approx(1.25 * m)
    late = np.maximum(busy - m, 0.0).sum() / busy.sum()
    assert late == pytest.approx(0.01)
    two_in_1000 = 0.005 - 0.002 * 1.09 / 20  # the default share
    assert learned_margin(busy, 0.002, 0.01) == pytest.approx(1.25 * two_in_1000)
    assert learned_margin(busy, 0.002, 0.004) == 0.004  # the most
    assert learned_margin(busy, 0.002, 0.002) == 0.002  # fixed
    # A stall longer than twice the most a margin may be (the host's 100 ms) is left out:
    # the margin stays where the other stalls put it, not at the most.
    host = busy.copy()
    host[50] = 0.1
    assert learned_margin(host, 0.002, 0.01) == pytest.approx(
        1.25 * (0.005 - 0.002 * host.sum() / 20)
    )
    assert learned_margin(quiet + (np.arange(2000) == 7) * 0.1, 0.002, 0.01) == 0.002
    assert learned_margin(np.full(3, 0.1), 0.002, 0.01) == 0.002  # only such stalls
    assert learned_margin(host, 0.002, 0.06) > 0.05  # a most that covers most of it
    assert learned_margin(np.zeros(0), 0.002, 0.01) == 0.002  # nothing measured yet
    assert learned_margin(np.zeros(5), 0.002, 0.01) == 0.002  # no time measured


def test_a_non_mcts_planner_runs_through_the_protocol():
    plant = plants.make("Pendulum-v1")
    spec = PlannerSpec("random_shooting:make", {"horizon": 20, "tau_max": 4})
    rcfg = RuntimeConfig(clock="sim", sims_per_step=5, max_steps=30, standby=False)
    with Runtime(plant, spec, rcfg) as rt:
        (ep,) = rt.run(1, seed=0)
    assert ep.steps == 30
    assert set(ep.tau_hist) <= {1, 2, 3, 4} and ep.decisions >= 30 // 4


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


def _cli(*args: str, **kw) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-m", "anytime_mcts.app.cli", *args],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, **kw,
    )  # fmt: skip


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
    proc = _cli("run", "--plant", "Pendulum-v1", "--clock", "real", "--max-steps", "120",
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
    proc = _cli("run", "--plant", "Pendulum-v1", "--clock", clock, "--episodes", "50",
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
    proc = _cli("run", "--plant", "Pendulum-v1", "--clock", clock, "--episodes", "50",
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
    proc = _cli(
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
    proc = _cli(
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


@pytest.mark.slow
def test_seqlock_readers_never_see_a_torn_message():
    import multiprocessing

    ch = Channel.create(64)
    ctx = multiprocessing.get_context("spawn")
    stop = ctx.Event()
    writer = ctx.Process(target=_hammer, args=(ch.name, stop))
    writer.start()
    try:
        start = time.monotonic() + 60.0  # the writer's process starts first
        while ch.read_reply()[0] == 0 and time.monotonic() < start:
            time.sleep(0.001)
        seen = set()
        deadline = time.monotonic() + 1.0
        while time.monotonic() < deadline:
            _, r = ch.read_reply()
            assert r.for_step == r.start_step == r.tau == r.sims == r.stall_ms, r
            assert r.action == float(r.tau) and r.corrections == r.preemptions == r.tau
            seen.add(r.tau)
        assert len(seen) > 100  # the writer really raced the reader
    finally:
        stop.set()
        writer.join(5)
        ch.close()


def _hammer(name: str, stop) -> None:
    from anytime_mcts.runtime._channel import Reply

    ch = Channel.attach(name, 64)
    i = 0
    while not stop.is_set():
        i += 1
        ch.send_reply(Reply(1, 1, i, 1, i, i, i, float(i), i, 0.0, i, i, float(i)))
    ch.close()


def test_vector_actions_cross_the_channel_between_processes():
    """A channel three actions wide, in real shared memory: a worker process reads the
    observation's applied action and answers with a decision whose action is a vector."""
    import multiprocessing

    from anytime_mcts.runtime._channel import Observation

    ch = Channel.create(64, action_dim=3)
    ctx = multiprocessing.get_context("spawn")
    worker = ctx.Process(target=_echo_vector, args=(ch.name,))
    worker.start()
    try:
        applied = np.array([0.25, -1.5, 3.0])
        ch.send_observation(Observation(7, 4, applied, False, 2, 6, 0.5, np.arange(3.0)))
        deadline = time.monotonic() + 60.0
        while ch.read_reply()[1].episode != 7 and time.monotonic() < deadline:
            time.sleep(0.001)
        r = ch.read_reply()[1]
        assert isinstance(r.action, np.ndarray) and r.action.tolist() == [0.5, -3.0, 6.0]
        assert (r.for_step, r.tau, r.sims, r.stall_ms) == (4, 2, 6, 0.5)
        ch.send_observation(Observation(7, 5, math.nan, True, 2, 6, 0.6, np.zeros(3)))
        o = ch.read_observation(7, 5)
        assert o is not None and np.isnan(o.applied_action).all() and o.applied_action.shape == (3,)
        worker.join(30)
        assert worker.exitcode == 0
    finally:
        if worker.is_alive():
            worker.kill()
        ch.close()


def _echo_vector(name: str) -> None:
    from anytime_mcts.runtime._channel import Reply

    ch = Channel.attach(name, 64, action_dim=3)
    deadline = time.monotonic() + 60.0
    while (o := ch.read_observation(7, 4)) is None and time.monotonic() < deadline:
        time.sleep(0.001)
    assert o is not None
    ch.send_reply(
        Reply(7, 1, o.step, 1, 1, o.step, o.edge_id, 2 * o.applied_action, o.edge_end, o.time,
              0, 0, o.time)
    )  # fmt: skip
    ch.close()


def test_states_too_large_for_the_channel_are_refused():
    ch = Channel.create(16)
    try:
        from anytime_mcts import ModelError
        from anytime_mcts.runtime._channel import Observation

        with pytest.raises(ModelError, match="a state of 24 bytes exceeds the channel's 16"):
            ch.send_observation(Observation(1, 0, 0.0, False, 0, 0, 0.0, np.zeros(3)))
    finally:
        ch.close()
    assert _Slot.footprint(struct.Struct("<q"), 0) == 64  # slots are cache-line aligned


def test_runtime_config_validation():
    from anytime_mcts import ConfigError

    with pytest.raises(ConfigError, match="clock is 'wall'; allowed: sim, real"):
        RuntimeConfig(clock="wall")
    with pytest.raises(ConfigError, match="miss_policy is 'skip'"):
        RuntimeConfig(miss_policy="skip")


@pytest.mark.slow
def test_the_demo_runs_without_a_terminal(tmp_path):
    proc = subprocess.run(
        [sys.executable, "-m", "anytime_mcts.app.cli", "demo", "--out", str(tmp_path)],
        capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    assert "return -" in proc.stdout.splitlines()[-1]
    from PIL import Image

    with Image.open(tmp_path / "pendulum.gif") as gif:
        assert gif.n_frames > 10
    lines = (tmp_path / "telemetry.jsonl").read_text().splitlines()
    assert sum('"lateness_ms"' in line for line in lines) == 200  # rows
    summary = json.loads(lines[-1])["summary"]
    assert deadlines_met(summary, plants.make("Pendulum-v1").control_period), summary
    # The documented push lands after step 120. The runtime cuts the edge in force at once,
    # or, when that edge ends with the push anyway, decides from the pushed state.
    assert "step 121  push at step 121: +4 rad/s" in proc.stdout
    cut = re.search(r"edge cut, re-decided at step 12[2-4]", proc.stdout)
    redecided = re.search(r"re-decided from the pushed state at step 12[2-4]", proc.stdout)
    assert cut or redecided, proc.stdout
    assert summary["corrections"] >= 1 and (summary["preemptions"] >= 1 or not cut)


@pytest.mark.slow
def test_real_clock_on_an_emulator_starts_no_simulation_it_cannot_finish():
    # A 300-frame simulation takes a good part of Pong's 83 ms period: the worker must stop
    # starting simulations one simulation's time before each deadline.
    plant = plants.make("ALE/Pong-v5", sticky=0.0)
    cfg = planner_config(plant, "ssp")
    assert cfg.depth == 60
    rcfg = RuntimeConfig(clock="real", max_steps=40, standby=False)
    with Runtime(plant, planner_spec(cfg), rcfg) as rt:
        (ep,) = rt.run(1, seed=0)
    assert ep.steps == 40 and ep.corrections == 0
    # A simulation started too late shows as a miss after a stall of at most one
    # simulation, well under a period.
    assert deadlines_met(ep, rt.controller.period), ep


def test_a_writer_that_died_mid_write_leaves_no_torn_message_and_no_hang():
    from anytime_mcts.runtime._channel import Reply

    ch = Channel.create(64)
    try:
        ch.send_reply(Reply(1, 1, 5, 1, 7, 5, 3, 0.5, 10, 0.0, 0, 0, 0.0))
        ch.reply._seq[0] += np.uint64(1)  # a writer killed between its two sequence writes
        t0 = time.monotonic()
        seq, r = ch.read_reply()
        assert time.monotonic() - t0 < 1.0
        assert seq == 0 and r.episode == 0  # no message, rather than a hang or a torn one
        ch.send_reply(Reply(1, 2, 6, 1, 8, 6, 2, 0.25, 11, 0.0, 0, 0, 0.0))  # a replacement writes
        seq, r = ch.read_reply()
        assert seq % 2 == 0 and r.worker == 2 and r.for_step == 6
        # The plant resets the slot of a worker it found dead: the odd word is gone at once.
        ch.reply._seq[0] += np.uint64(1)
        ch.clear_reply()
        assert ch.reply.seq % 2 == 0
        seq, r = ch.read_reply()
        assert seq == ch.reply.seq and r.episode == 0 and r.worker == 0
    finally:
        ch.close()


def test_a_reader_that_fell_behind_the_ring_catches_up():
    from anytime_mcts.runtime._channel import Observation

    ch = Channel.create(64)
    try:
        for step in range(ch.RING + 10):
            ch.send_observation(Observation(1, step, 0.0, False, 0, 0, 0.0, np.full(2, step)))
        assert ch.read_observation(1, ch.RING + 20) is None  # not written yet
        obs = ch.read_observation(1, 3)  # overwritten long ago
        assert obs is not None and obs.step == ch.RING + 9
        assert obs.state.tolist() == [ch.RING + 9] * 2
    finally:
        ch.close()


@pytest.mark.slow
def test_the_mujoco_demo_plans_in_real_time_and_renders_a_gif(tmp_path):
    proc = subprocess.run(
        [sys.executable, "-m", "anytime_mcts.app.cli", "demo", "--plant", "InvertedPendulum-v5",
         "--max-steps", "60", "--out", str(tmp_path)],
        capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.splitlines()[-1] == "return 60.00 over 60 steps"  # +1 a step, upright
    from PIL import Image

    with Image.open(tmp_path / "InvertedPendulum-v5.gif") as gif:  # Mesa's EGL renders here
        assert gif.n_frames == 60 and gif.size == (240, 180)
    summary = json.loads((tmp_path / "telemetry.jsonl").read_text().splitlines()[-1])["summary"]
    assert deadlines_met(summary, plants.make("InvertedPendulum-v5").control_period), summary
    bad = subprocess.run(
        [sys.executable, "-m", "anytime_mcts.app.cli", "demo", "--plant", "CartPole-v1"],
        capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert bad.returncode == 2 and bad.stderr.strip() == (
        "anytime-mcts: error: demo --plant is 'CartPole-v1'; allowed: Pendulum-v1 or a MuJoCo id "
        "(InvertedPendulum-v5, InvertedDoublePendulum-v5, Reacher-v5, HalfCheetah-v5, ...)"
    )
