"""The ``anytime-mcts`` subcommands: what each does with its parsed arguments (the
parser is :mod:`.cli`'s)."""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import json
import math
import signal
import statistics
import sys
from typing import IO, Any

from .._config import SSPConfig
from .._errors import ConfigError
from .._plant import Plant
from .._ps import PSConfig
from ..runtime import (
    EpisodeResult,
    Interrupted,
    Runtime,
    RuntimeConfig,
    Telemetry,
    auto_planners,
    drift_of,
    estimator_for,
    planner_spec,
    preempt_of,
    run_episode_inline,
)
from .compose import make_plant, planner_config, preempt_threshold, ssp_config
from .page import page_controls, serve_run, watched
from .stats import ci95


def run_config(
    args: argparse.Namespace, plant: Plant
) -> tuple[SSPConfig | PSConfig, RuntimeConfig]:
    """What ``run`` plans with: the planner fitted to ``plant`` and the runtime's settings.
    With no planner or runtime flags they are ``planner_config(plant)`` and
    ``RuntimeConfig()``, what :class:`~anytime_mcts.runtime.Runtime` takes by default."""
    cfg = planner_config(plant, args.planner, args)
    rcfg = RuntimeConfig(
        clock=args.clock,
        sims_per_step=args.sims_per_step,
        loop=args.loop,
        scale=args.scale,
        period=1.0 / args.hz if args.hz else None,
        max_steps=args.max_steps,
        tolerance=args.tolerance,
        preempt=preempt_threshold(plant, args.preempt),
        first_wait=args.first_wait,
        margin=args.margin,
        adapt=args.adapt,
        **placement(args),
    )
    return cfg, rcfg


def cmd_run(args: argparse.Namespace) -> int:
    plant = make_plant(args.plant, args.plant_opt)
    cfg, rcfg = run_config(args, plant)
    if args.mode == "inline" and args.clock != "sim":
        raise ConfigError("--mode inline runs the simulated clock only; add --clock sim")
    if args.mode == "inline" and args.telemetry:
        raise ConfigError("--telemetry is written by the async runtime; use --mode async")
    if args.mode == "inline" and args.view != "none":
        raise ConfigError("--view web shows the async runtime's telemetry; use --mode async")

    nominal = getattr(plant.model_spec.build(), "parameter_values", {})

    def report(k: int, ep: EpisodeResult) -> None:
        if not args.json:
            print(
                f"episode {k + 1}/{args.episodes} seed={ep.seed} return={ep.total_return:.2f} "
                f"steps={ep.steps} decisions={ep.decisions} misses={ep.misses} "
                f"{'' if ep.offers is None else f'offers={ep.offers} '}"
                f"corrections={ep.corrections} preemptions={ep.preemptions} "
                f"restarts={ep.restarts}{_learned_text(ep, nominal)}",
                flush=True,
            )

    from .bench import load

    episodes: list[EpisodeResult] = []
    with load(args.load):  # a busy machine, if asked for, in either mode
        if args.mode == "inline":
            model = plant.model_spec.build()
            estimator = estimator_for(plant, model, args.adapt)  # one for the run: it learns
            for k in range(args.episodes):
                ep = run_episode_inline(
                    plant, model, planner_spec(cfg).build, sims_per_step=args.sims_per_step,
                    seed=args.seed + k, max_steps=args.max_steps, tolerance=args.tolerance,
                    drift=drift_of(plant, preempt_of(plant, rcfg.preempt)), estimator=estimator,
                    planners=auto_planners() if args.planners == "auto" else args.planners,
                    first_wait=args.first_wait,
                )  # fmt: skip
                episodes.append(ep)
                report(k, ep)
        else:
            with contextlib.ExitStack() as stack:
                stream = None
                if args.telemetry:
                    stream = stack.enter_context(_open_telemetry(args.telemetry))
                telemetry, on_step = Telemetry(stream), None
                if args.view != "none":
                    page = stack.enter_context(
                        serve_run(args, plant, args.plant, steer=args.view == "web")
                    )
                    telemetry.listeners.append(page.publish)
                    on_step = page_controls(page, plant, telemetry)
                if telemetry.active:
                    telemetry.event("run", plant=args.plant, period=plant.control_period)
                runtime: Runtime | None = None
                stopped: dict[str, Any] = {}
                try:
                    runtime = stack.enter_context(
                        Runtime(plant, planner_spec(cfg), rcfg, telemetry, on_step)
                    )
                    for k in range(args.episodes):
                        (ep,) = runtime.run(1, args.seed + k)
                        episodes.append(ep)
                        report(k, ep)
                except Interrupted as err:
                    during = "start-up" if runtime is None else f"episode {len(episodes) + 1}"
                    stopped = {"stopped_by": signal.Signals(err.signum).name, "stopped_in": during}
                    raise
                finally:  # a stopped run too: what it finished, and where it stopped
                    telemetry.summary(episodes=len(episodes), **_summary(episodes), **stopped)
    plant.close()
    out = {
        "plant": args.plant,
        "planner": args.planner,
        "clock": args.clock,
        "mode": args.mode,
        "sims_per_step": args.sims_per_step,
        "config": _config_json(cfg),
        "episodes": [e.to_json() for e in episodes],
        **_summary(episodes),
    }
    if args.json:
        print(json.dumps(out))
    else:
        print(f"mean return {out['mean_return']:.2f} ± {out['ci95']:.2f} (95% CI)")
    return 0


def _learned_text(ep: EpisodeResult, nominal: dict[str, float]) -> str:
    """`` m=1.300±0.001 (adopted 1)``: the parameters in use at the episode's end, when
    they are not the model's own (``nominal``)."""
    if not ep.parameters or all(nominal.get(k) == v for k, v in ep.parameters.items()):
        return ""
    std = ep.parameter_std or {}
    parts = [
        f"{k}={v:.4g}" + (f"±{std[k]:.2g}" if math.isfinite(std.get(k, math.inf)) else "")
        for k, v in ep.parameters.items()
    ]
    return f" {' '.join(parts)} (adopted {ep.adoptions})"


def _open_telemetry(path: str) -> IO[str]:
    """The telemetry file, opened for writing before any work starts, or a ConfigError."""
    try:
        return open(path, "w")
    except OSError as err:
        raise ConfigError(f"--telemetry {path!r}: {err.strerror or err}") from None


def _summary(episodes: list[EpisodeResult]) -> dict[str, Any]:
    returns = [e.total_return for e in episodes]
    return {
        "mean_return": statistics.fmean(returns) if returns else math.nan,
        "ci95": ci95(returns) if returns else math.nan,
        "misses": sum(e.misses for e in episodes),
        "corrections": sum(e.corrections for e in episodes),
        "preemptions": sum(e.preemptions for e in episodes),
        "restarts": max((e.restarts for e in episodes), default=0),
    }


def _config_json(cfg: SSPConfig | PSConfig) -> dict[str, Any]:
    return dataclasses.asdict(cfg)


def cmd_bench(args: argparse.Namespace) -> int:
    from .bench import bench_planner, bench_planners

    plant = make_plant(args.plant, args.plant_opt)
    cfg = ssp_config(plant, args.planner, args)
    n = auto_planners() if args.planners == "auto" else args.planners
    measure = {
        "seconds": args.seconds,
        "sims_per_decision": args.sims_per_decision,
        "driver": args.driver,
    }
    if n == 1:
        result = bench_planner(plant, cfg, **measure)
    else:
        result = bench_planners(args.plant, args.plant_opt, cfg, n, **measure)
    result.update(plant=args.plant, planner=args.planner, config=_config_json(cfg))
    plant.close()
    if args.json:
        print(json.dumps(result))
    else:
        for key, value in result.items():
            print(f"{key}: {value}")
    return 0


def cmd_bench_runtime(args: argparse.Namespace) -> int:
    from .bench import bench_runtime, load

    plant = make_plant(args.plant, args.plant_opt)
    cfg = ssp_config(plant, args.planner, args)
    if args.browser and args.view == "none":
        raise ConfigError("--browser opens the benchmark's page: add --view web")
    with contextlib.ExitStack() as stack:
        listeners: tuple[Any, ...] = ()
        page = None
        if args.view != "none":
            page = stack.enter_context(watched({"plant": args.plant}, args.browser))
            print(page.url, file=sys.stderr, flush=True)
            listeners = (page.publish,)
        stack.enter_context(load(args.load))
        result = bench_runtime(
            plant, cfg, hz=args.hz, seconds=args.seconds, sims_per_step=args.sims_per_step,
            sim_steps=args.sim_steps, loop=args.loop, adapt=args.adapt, listeners=listeners,
            **placement(args),
        )  # fmt: skip
        if page is not None:
            page.commands()  # the server's newest word on its connections
            result["page_connections"] = page.connections  # still open at the end
    result.update(plant=args.plant, planner=args.planner, load=args.load, view=args.view)
    plant.close()
    print(json.dumps(result) if args.json else "\n".join(f"{k}: {v}" for k, v in result.items()))
    return 0


def cmd_bench_controller(args: argparse.Namespace) -> int:
    from .bench import bench_controller, load

    plant = make_plant(args.plant, args.plant_opt)
    cfg = ssp_config(plant, args.planner, args)
    with load(args.load):
        result = bench_controller(
            plant, cfg, rates=tuple(args.hz), calls=args.calls, timing=args.timing,
            **placement(args),
        )  # fmt: skip
    result.update(plant=args.plant, planner=args.planner, load=args.load)
    plant.close()
    print(json.dumps(result) if args.json else "\n".join(f"{k}: {v}" for k, v in result.items()))
    return 0


def cmd_bench_quality(args: argparse.Namespace) -> int:
    from .bench import bench_quality

    rows = bench_quality(
        args.plants,
        args.compare,
        sims_per_step=args.sims_per_step,
        episodes=args.episodes,
        seed=args.seed,
        max_steps=args.max_steps,
    )
    if args.json:
        print(json.dumps({"rows": rows}))
    else:
        for r in rows:
            print(
                f"{r['plant']:26s} {r['planner']:8s} sims/step {r['sims_per_step']:4d}  "
                f"return {r['mean_return']:8.2f} ± {r['ci95']:6.2f}  "
                f"terminated {100 * r['terminated_rate']:5.1f}%  ({r['episodes']} episodes)"
            )
    return 0


def cmd_bench_soak(args: argparse.Namespace) -> int:
    from .bench import bench_soak, load

    plant = make_plant(args.plant, args.plant_opt)
    cfg = planner_config(plant, args.planner, args)
    with load(args.load):
        result = bench_soak(plant, cfg, minutes=args.minutes, hz=args.hz, adapt=args.adapt)
    result.update(plant=args.plant, planner=args.planner, load=args.load)
    plant.close()
    print(json.dumps(result) if args.json else "\n".join(f"{k}: {v}" for k, v in result.items()))
    return 0


def cmd_bench_robustness(args: argparse.Namespace) -> int:
    import pathlib
    import tempfile

    from .experiment import robustness_table, sweep

    with tempfile.TemporaryDirectory() as tmp:
        out = pathlib.Path(args.out or tmp)
        rows = sweep("robustness", args.preset, out, workers=args.workers, show_progress=False)
    table = robustness_table(rows)
    if args.json:
        print(json.dumps({"preset": args.preset, "rows": table}))
        return 0
    for t in table:
        ok = "" if "ok" not in t else ("  ssp ok" if t["ok"] else "  ssp NOT ok")
        print(
            f"{t['clock']:4s} {t['plant']:36s} {t['planner']:12s} "
            f"return {t['mean_return']:8.1f} ± {t['ci95']:6.1f}  decisions "
            f"{t['decisions']:6.1f}  misses {t['misses']:5.1f}  pre-emptions "
            f"{t['preemptions']:5.1f}  ({t['episodes']} episodes){ok}"
        )
    return 0


def cmd_experiment(args: argparse.Namespace) -> int:
    import pathlib

    from .experiment import sweep

    rows = sweep(
        args.experiment,
        args.preset,
        pathlib.Path(args.out),
        executor=args.executor,
        workers=args.workers,
        ray_address=args.ray_address,
        ray_runtime_env=args.ray_runtime_env,
        show_progress=not args.quiet,
        clocks=("sim", "real") if args.clock == "both" else (args.clock,),
        planners=auto_planners() if args.planners == "auto" else args.planners,
    )
    print(
        f"{len(rows)} cells in {args.out}/{args.experiment}.csv; summary in "
        f"{args.out}/{args.experiment}_summary.md"
    )
    return 0


def cmd_demo(args: argparse.Namespace) -> int:
    from .demo import run_demo

    return run_demo(args)


COMPILED_PLANTS = ("Pendulum-v1", "MountainCarContinuous-v0")


def cmd_compile(args: argparse.Namespace) -> int:
    """Compile the search (SSP-MCTS) and the rollouts (Predictive Sampling) of the compiled
    models into the disk cache, once per machine; a second call loads them."""
    import numpy as np

    from .._planner import SSPPlanner
    from .._ps import PSPlanner

    for plant_id in args.plants:
        plant = make_plant(plant_id, [])
        model = plant.model_spec.build()
        state = np.asarray(plant.reset(0), np.float64)
        planners: tuple[Any, ...] = (SSPPlanner(model, seed=0), PSPlanner(model, seed=0))
        for planner in planners:
            planner.reset(state)  # as a worker warms up: the kernels of a decision too
            planner.improve(1)
            planner.advance(planner.decide())
        estimator = estimator_for(plant, model, "auto")
        if estimator is not None:  # and the estimator's predictions
            estimator.warm(state)
        plant.close()
    print(f"the search for {', '.join(args.plants)} is in the cache")
    return 0


def placement(args: argparse.Namespace) -> dict[str, Any]:
    return {
        "plant_cpus": args.plant_cpus,
        "worker_cpus": args.worker_cpus,
        "plant_nice": args.plant_nice,
        "worker_nice": args.worker_nice,
        "realtime": args.realtime,
        "publish": args.publish,
        "planners": args.planners,
    }
