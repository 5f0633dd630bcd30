"""Benchmarks of the planner; they print figures, they do not assert."""

from __future__ import annotations

import contextlib
import functools
import os
import statistics
import subprocess
import sys
import time
from collections.abc import Iterator
from typing import Any, Literal, cast

from clocks import RealClock

from .._config import SSPConfig
from .._model import CompiledModel, Model, RawFrames
from .._planner import SSPPlanner
from .._plant import FrameSkipping, Plant, WithPythonModel
from ..runtime import handoff_floor, planner_spec, run_episode_inline
from .compose import planner_config
from .stats import ci95


def bench_planner(
    plant: Plant,
    config: SSPConfig,
    *,
    seconds: float,
    sims_per_decision: int | None = None,
    seed: int = 0,
    driver: str = "compiled",
) -> dict[str, Any]:
    """Simulations and model steps per second of one planner on one core.

    The planner searches from the plant's start state, deciding and advancing every
    ``sims_per_decision`` simulations (as in an episode; default 2000, 20 for Atari), for
    ``seconds`` of wall time. ``warmup_s`` is the first call (compilation when the model is
    compiled). ``driver`` "python" plans with the plant's plain-Python model where it has
    one, else with its model's Python ``step`` alone.

    For emulated plants (a model with ``raw_frames``), every planner segment is followed by
    a segment of bare ``ale.act`` frames of the same length, and ``frames_ratio`` is the
    median ratio of the planner's frame rate to the bare rate over those pairs.
    """
    frame_skip = plant.frame_skip if isinstance(plant, FrameSkipping) else 1
    if sims_per_decision is None:
        sims_per_decision = 20 if frame_skip > 1 else 2000
    clock = RealClock()
    model: Model = plant.model_spec.build()
    if driver == "python":
        spec = plant.python_model_spec if isinstance(plant, WithPythonModel) else None
        model = spec.build() if spec is not None else _PythonOnly(model)
    planner = SSPPlanner(model, config, seed=seed)
    planner.reset(plant.reset(seed))
    t0 = clock.now()
    planner.improve(1)
    warmup = clock.now() - t0
    raw_frames = model.raw_frames if isinstance(model, RawFrames) else None
    # A model coarser than the plant runs fewer physics steps a base step: its own count.
    frame_skip = int(getattr(model, "frame_skip", frame_skip))
    rates, step_rates, raw_rates, ratios = [], [], [], []
    sims_total, steps_total, busy = 0, 0, 0.0
    start = clock.now()
    while busy < seconds:
        s0, t0 = planner.model_steps, clock.now()
        n = planner.improve(sims_per_decision)
        dt = clock.now() - t0
        steps = planner.model_steps - s0
        busy += dt
        rates.append(n / dt)
        step_rates.append(steps / dt)
        sims_total += n
        steps_total += steps
        if raw_frames is not None:
            t0 = clock.now()
            raw_frames(steps * frame_skip, seed=len(rates))
            raw_rates.append(steps * frame_skip / (clock.now() - t0))
            ratios.append(step_rates[-1] * frame_skip / raw_rates[-1])
        planner.advance(planner.decide())
        if planner.root_terminal:  # the episode would end here: start over
            planner.reset(plant.reset(seed))
    out: dict[str, Any] = {
        "sims_per_s": statistics.median(rates),
        "model_steps_per_s": statistics.median(step_rates),
        "sims_per_s_mean": sims_total / busy,
        "segments": len(rates),
        "simulations": sims_total,
        "model_steps": steps_total,
        "seconds": clock.now() - start,
        "warmup_s": warmup,
        "sims_per_decision": sims_per_decision,
        "driver": "compiled" if isinstance(model, CompiledModel) else "python",
    }
    if raw_frames is not None:
        out["frames_per_s"] = statistics.median(step_rates) * frame_skip
        out["raw_frames_per_s"] = statistics.median(raw_rates)
        out["frames_ratio"] = statistics.median(ratios)
    return out


def bench_planners(
    env_id: str,
    options: list[str] | None,
    config: SSPConfig,
    planners: int,
    **kwargs: Any,
) -> dict[str, Any]:
    """:func:`bench_planner` in ``planners`` processes at once (each its own seed, as the
    runtime's planning workers), after one alone: what N searches on this machine's cores
    do together. ``sims_per_s`` is their sum, ``scaling`` its ratio to the one alone's,
    and ``per_planner`` each one's rate; the other figures are the one alone's. For a
    model with bare frames (MuJoCo, ALE), ``raw_scaling`` is the same ratio of the bare
    physics or emulator, which each process runs between its segments: the most these cores
    give N processes of this work, whatever the planner does."""
    import multiprocessing

    ctx = multiprocessing.get_context("spawn")
    with ctx.Pool(planners) as pool:
        (alone,) = pool.map(_bench_one, [(env_id, options, config, 0, kwargs)])
        together = pool.map(
            _bench_one, [(env_id, options, config, i, kwargs) for i in range(planners)]
        )
    total = sum(r["sims_per_s"] for r in together)
    out = {
        **alone,
        "planners": planners,
        "sims_per_s": total,
        "alone_sims_per_s": alone["sims_per_s"],
        "scaling": total / alone["sims_per_s"],
        "per_planner": [r["sims_per_s"] for r in together],
    }
    if "raw_frames_per_s" in alone:
        out["per_planner_raw_frames_per_s"] = raw = [r["raw_frames_per_s"] for r in together]
        out["raw_scaling"] = sum(raw) / alone["raw_frames_per_s"]
    return out


def _bench_one(job: tuple[str, list[str] | None, SSPConfig, int, dict[str, Any]]) -> dict[str, Any]:
    from .compose import make_plant

    env_id, options, config, seed, kwargs = job
    plant = make_plant(env_id, options)
    try:
        return bench_planner(plant, config, seed=seed, **kwargs)
    finally:
        plant.close()


def bench_quality(
    plant_ids: list[str],
    planners: list[str],
    *,
    sims_per_step: int,
    episodes: int,
    seed: int = 0,
    max_steps: int | None = None,
) -> list[dict[str, Any]]:
    """Mean return (95% CI) and goal rate of each planner on each plant, simulated clock."""
    import plants

    rows = []
    for env_id in plant_ids:
        plant = plants.make(env_id)
        model = plant.model_spec.build()
        for name in planners:
            cfg = planner_config(plant, name)
            results = [
                run_episode_inline(
                    plant,
                    model,
                    planner_spec(cfg).build,
                    sims_per_step=sims_per_step,
                    seed=seed + k,
                    max_steps=max_steps,
                )
                for k in range(episodes)
            ]
            returns = [r.total_return for r in results]
            rows.append(
                {
                    "plant": env_id,
                    "planner": name,
                    "sims_per_step": sims_per_step,
                    "episodes": episodes,
                    "mean_return": statistics.fmean(returns),
                    "ci95": ci95(returns),
                    "terminated_rate": statistics.fmean(r.terminated for r in results),
                    "mean_steps": statistics.fmean(r.steps for r in results),
                }
            )
        plant.close()
    return rows


# A CPU-bound process that ends when its parent does (it checks every few milliseconds,
# against the pid it was given: one read at its start could already see the reaper), so
# that even a killed benchmark leaves none behind.
_BURNER = (
    "import os, sys\n"
    "parent = int(sys.argv[1])\n"
    "while os.getppid() == parent:\n"
    "    sum(range(20000))\n"
)


@contextlib.contextmanager
def load(n: int) -> Iterator[None]:
    """``n`` CPU-bound processes at nice 19 while inside (a machine that is not quiet),
    stopped and reaped when the block ends, however it ends."""
    import psutil

    procs: list[subprocess.Popen[bytes]] = []
    try:
        for _ in range(n):
            p = subprocess.Popen(
                [sys.executable, "-c", _BURNER, str(os.getpid())], stdin=subprocess.DEVNULL
            )
            procs.append(p)
            with contextlib.suppress(psutil.Error):  # it may be gone already
                psutil.Process(p.pid).nice(19)
        yield
    finally:
        for p in procs:
            p.kill()
        for p in procs:
            p.wait()


def bench_runtime(
    plant: Plant,
    config: SSPConfig,
    *,
    hz: float,
    seconds: float,
    sims_per_step: int = 100,
    sim_steps: int = 2000,
    loop: str = "uvloop",
    adapt: Any = "auto",
    listeners: tuple[Any, ...] = (),
    **placement: Any,
) -> dict[str, Any]:
    """Figures of the asynchronous runtime, all from one run (``adapt`` and ``placement``:
    RuntimeConfig's fields; ``listeners``: telemetry listeners both runs feed, a live
    page's).

    Real clock at ``hz`` for ``seconds``: tick lateness against the absolute deadlines and
    deadline misses, with the worker searching flat out. Simulated clock for at least
    ``sim_steps`` base steps at ``sims_per_step`` (episodes back to back): the handoff of
    every step's reply (worker publish to plant read), beside the same number of bare
    replies through the same channel (:func:`handoff_floor`: what this machine charges any
    handoff), and the runtime's throughput against the bare planner making the same calls in
    this process (the inline runs' time less their plant steps).
    """
    loop_name = cast(Literal["uvloop", "asyncio"], loop)
    real = _real_clock_figures(plant, config, hz, seconds, loop_name, adapt, placement, listeners)
    sim = _lockstep_figures(plant, config, sims_per_step, sim_steps, loop_name, listeners)
    return {"hz": hz, **real, **sim, "sims_per_step": sims_per_step, "loop": loop}


def _real_clock_figures(
    plant: Plant, config: SSPConfig, hz: float, seconds: float, loop: Any, adapt: Any,
    placement: dict[str, Any], listeners: tuple[Any, ...] = (),
) -> dict[str, Any]:  # fmt: skip
    """bench_runtime's real-clock run: tick lateness, misses, the worker's stalls."""
    import io
    import json

    import psutil

    from ..runtime import Runtime, RuntimeConfig, Telemetry

    stream = io.StringIO()
    steps = max(int(seconds * hz), 1)
    real = RuntimeConfig(
        clock="real", loop=loop, period=1.0 / hz, standby=False, adapt=adapt, **placement
    )
    steal = psutil.cpu_times()
    with Runtime(plant, planner_spec(config), real, Telemetry(stream, listeners)) as rt:
        done, misses, seed, stall = 0, 0, 0, 0.0
        while done < steps:
            (ep,) = rt.run(1, seed)
            done, misses, seed = done + ep.steps, misses + ep.misses, seed + 1
            stall = max(stall, ep.worst_stall_ms or 0.0)
    steal_ms = _steal_ms(steal)  # during the real-clock run
    rows = [json.loads(line) for line in stream.getvalue().splitlines()]
    lateness = sorted(r["lateness_ms"] for r in rows if "lateness_ms" in r)
    return {
        "ticks": len(lateness),
        "tick_lateness_p50_ms": _q(lateness, 0.50),
        "tick_lateness_p99_ms": _q(lateness, 0.99),
        "tick_lateness_max_ms": lateness[-1] if lateness else float("nan"),
        "deadline_misses": misses,
        **decision_timing(rows),
        "worker_stall_max_ms": stall,
        "worker_stall_period_fraction": stall / (1e3 / hz),
        "host_steal_ms": steal_ms,
    }


def _lockstep_figures(
    plant: Plant, config: SSPConfig, sims_per_step: int, sim_steps: int, loop: Any,
    listeners: tuple[Any, ...] = (),
) -> dict[str, Any]:  # fmt: skip
    """bench_runtime's simulated-clock run: the handoffs beside their floor, and the
    throughput against the bare planner's inline runs on the same seeds (which must return
    the same episodes)."""
    from ..runtime import Runtime, RuntimeConfig, Telemetry

    spec = planner_spec(config)
    sim = RuntimeConfig(
        clock="sim", sims_per_step=sims_per_step, loop=loop, standby=False,
        max_steps=sim_steps,
        adapt="off",  # compared with the bare planner's inline runs, which fit nothing
    )  # fmt: skip
    clock = RealClock()
    telemetry = Telemetry(None, listeners)
    with Runtime(plant, spec, sim, telemetry) as rt:
        rt.run(1, 0)  # warm the loop and the worker's caches
        rt.controller.supervisor.handoffs.clear()
        t0 = clock.now()
        episodes: list[Any] = []
        while sum(e.steps for e in episodes) < sim_steps:
            episodes += rt.run(1, 1 + len(episodes))
        runtime_s = clock.now() - t0
        handoffs = sorted(rt.controller.supervisor.handoffs)
    floor = handoff_floor(len(handoffs))  # the same number of bare replies, no search
    model = plant.model_spec.build()
    timed = _TimedPlant(plant, clock)
    inline = functools.partial(
        run_episode_inline, timed, model, spec.build, sims_per_step=sims_per_step,
        max_steps=sim_steps,
    )  # fmt: skip
    inline(seed=0)  # compiles this process's kernels
    timed.spent = 0.0
    t0 = clock.now()
    bare = [inline(seed=1 + i) for i in range(len(episodes))]
    bare_s = clock.now() - t0 - timed.spent
    same = [(e.total_return, e.steps) for e in bare] == [
        (e.total_return, e.steps) for e in episodes
    ]
    assert same, "the lockstep runs differ from the inline ones"
    sims = sum(e.steps + 1 for e in episodes) * sims_per_step
    return {
        **{f"handoff_{k}_us": 1e6 * _q(handoffs, q) for k, q in _QUANTILES},
        "handoff_max_us": 1e6 * handoffs[-1] if handoffs else float("nan"),
        "handoffs": len(handoffs),
        **{f"handoff_floor_{k}_us": 1e6 * _q(floor, q) for k, q in _QUANTILES},
        "runtime_sims_per_s": sims / runtime_s,
        "bare_sims_per_s": sims / bare_s,
        "throughput_ratio": bare_s / runtime_s,
        "sim_steps": sum(e.steps for e in episodes),
    }


def bench_controller(
    plant: Plant,
    config: SSPConfig,
    *,
    rates: tuple[float, ...] = (20.0, 60.0),
    calls: int = 2000,
    timing: bool = False,
    **placement: Any,
) -> dict[str, Any]:
    """How long :meth:`Controller.act` takes in a loop that owns the plant: at each rate in
    ``rates`` (Hz), ``calls`` calls on the real clock, each one base step after the last
    (the loop sleeps to its next step and steps the plant outside the timing). Returns per
    rate the call's p50, p99, p99.9 and longest time (µs); the same quantiles of the least
    any call must do, timed at each step right after the loop's sleep (``floor_*``: one
    read of the reply slot's sequence word, before the plant's state is read); the
    decisions and misses of the
    episodes the calls made, the workers' worst stall and the CPU time the host took from
    the machine meanwhile (a VM's steal); with ``timing``, also where each decision's and
    miss's time went (:func:`decision_timing`, from telemetry events that ``act`` writes,
    at a cost to its time) (``placement``: RuntimeConfig's fields)."""
    import io
    import json

    import psutil

    from ..runtime import Controller, RuntimeConfig

    out: dict[str, Any] = {"calls": calls}
    for hz in rates:
        rcfg = RuntimeConfig(clock="real", period=1.0 / hz, standby=False, **placement)
        times: list[float] = []
        floor: list[float] = []
        decisions = misses = episodes = 0
        stall = 0.0
        stream = io.StringIO() if timing else None
        steal = psutil.cpu_times()
        with Controller(plant, planner_spec(config), rcfg, stream) as ctl:
            slot = ctl.supervisor.links[0].channel.reply
            while len(times) < calls:
                state = plant.reset(episodes)
                action = ctl.reset(state, seed=episodes)
                t0, k = time.monotonic(), 0
                while len(times) < calls:
                    result = plant.step(action)
                    if result.terminated or result.truncated:
                        break
                    k += 1
                    time.sleep(max(0.0, t0 + k / hz - time.monotonic()))
                    started = time.perf_counter()
                    _ = slot.seq  # the floor: is there a new reply?
                    floor.append(time.perf_counter() - started)
                    state = plant.state()
                    started = time.perf_counter()
                    action = ctl.act(state)
                    times.append(time.perf_counter() - started)
                summary = ctl.summary()
                decisions += summary["decisions"]
                misses += summary["misses"]
                stall = max(stall, summary["worst_stall_ms"] or 0.0)
                episodes += 1
        times.sort()
        floor.sort()
        out[f"{hz:g}hz"] = row = {
            **{f"act_{k}_us": 1e6 * _q(times, q) for k, q in _QUANTILES},
            "act_max_us": 1e6 * times[-1],
            **{f"floor_{k}_us": 1e6 * _q(floor, q) for k, q in _QUANTILES},
            "episodes": episodes,
            "decisions": decisions,
            "misses": misses,
            "worst_stall_ms": stall,
            "host_steal_ms": _steal_ms(steal),
        }
        if stream is not None:
            row.update(decision_timing([json.loads(x) for x in stream.getvalue().splitlines()]))
    return out


def _steal_ms(since: Any) -> float:
    """CPU time (ms) the host took from this machine (a VM's steal) since ``since``
    (``psutil.cpu_times()``): a vCPU taken for 100 ms is a stall no margin covers."""
    import psutil

    now = getattr(psutil.cpu_times(), "steal", 0.0)
    return 1e3 * max(now - getattr(since, "steal", 0.0), 0.0)


def decision_timing(lines: list[dict[str, Any]]) -> dict[str, Any]:
    """Where the real clock's decisions spent their time, from the telemetry's decision
    and miss events: how long before its deadline a decision was published (p50, and the
    latest), how long it waited for the plant's read (p99), and each miss's cause: the
    worker's (a decision for the missed step came after its deadline), the channel's (one
    stamped before the deadline reached the plant after its read: a writer descheduled
    mid-publication), the plant's (it woke later than the margin and found nothing), or
    none (nothing was published for that step); and how many decisions were taken from an
    offer (anytime publication: the decision itself came late)."""
    decisions = [e for e in lines if e.get("event") == "decision"]
    misses = [e for e in lines if e.get("event") == "miss"]
    later = {(d["episode"], d["meant_for"]): d for d in decisions if d["meant_for"] < d["step"]}
    causes = {"worker": 0, "channel": 0, "plant": 0, "none": 0}
    for m in misses:
        d = later.get((m["episode"], m["step"]))
        if d is not None:  # published after the deadline, or stamped before it, seen after
            causes["worker" if d["late_ms"] > 0 else "channel"] += 1
        elif m["woke_late_ms"] > m["margin_ms"]:
            causes["plant"] += 1
        else:
            causes["none"] += 1
    offers = sum(bool(d.get("offer")) for d in decisions)
    early = sorted(-d["late_ms"] for d in decisions)
    read = sorted(d["read_ms"] for d in decisions)

    return {
        "published_before_deadline_p50_ms": _q(early, 0.5),
        "published_before_deadline_min_ms": early[0] if early else float("nan"),
        "read_after_publish_p99_ms": _q(read, 0.99),
        "miss_causes": causes,
        "offers_taken": offers,
    }


_QUANTILES = (("p50", 0.50), ("p99", 0.99), ("p999", 0.999))


def _q(xs: list[float], p: float) -> float:
    """The ``p`` quantile of the sorted ``xs`` (nan for none)."""
    return xs[min(int(p * len(xs)), len(xs) - 1)] if xs else float("nan")


class _TimedPlant:
    """A plant whose steps are timed, so that their cost can be taken out of a measurement."""

    def __init__(self, plant: Plant, clock: RealClock) -> None:
        self.plant, self.clock, self.spent = plant, clock, 0.0

    def __getattr__(self, name: str) -> Any:
        return getattr(self.plant, name)

    def step(self, action: Any) -> Any:
        t0 = self.clock.now()
        result = self.plant.step(action)
        self.spent += self.clock.now() - t0
        return result


class _PythonOnly:
    """A model seen through its Python ``step`` alone."""

    def __init__(self, model: Model) -> None:
        self.action_space = model.action_space
        self.step = model.step


def bench_soak(
    plant: Plant, config: Any, *, minutes: float, hz: float | None = None, adapt: Any = "auto"
) -> dict[str, Any]:
    """Real-clock episodes back to back for ``minutes`` with the worker planning flat out:
    memory of both processes after the first episode and at the end, tick lateness, misses,
    restarts and corrections over all episodes, and what is left open at the end (file
    descriptors of this process, the worker's, and /dev/shm entries of the run)."""
    import array
    import dataclasses
    import gc
    import pathlib

    import psutil

    from ..runtime import Runtime, RuntimeConfig, planner_spec

    def shm() -> set[str]:
        root = pathlib.Path("/dev/shm")
        return {p.name for p in root.iterdir()} if root.exists() else set()

    rcfg = RuntimeConfig(clock="real", period=1.0 / hz if hz else None, adapt=adapt)
    # The first runtime of a process opens pipes that live as long as the process
    # (multiprocessing's resource tracker, libuv's signal pipe): run one step before counting.
    warm = dataclasses.replace(rcfg, standby=False, max_steps=1)
    with Runtime(plant, planner_spec(config), warm) as first:
        first.run(1, 0)
    del first  # its worker's process handles go with it
    gc.collect()
    before_shm = shm()
    me = psutil.Process()
    fds_before = me.num_fds()
    # Only the lateness of each step is kept (8 bytes each): the 36,000 step records of a
    # 30-minute soak would grow this process by about 9 MB themselves.
    lateness = array.array("d")
    clock = RealClock()
    episodes: list[Any] = []
    end = clock.now() + 60.0 * minutes
    rss: dict[str, list[int]] = {"plant": [], "worker": []}

    def keep(row: Any, _: Any) -> None:
        lateness.append(row.lateness_ms)

    with Runtime(plant, planner_spec(config), rcfg, on_step=keep) as rt:
        while not episodes or clock.now() < end:
            episodes += rt.run(1, len(episodes))
            assert rt.controller.supervisor.active is not None
            worker = psutil.Process(rt.controller.supervisor.active.process.pid)
            rss["plant"].append(me.memory_info().rss)
            rss["worker"].append(worker.memory_info().rss)
        worker_fds = worker.num_fds()
        restarts = rt.controller.supervisor.restarts
    del rt, worker  # what the runtime still holds goes with it
    gc.collect()
    late = sorted(lateness)

    def growth(xs: list[int]) -> float:
        return (xs[-1] - xs[0]) / xs[0] if len(xs) > 1 else 0.0

    return {
        "minutes": minutes,
        "episodes": len(episodes),
        "steps": len(late),
        "tick_lateness_p99_ms": _q(late, 0.99),
        "tick_lateness_max_ms": late[-1],
        "misses": sum(e.misses for e in episodes),
        "worker_stall_max_ms": max(e.worst_stall_ms or 0.0 for e in episodes),
        "restarts": restarts,
        "corrections": sum(e.corrections for e in episodes),
        "rss_plant_mb": [round(rss["plant"][0] / 2**20, 1), round(rss["plant"][-1] / 2**20, 1)],
        "rss_worker_mb": [round(rss["worker"][0] / 2**20, 1), round(rss["worker"][-1] / 2**20, 1)],
        "rss_growth_after_first_episode": max(growth(rss["plant"]), growth(rss["worker"])),
        "fds_left": me.num_fds() - fds_before,
        "worker_fds": worker_fds,
        "shm_left": sorted(shm() - before_shm),
    }
