"""The ``anytime-mcts`` command: its parser, one subcommand at a time, and ``main``
(what each subcommand does is :mod:`.commands`)."""

from __future__ import annotations

import argparse
import math
import sys
import warnings
from typing import Any

from .._errors import AnytimeMCTSError, TelemetryError
from ..runtime import (
    Interrupted,
    WorkerLost,
    show_compiles,
    stop_on_signals,
)
from .commands import (
    COMPILED_PLANTS,
    cmd_bench,
    cmd_bench_controller,
    cmd_bench_quality,
    cmd_bench_robustness,
    cmd_bench_runtime,
    cmd_bench_soak,
    cmd_compile,
    cmd_demo,
    cmd_experiment,
    cmd_run,
)
from .compose import PLANNERS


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


def _number(kind: type, low: float, strict: bool, keywords: tuple[str, ...] = ()) -> Any:
    """An argparse type: a ``kind`` (int or float) >= ``low`` (> ``low`` when ``strict``),
    or one of ``keywords`` as itself."""
    allowed = f"{'an integer' if kind is int else 'a number'} {'>' if strict else '>='} {low:g}"
    if keywords:
        allowed = f"{', '.join(keywords)}, or {allowed}"

    def parse(text: str) -> Any:
        if text in keywords:
            return text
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
_FIRST_WAIT = _number(float, 0, True, ("auto",))  # --first-wait: auto, or plant seconds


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
    from ..runtime import MAX_PLANNERS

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


ADAPT_HELP = (
    "fit the model's physical parameters to the plant as it runs: auto (the model's "
    "default set), off, or names such as m,g"
)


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


def load_option(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--load", type=_SEED, default=0, metavar="N",
        help="N CPU-bound processes at nice 19 beside the run (a busy machine)",
    )  # fmt: skip


def adapt_option(p: argparse.ArgumentParser) -> None:
    p.add_argument("--adapt", type=_adapt, default="auto", metavar="auto|off|NAMES",
                   help=ADAPT_HELP)  # fmt: skip


def _add_run(sub: Any) -> None:
    """``anytime-mcts run``."""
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
    run.add_argument(
        "--first-wait", type=_FIRST_WAIT, default="auto", metavar="auto|SECONDS",
        help="plant seconds the plant waits for an episode's first decision (at least a "
        "period); auto: the plant's longest hold",
    )  # fmt: skip
    view_options(run)
    run.add_argument(
        "--view", default="none", choices=["none", "web", "web:watch"],
        help="web: a live page of the run, its URL printed first (web:watch: no controls)",
    )  # fmt: skip
    run.add_argument("--adapt", type=_adapt, default="auto", metavar="auto|off|NAMES",
                     help=ADAPT_HELP)  # fmt: skip
    placement_options(run)
    run.set_defaults(func=cmd_run)
    load_option(run)


def _add_bench(sub: Any) -> None:
    """``anytime-mcts bench`` and its benchmarks, one subcommand each."""
    bench = sub.add_parser("bench", help="benchmarks")
    bench_sub = bench.add_subparsers(dest="what", required=True)
    for add in (
        _add_bench_planner,
        _add_bench_runtime,
        _add_bench_controller,
        _add_bench_soak,
        _add_bench_quality,
        _add_bench_robustness,
    ):
        add(bench_sub)


def _add_bench_planner(bench_sub: Any) -> None:
    """``bench planner``."""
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


def _add_bench_runtime(bench_sub: Any) -> None:
    """``bench runtime``."""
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
    load_option(br)
    adapt_option(br)
    br.add_argument(
        "--view", default="none", choices=["none", "web"],
        help="web: both runs feed a live page (its URL on standard error)",
    )  # fmt: skip
    br.add_argument(
        "--browser", metavar="PATH", help="a Chromium open on the page, headless, throughout"
    )


def _add_bench_controller(bench_sub: Any) -> None:
    """``bench controller``."""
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
    load_option(bc)


def _add_bench_soak(bench_sub: Any) -> None:
    """``bench soak``."""
    bs = bench_sub.add_parser(
        "soak", help="real-clock episodes back to back: memory, lateness, misses, leaks"
    )
    planner_options(bs)
    bs.add_argument("--minutes", type=_RATE, default=30.0, help="how long (wall minutes)")
    bs.add_argument("--hz", type=_RATE, help="control rate (default: the plant's own)")
    load_option(bs)
    adapt_option(bs)
    bs.set_defaults(func=cmd_bench_soak)


def _add_bench_quality(bench_sub: Any) -> None:
    """``bench quality``."""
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


def _add_bench_robustness(bench_sub: Any) -> None:
    """``bench robustness``."""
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


def _add_experiment(sub: Any) -> None:
    """``anytime-mcts experiment``."""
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


def view_options(parser: Any) -> None:
    """Where the live page is served: --host, --port, --open."""
    parser.add_argument(
        "--host", default="127.0.0.1",
        help="the page's address (another than 127.0.0.1 needs the token in the printed URL)",
    )  # fmt: skip
    parser.add_argument("--port", type=_SEED, default=0, help="the page's port (0: a free one)")
    parser.add_argument("--open", action="store_true", help="open the page in the browser")


def _add_view(sub: Any) -> None:
    """``anytime-mcts view FILE``."""
    from .page import cmd_view

    view = sub.add_parser("view", help="replay a telemetry file in the live page")
    view.add_argument("file", help="a telemetry file (run --telemetry FILE)")
    view.add_argument("--plant", help="the plant's id, to draw it (default: the file's)")
    view_options(view)
    view.set_defaults(func=cmd_view)


def _add_compile(sub: Any) -> None:
    """``anytime-mcts compile``."""
    comp = sub.add_parser(
        "compile", help="compile the search for the compiled models, once per machine"
    )
    comp.add_argument("plants", nargs="*", default=list(COMPILED_PLANTS), metavar="PLANT",
                      help=f"default: {' '.join(COMPILED_PLANTS)}")  # fmt: skip
    comp.set_defaults(func=cmd_compile)


def _add_demo(sub: Any) -> None:
    """``anytime-mcts demo``."""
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
    demo.add_argument(
        "--web", action="store_true", help="the live page too, its URL the first line"
    )
    view_options(demo)
    demo.set_defaults(func=cmd_demo)


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(
        prog="anytime-mcts",
        description="Run episodes of a plant planned in real or simulated time, benchmark "
        "the planner, run the paper's experiments, show the demo.",
    )
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)

    for add in (_add_run, _add_bench, _add_experiment, _add_compile, _add_demo, _add_view):
        add(sub)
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
