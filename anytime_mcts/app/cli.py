"""The ``anytime-mcts`` command: run episodes, benchmark the planner, show the demo."""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import json
import math
import signal
import statistics
import sys
import warnings
from typing import IO, Any

from .._config import SSPConfig
from .._errors import AnytimeMCTSError, ConfigError, TelemetryError
from .._plant import Plant
from .._ps import PSConfig
from ..runtime import (
    EpisodeResult,
    Interrupted,
    Runtime,
    RuntimeConfig,
    WorkerLost,
    auto_planners,
    drift_of,
    estimator_for,
    planner_spec,
    preempt_of,
    run_episode_inline,
    show_compiles,
    stop_on_signals,
)
from ..runtime._telemetry import Telemetry
from .compose import PLANNERS, make_plant, planner_config, preempt_threshold, ssp_config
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
                )  # fmt: skip
                episodes.append(ep)
                report(k, ep)
        else:
            with contextlib.ExitStack() as stack:
                stream = None
                if args.telemetry:
                    stream = stack.enter_context(_open_telemetry(args.telemetry))
                runtime: Runtime | None = None
                stopped: dict[str, Any] = {}
                try:
                    runtime = stack.enter_context(Runtime(plant, planner_spec(cfg), rcfg, stream))
                    for k in range(args.episodes):
                        (ep,) = runtime.run(1, args.seed + k)
                        episodes.append(ep)
                        report(k, ep)
                except Interrupted as err:
                    during = "start-up" if runtime is None else f"episode {len(episodes) + 1}"
                    stopped = {"stopped_by": signal.Signals(err.signum).name, "stopped_in": during}
                    raise
                finally:  # a stopped run too: what it finished, and where it stopped
                    telemetry = (
                        runtime.controller.telemetry if runtime is not None else Telemetry(stream)
                    )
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
    with load(args.load):
        result = bench_runtime(
            plant, cfg, hz=args.hz, seconds=args.seconds, sims_per_step=args.sims_per_step,
            sim_steps=args.sim_steps, loop=args.loop, adapt=args.adapt, **placement(args),
        )  # fmt: skip
    result.update(plant=args.plant, planner=args.planner, load=args.load)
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


class _HelpFormatter(argparse.ArgumentDefaultsHelpFormatter):
    """argparse's own ``(default: ...)`` after each option's help, except where the default
    is None or False: then the help says what leaving the option out means."""

    def _get_help_string(self, action: argparse.Action) -> str | None:
        if action.default is None or action.default is False or "default" in (action.help or ""):
            return action.help
        return super()._get_help_string(action)


class _Parser(argparse.ArgumentParser):
    """argparse with a one-line usage error (the value, what is allowed) and exit code 2,
    and every option's default in ``--help``."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        kwargs.setdefault("formatter_class", _HelpFormatter)
        super().__init__(*args, **kwargs)

    def error(self, message: str) -> Any:
        self.exit(2, f"{self.prog}: error: {message}\n")


def _number(kind: type, low: float, strict: bool) -> Any:
    """An argparse type: a ``kind`` (int or float) >= ``low`` (> ``low`` when ``strict``)."""
    allowed = f"{'an integer' if kind is int else 'a number'} {'>' if strict else '>='} {low:g}"

    def parse(text: str) -> Any:
        try:
            value = kind(text)
        except ValueError:
            value = None
        if value is None or not math.isfinite(value) or value < low or (strict and value == low):
            raise argparse.ArgumentTypeError(f"{text!r}; allowed: {allowed}")
        return value

    parse.__name__ = "value"  # argparse names the type in its message
    return parse


_COUNT = _number(int, 1, False)  # episodes, steps, simulations, workers
_SEED = _number(int, 0, False)
_RATE = _number(float, 0, True)  # hz, scale, seconds
_NONNEG = _number(float, 0, False)


def _adapt(text: str) -> Any:
    """--adapt: auto, off, or parameter names separated by commas."""
    if text in ("auto", "off"):
        return text
    names = tuple(n.strip() for n in text.split(","))
    if not all(names):
        raise argparse.ArgumentTypeError(f"{text!r}; allowed: auto, off, or NAME,NAME,...")
    return names


_adapt.__name__ = "value"


def _planners(text: str) -> Any:
    """--planners: auto, or an integer from 1 to MAX_PLANNERS."""
    from ..runtime._runtime_config import MAX_PLANNERS

    if text == "auto":
        return text
    try:
        value = int(text)
    except ValueError:
        value = 0
    if not 1 <= value <= MAX_PLANNERS:
        raise argparse.ArgumentTypeError(
            f"{text!r}; allowed: auto, or an integer from 1 to {MAX_PLANNERS}"
        )
    return value


_planners.__name__ = "value"


def _cpus(text: str) -> tuple[int, ...]:
    """--plant-cpus, --worker-cpus: CPU numbers and ranges, ``0`` or ``0,2-3``."""
    out: list[int] = []
    try:
        for part in text.split(","):
            lo, sep, hi = part.partition("-")
            out += range(int(lo), int(hi) + 1) if sep else [int(lo)]
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}; allowed: CPUs such as 0 or 0,2-3") from None
    if not out or min(out) < 0:
        raise argparse.ArgumentTypeError(f"{text!r}; allowed: CPUs such as 0 or 0,2-3")
    return tuple(sorted(set(out)))


_cpus.__name__ = "value"


def placement_options(p: argparse.ArgumentParser) -> None:
    """Where the plant and the workers run, the plant loop's priority (Linux), and how the
    worker publishes its decisions."""
    p.add_argument(
        "--plant-cpus",
        type=_cpus,
        metavar="CPUS",
        help="CPUs of the plant's process, e.g. 0 (default: as it is)",
    )
    p.add_argument(
        "--worker-cpus",
        type=_cpus,
        metavar="CPUS",
        help="CPUs of the planner workers, e.g. 1 or 1-3",
    )
    p.add_argument(
        "--plant-nice",
        type=int,
        metavar="N",
        help="niceness of the plant's process, -20..19 (below 0 needs the right)",
    )
    p.add_argument(
        "--worker-nice",
        type=int,
        metavar="N",
        help="niceness of the planning workers, -20..19 (default: the caller's; above it "
        "needs no right)",
    )
    p.add_argument(
        "--realtime",
        action="store_true",
        help="the plant loop under SCHED_FIFO (needs the right; workers keep theirs)",
    )
    planners_option(p)
    p.add_argument(
        "--publish",
        default="anytime",
        choices=["anytime", "final"],
        help="real clock: anytime: the worker also offers its best decision so far before "
        "each deadline, taken when the decision comes late; final: the decision only",
    )


def planners_option(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--planners",
        type=_planners,
        default=1,
        metavar="N|auto",
        help="planning workers searching from the same root, their candidates merged at "
        "each decision (auto: one per CPU less one; default 1)",
    )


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


ADAPT_HELP = (
    "fit the model's physical parameters to the plant as it runs: auto (the model's "
    "default set), off, or names such as m,g"
)


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(
        prog="anytime-mcts",
        description="Run episodes of a plant planned in real or simulated time, benchmark "
        "the planner, run the paper's experiments, show the demo.",
    )
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)

    def planner_options(p: argparse.ArgumentParser) -> None:
        p.add_argument("--plant", default="Pendulum-v1", help="gymnasium id of the plant")
        p.add_argument(
            "--planner", default="ssp", choices=PLANNERS,
            help="ssp: SSP-MCTS; pw, pw_hoot, uct: the paper's baselines (presets of the same "
            "search); ps: Predictive Sampling",
        )  # fmt: skip
        p.add_argument("--depth", type=_COUNT,
                       help="search horizon (base steps; default: the plant's)")  # fmt: skip
        p.add_argument("--tau-min", type=_COUNT,
                       help="shortest hold (base steps; default: the plant's)")  # fmt: skip
        p.add_argument("--tau-max", type=_COUNT,
                       help="longest hold (base steps; default: the plant's)")  # fmt: skip
        p.add_argument("--gamma", type=float,
                       help="discount per base step (default: the plant's, else 0.99)")  # fmt: skip
        p.add_argument("--ucb-c", type=float,
                       help="UCB1 exploration constant (default: the preset's)")  # fmt: skip
        p.add_argument("--json", action="store_true", help="print one JSON object")
        p.add_argument(
            "--plant-opt",
            action="append",
            metavar="KEY=VALUE",
            help="plant option, e.g. sticky=0, actuator_noise=0.1, params='{\"m\": 1.2}'",
        )

    run = sub.add_parser("run", help="run episodes of a plant planned by a planner")
    planner_options(run)
    run.add_argument(
        "--clock",
        default="real",
        choices=["sim", "real"],
        help="real: wall time (the plant keeps moving while the workers plan); sim: "
        "simulations gate time, a run repeats bit for bit",
    )
    run.add_argument("--sims-per-step", type=_COUNT, default=100, help="simulations per base step")
    run.add_argument("--episodes", type=_COUNT, default=1, help="episodes, seeds --seed on")
    run.add_argument("--seed", type=_SEED, default=0, help="seed of the first episode")
    run.add_argument(
        "--max-steps", type=_COUNT,
        help="stop an episode after this many base steps (default: its own end)",
    )  # fmt: skip
    run.add_argument(
        "--mode",
        default="async",
        choices=["async", "inline"],
        help="async: plant loop and planner worker process; inline: one process (sim clock)",
    )
    run.add_argument("--loop", default="uvloop", choices=["uvloop", "asyncio"],
                     help="the plant loop's event loop")  # fmt: skip
    run.add_argument("--telemetry", metavar="FILE", help="JSON lines, one per plant step")
    run.add_argument("--scale", type=_RATE, default=1.0, help="real clock: plant s per wall s")
    run.add_argument("--hz", type=_RATE, help="control rate (default: the plant's own)")
    run.add_argument(
        "--margin", type=_NONNEG,
        help="real clock: plant seconds before a deadline at which a decision is published "
        "(default: learned from the machine's stalls, 10%%-50%% of a period)",
    )  # fmt: skip
    run.add_argument(
        "--tolerance", type=_NONNEG, default=0.0, help="state difference that is no correction"
    )
    run.add_argument(
        "--preempt",
        default="auto",
        metavar="auto|off|X",
        help="cut the edge in force when the plant drifts from the plan by more than X "
        "(scaled state distance); auto: the plant's default, off: never",
    )
    run.add_argument("--adapt", type=_adapt, default="auto", metavar="auto|off|NAMES",
                     help=ADAPT_HELP)  # fmt: skip
    placement_options(run)
    run.set_defaults(func=cmd_run)

    bench = sub.add_parser("bench", help="benchmarks")
    bench_sub = bench.add_subparsers(dest="what", required=True)
    bp = bench_sub.add_parser("planner", help="simulations per second of the bare planner")
    planner_options(bp)
    bp.add_argument("--seconds", type=_RATE, default=5.0, help="measuring time (wall seconds)")
    bp.add_argument(
        "--sims-per-decision",
        type=_COUNT,
        help="simulations between advances (default 2000; 20 for Atari)",
    )
    bp.add_argument(
        "--driver",
        default="compiled",
        choices=["compiled", "python"],
        help="python: call the model's Python step, as for a plain-Python user model",
    )
    planners_option(bp)
    bp.set_defaults(func=cmd_bench)

    br = bench_sub.add_parser("runtime", help="tick lateness, handoff and throughput")
    planner_options(br)
    br.add_argument("--hz", type=_RATE, default=60.0, help="real-clock control rate")
    br.add_argument("--seconds", type=_RATE, default=20.0, help="real-clock run (plant s)")
    br.add_argument("--sims-per-step", type=_COUNT, default=100, help="simulated-clock budget")
    br.add_argument(
        "--sim-steps", type=_COUNT, default=2000, help="simulated-clock base steps, at least"
    )
    br.add_argument("--loop", default="uvloop", choices=["uvloop", "asyncio"],
                    help="the plant loop's event loop")  # fmt: skip
    placement_options(br)
    br.set_defaults(func=cmd_bench_runtime)

    bc = bench_sub.add_parser(
        "controller", help="how long Controller.act takes in a loop that owns the plant"
    )
    planner_options(bc)
    bc.add_argument("--hz", type=_RATE, nargs="+", default=[20.0, 60.0], help="control rates")
    bc.add_argument("--calls", type=_COUNT, default=2000, help="act calls at each rate")
    bc.add_argument(
        "--timing",
        action="store_true",
        help="also where each decision's and miss's time went (telemetry events, which "
        "act writes at a cost to its time)",
    )
    placement_options(bc)
    bc.set_defaults(func=cmd_bench_controller)

    bs = bench_sub.add_parser(
        "soak", help="real-clock episodes back to back: memory, lateness, misses, leaks"
    )
    planner_options(bs)
    bs.add_argument("--minutes", type=_RATE, default=30.0, help="how long (wall minutes)")
    bs.add_argument("--hz", type=_RATE, help="control rate (default: the plant's own)")
    for b in (run, br, bs, bc):
        b.add_argument(
            "--load", type=_SEED, default=0, metavar="N",
            help="N CPU-bound processes at nice 19 beside the run (a busy machine)",
        )  # fmt: skip
    for b in (br, bs):
        b.add_argument("--adapt", type=_adapt, default="auto", metavar="auto|off|NAMES",
                       help=ADAPT_HELP)  # fmt: skip
    bs.set_defaults(func=cmd_bench_soak)

    bq = bench_sub.add_parser("quality", help="returns of the planners, simulated clock")
    bq.add_argument("--plants", nargs="+", default=["Pendulum-v1", "MountainCarContinuous-v0"],
                    help="gymnasium ids")  # fmt: skip
    bq.add_argument("--compare", nargs="+", default=["ssp", "pw_hoot", "pw"], metavar="PLANNER",
                    choices=PLANNERS, help="the planners compared, on the same seeds")  # fmt: skip
    bq.add_argument("--sims-per-step", type=_COUNT, default=100, help="simulations per base step")
    bq.add_argument("--episodes", type=_COUNT, default=20, help="episodes per plant and planner")
    bq.add_argument("--seed", type=_SEED, default=0, help="seed of the first episode")
    bq.add_argument("--max-steps", type=_COUNT, help="cut episodes (smoke runs)")
    bq.add_argument("--json", action="store_true", help="print one JSON object")
    bq.set_defaults(func=cmd_bench_quality)

    brob = bench_sub.add_parser(
        "robustness", help="returns against model error: the robustness panel, both clocks"
    )
    brob.add_argument(
        "--preset", default="smoke", choices=["smoke", "here"],
        help="smoke: one episode a row, seconds; here: the panel of docs/results.md",
    )  # fmt: skip
    brob.add_argument("--out", help="keep the CSV, plot and summary in this folder")
    brob.add_argument("--workers", type=_COUNT, help="local pool size (default: all cores)")
    brob.add_argument("--json", action="store_true", help="print one JSON object")
    brob.set_defaults(func=cmd_bench_robustness)

    exp = sub.add_parser("experiment", help="the paper's evaluation: sweeps, plots, tables")
    exp.add_argument("experiment", choices=["continuous", "atari", "robustness"],
                     help="continuous: Pendulum and Mountain Car; atari: five games; "
                     "robustness: the model-error panel")  # fmt: skip
    exp.add_argument("--preset", default="smoke", choices=["smoke", "here", "paper"],
                     help="smoke: a minute; here: this machine's hour; paper: the paper's "
                     "settings (see docs/results.md)")  # fmt: skip
    exp.add_argument("--out", required=True, help="folder for CSV, PNG and summary (resumable)")
    exp.add_argument("--executor", default="local", choices=["local", "ray"],
                     help="local: a process pool; ray: a Ray cluster")  # fmt: skip
    exp.add_argument("--ray-address", help="an existing Ray cluster (default: start one)")
    exp.add_argument(
        "--ray-runtime-env",
        metavar="JSON|none",
        help="what the cluster's nodes get (with --ray-address): by default a wheel of this "
        "installed project, whose pip install brings its dependencies; a JSON object updates "
        "that runtime_env (a key set to null drops it); none sends nothing",
    )
    exp.add_argument("--workers", type=_COUNT, help="local pool size (default: all cores)")
    exp.add_argument("--quiet", action="store_true", help="no progress bars")
    exp.add_argument(
        "--clock",
        default="both",
        choices=["sim", "real", "both"],
        help="robustness: run only this clock's rows now (a later run adds the others)",
    )
    planners_option(exp)
    exp.set_defaults(func=cmd_experiment)

    comp = sub.add_parser(
        "compile", help="compile the search for the compiled models, once per machine"
    )
    comp.add_argument("plants", nargs="*", default=list(COMPILED_PLANTS), metavar="PLANT",
                      help=f"default: {' '.join(COMPILED_PLANTS)}")  # fmt: skip
    comp.set_defaults(func=cmd_compile)
    demo = sub.add_parser("demo", help="Pendulum-v1 planned by SSP-MCTS in real time")
    demo.add_argument(
        "--plant",
        default="Pendulum-v1",
        help="Pendulum-v1 (with a push), or a MuJoCo id such as InvertedDoublePendulum-v5",
    )
    demo.add_argument("--seed", type=_SEED, default=0, help="seed of the episode")
    demo.add_argument(
        "--max-steps", type=_COUNT, default=None,
        help="MuJoCo: end the episode after this many base steps (default: its time limit)",
    )  # fmt: skip
    demo.add_argument("--out", default="out/demo", help="folder for the GIF and telemetry")
    demo.add_argument(
        "--no-push", action="store_true", help="no push mid-episode (default: one at step 121)"
    )
    demo.add_argument(
        "--plant-opt", action="append", metavar="KEY=VALUE",
        help="plant option as for run, e.g. params='{\"m\": 1.3}' (a heavier pendulum)",
    )  # fmt: skip
    demo.add_argument(
        "--planners",
        type=_planners,
        default=1,
        metavar="N|auto",
        help="planning workers, their candidates merged at each decision",
    )
    demo.add_argument("--adapt", type=_adapt, default="auto", metavar="auto|off|NAMES",
                      help=ADAPT_HELP)  # fmt: skip
    demo.set_defaults(func=cmd_demo)
    return parser


def _show_warning(message: Warning | str, category: type[Warning], *_: Any, **__: Any) -> None:
    print(f"anytime-mcts: warning: {message}", file=sys.stderr)


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if argv is None:  # the console script: warnings as one line each, no source excerpt
        warnings.showwarning = _show_warning
    show_compiles()
    try:
        with stop_on_signals():  # also while starting: one line, nothing left behind
            code: int = args.func(args)
    except Interrupted as err:
        print(f"anytime-mcts: {err}", file=sys.stderr)
        return 128 + err.signum
    except WorkerLost as err:  # the planner or model failed in the worker: show where
        if err.worker_traceback:
            print(err.worker_traceback.rstrip(), file=sys.stderr)
        print(f"anytime-mcts: error: {err}", file=sys.stderr)
        return 1
    except TelemetryError as err:  # not a usage error: the file stopped taking writes
        print(f"anytime-mcts: error: {err}", file=sys.stderr)
        return 1
    except AnytimeMCTSError as err:
        print(f"anytime-mcts: error: {err}", file=sys.stderr)
        return 2
    return code


if __name__ == "__main__":
    sys.exit(main())
