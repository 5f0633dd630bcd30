"""``scripts/demo``: Pendulum-v1 swung up by SSP-MCTS in real time, with a live view, a GIF
of the episode and the telemetry file; ``--plant`` a MuJoCo id for the same on MuJoCo (the
GIF from MuJoCo's offscreen renderer)."""

from __future__ import annotations

import argparse
import atexit
import math
import pathlib
from collections.abc import Callable
from typing import Any

from rich.console import Console
from rich.live import Live
from rich.table import Table

from .._errors import ConfigError
from ..runtime import EpisodeResult, Runtime, RuntimeConfig, StepRow, Telemetry, planner_spec
from .compose import make_plant, ssp_config
from .page import page_controls, serve_run
from .web import WebView

# The documented push: right after base step 120 the angular velocity gets +4 rad/s.
PUSH_STEP = 120
PUSH: dict[str, Any] = {"step": PUSH_STEP, "delta": [0.0, 4.0]}


def _view(row: StepRow, angle: float, total: float, note: str, model: str) -> Table:
    table = Table(title="anytime-mcts: Pendulum-v1, SSP-MCTS, real time (20 Hz)", caption=note)
    columns = [
        "step", "angle (deg)", "torque", "tau", "sims/decision", "misses", "corrections",
        "pre-emptions", "return",
    ]  # fmt: skip
    cells = [
        str(row.step), f"{angle:+7.1f}", f"{row.action:+.2f}", str(row.tau), str(row.sims),
        str(row.misses), str(row.corrections), str(row.preemptions), f"{total:.1f}",
    ]  # fmt: skip
    if model:
        columns.append("model")
        cells.append(model)
    for name in columns:
        table.add_column(name, justify="right")
    table.add_row(*cells)
    return table


def learned_text(runtime: Runtime | None) -> str:
    """The parameters the runtime plans on, ``m=1.300 g=10.00``; empty without any."""
    if runtime is None or not runtime.controller.parameters:
        return ""
    return " ".join(f"{k}={v:.4g}" for k, v in runtime.controller.parameters.items())


def draw_pendulum(theta: float, torque: float, size: int = 160, note: str = "") -> Any:
    """One GIF frame: the pole from the pivot (up is theta = 0), the torque as an arc, and
    ``note`` (a push, a re-decision) in the corner."""
    from PIL import Image, ImageDraw

    img = Image.new("P", (size, size), 0)
    img.putpalette([255, 255, 255, 40, 40, 40, 204, 77, 77, 60, 110, 200] + [0] * 756)
    d = ImageDraw.Draw(img)
    c, r = size / 2, size * 0.38
    x, y = c + r * math.sin(theta), c - r * math.cos(theta)
    d.line([(c, c), (x, y)], fill=2, width=max(size // 20, 2))
    d.ellipse([c - 4, c - 4, c + 4, c + 4], fill=1)
    if abs(torque) > 1e-3:
        span = 90 * min(abs(torque) / 2.0, 1.0)
        start = -90 - span if torque > 0 else -90
        d.arc([c - r / 3, c - r / 3, c + r / 3, c + r / 3], start, start + span, fill=3, width=3)
    if note:
        d.text((4, 4), note, fill=2)
    return img


def _page(args: argparse.Namespace, plant: Any) -> WebView | None:
    """``--web``: the live page (closed when the process ends), its URL printed now."""
    if not args.web:
        return None
    page = serve_run(args, plant, args.plant, steer=True)
    atexit.register(page.close)
    return page


def _run_episode(
    plant: Any,
    cfg: Any,
    telemetry: pathlib.Path,
    seed: int,
    max_steps: int | None,
    on_step: Callable[[StepRow, Any], None],
    live: Live | None,
    adapt: Any = "auto",
    started: list[Runtime] | None = None,
    planners: Any = 1,
    page: WebView | None = None,
) -> EpisodeResult:
    """One real-time episode of ``plant`` with ``live`` shown while it runs (None: no
    terminal), its telemetry and summary written to ``telemetry``; the plant is closed.
    The runtime is appended to ``started`` once made (the view reads what it learned).
    With ``page`` (``--web``), the live page gets the telemetry and steers the plant."""
    with open(telemetry, "w") as stream:
        rcfg = RuntimeConfig(
            clock="real", standby=False, max_steps=max_steps,
            adapt=adapt, planners=planners,
        )  # fmt: skip
        tel, hook = Telemetry(stream), on_step
        if page is not None:
            tel.listeners.append(page.publish)
            steer = page_controls(page, plant, tel)

            def hook(row: StepRow, state: Any) -> None:
                steer(row, state)
                on_step(row, state)

            tel.event("run", plant=page.info["plant"], period=plant.control_period)
        with Runtime(plant, planner_spec(cfg), rcfg, tel, on_step=hook) as runtime:
            if started is not None:
                started.append(runtime)
            if live is not None:
                live.start()
            try:
                (result,) = runtime.run(1, seed)
            finally:
                if live is not None:
                    live.stop()
            runtime.controller.telemetry.summary(
                mean_return=result.total_return, misses=result.misses,
                corrections=result.corrections, preemptions=result.preemptions,
                restarts=result.restarts, worst_stall_ms=result.worst_stall_ms,
            )  # fmt: skip
    plant.close()
    return result


def _action_text(action: Any) -> str:
    """A scalar action as +0.12, a vector one as [+0.12 -0.40]."""
    if isinstance(action, list):
        return "[" + " ".join(f"{a:+.2f}" for a in action) + "]"
    return f"{action:+.2f}"


def _mujoco_view(env_id: str, hz: float, row: StepRow, total: float) -> Table:
    table = Table(title=f"anytime-mcts: {env_id}, SSP-MCTS, real time ({hz:g} Hz)")
    for name in (
        "step", "action", "tau", "sims/decision", "misses", "corrections", "pre-emptions",
        "return",
    ):  # fmt: skip
        table.add_column(name, justify="right")
    table.add_row(
        str(row.step), _action_text(row.action), str(row.tau), str(row.sims), str(row.misses),
        str(row.corrections), str(row.preemptions), f"{total:.1f}",
    )  # fmt: skip
    return table


def _output(args: argparse.Namespace) -> tuple[pathlib.Path, Console, Live | None]:
    """The demo's folder (made), its console, and the live view when that is a terminal."""
    out = pathlib.Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    console = Console(highlight=False)
    live = (
        Live(console=console, refresh_per_second=10, transient=False)
        if console.is_terminal
        else None
    )
    return out, console, live


def run_mujoco_demo(args: argparse.Namespace) -> int:
    """A MuJoCo plant planned in real time: the live view, the telemetry, and a GIF rendered
    offscreen afterwards (or one line saying why this machine cannot)."""
    from plants.mujoco import render_gif

    out, console, live = _output(args)
    plant = make_plant(args.plant, args.plant_opt)
    page = _page(args, plant)  # its URL the first line
    cfg = ssp_config(plant, "ssp")
    hz = 1.0 / plant.control_period
    states: list[Any] = []
    total = 0.0

    def on_step(row: StepRow, state: Any) -> None:
        nonlocal total
        total += row.reward
        states.append(state)
        if live is not None:
            live.update(_mujoco_view(args.plant, hz, row, total))
        elif row.step % 50 == 0:
            console.print(
                f"step {row.step:4d}  action {_action_text(row.action)}  tau {row.tau:2d}  "
                f"sims {row.sims:6d}  misses {row.misses}  return {total:.1f}"
            )

    console.print(
        f"[bold]anytime-mcts demo[/]: {args.plant} at {hz:g} Hz, SSP-MCTS (tau in "
        f"[{cfg.tau_min}, {cfg.tau_max}] steps, depth {cfg.depth} steps) planning in a worker "
        f"process, seed {args.seed}; starting the worker..."
    )
    telemetry = out / "telemetry.jsonl"
    result = _run_episode(
        plant, cfg, telemetry, args.seed, args.max_steps, on_step, live,
        planners=args.planners, page=page,
    )  # fmt: skip
    console.print(
        f"decisions {result.decisions}, misses {result.misses}, corrections "
        f"{result.corrections}, pre-emptions {result.preemptions}"
    )
    gif = out / f"{args.plant.split('/')[-1]}.gif"
    try:
        render_gif(args.plant, states, str(gif), fps=hz)
        console.print(f"wrote {gif} (one frame per step) and {telemetry}")
    except RuntimeError as err:
        console.print(f"no GIF: {err}; wrote {telemetry}")
    console.print(f"[bold]return {result.total_return:.2f}[/] over {result.steps} steps")
    return 0


class _PendulumNarrator:
    """The Pendulum demo's ``on_step``: the live table (or a line every 20 steps without a
    terminal), the GIF's frames, and a note for the events worth seeing: the push, a
    refit model, an edge cut, the first decision from the pushed state."""

    def __init__(self, console: Any, live: Any, pushed: bool, started: list[Runtime]) -> None:
        self.console, self.live, self.pushed, self.started = console, live, pushed, started
        self.frames: list[Any] = []
        self.total = 0.0
        self.note, self.label, self.note_until = "", "", 0
        self.cuts = self.corrections = 0
        self.learned = 0  # adoptions shown so far
        self.answered = False  # the first decision after the push was said

    def __call__(self, row: StepRow, state: Any) -> None:
        self.total += row.reward
        theta = math.remainder(float(state[0]), 2 * math.pi)
        runtime = self.started[0] if self.started else None
        event, short = self._event(row, runtime)
        self.corrections = max(self.corrections, row.corrections)
        if event:
            self.note, self.label, self.note_until = event, short, row.step + 15
            if self.live is None and short != "model refit":
                self.console.print(f"step {row.step:3d}  {event}")
        elif row.step > self.note_until:
            self.note = self.label = ""
        self.frames.append((theta, row.action, self.label))
        if self.live is not None:
            view = _view(row, math.degrees(theta), self.total, self.note, learned_text(runtime))
            self.live.update(view)
        elif row.step % 20 == 0:
            self.console.print(
                f"step {row.step:3d}  angle {math.degrees(theta):+7.1f} deg  torque "
                f"{row.action:+.2f}  tau {row.tau:2d}  sims {row.sims:6d}  misses {row.misses}"
            )

    def _event(self, row: StepRow, runtime: Runtime | None) -> tuple[str, str]:
        """What happened at this step worth a note: (the note, its short label)."""
        if self.pushed and row.step == PUSH_STEP + 1:
            return f"push at step {row.step}: +4 rad/s", "push +4 rad/s"
        if runtime is not None and runtime.controller.adoptions > self.learned:
            self.learned = runtime.controller.adoptions
            event = f"model refit at step {row.step}: {learned_text(runtime)}"
            self.console.print(event)
            return event, "model refit"
        if row.preemptions > self.cuts:
            self.cuts = row.preemptions
            return f"edge cut, re-decided at step {row.step}", "edge cut, re-decided"
        if (
            row.corrections > self.corrections and self.pushed
            and row.step > PUSH_STEP + 1 and not self.answered
        ):  # fmt: skip
            # The edge in force ended with the push: nothing to cut, the next decision was
            # searched from the pushed state. (Said once: a refit model's predictions
            # differ from the plant in their last bits, a correction every step.)
            self.answered = True
            return (
                f"re-decided from the pushed state at step {row.step}",
                "re-decided from the push",
            )
        return "", ""


def run_demo(args: argparse.Namespace) -> int:

    if args.plant != "Pendulum-v1":
        from plants.mujoco import is_mujoco

        if not is_mujoco(args.plant):
            raise ConfigError(
                f"demo --plant is {args.plant!r}; allowed: Pendulum-v1 or a MuJoCo id "
                "(InvertedPendulum-v5, InvertedDoublePendulum-v5, Reacher-v5, HalfCheetah-v5, ...)"
            )
        if args.no_push:
            raise ConfigError("--no-push is for Pendulum-v1's push; the MuJoCo demo has none")
        return run_mujoco_demo(args)

    out, console, live = _output(args)
    push = None if args.no_push else PUSH
    plant = make_plant("Pendulum-v1", args.plant_opt, {"push": push})
    page = _page(args, plant)  # its URL the first line
    cfg = ssp_config(plant, "ssp")
    started: list[Runtime] = []
    view = _PendulumNarrator(console, live, push is not None, started)
    console.print(
        f"[bold]anytime-mcts demo[/]: Pendulum-v1 at 20 Hz, SSP-MCTS (tau in [{cfg.tau_min}, "
        f"{cfg.tau_max}] steps, depth {cfg.depth} steps) planning in a worker process, seed "
        f"{args.seed}"
        + (f"; one push at step {PUSH_STEP + 1} (--no-push: none)" if push else "")
        + "; starting the worker (it compiles its kernels once)..."
    )
    telemetry = out / "telemetry.jsonl"
    result = _run_episode(
        plant,
        cfg,
        telemetry,
        args.seed,
        None,
        view,
        live,
        args.adapt,
        started,
        args.planners,
        page,
    )
    gif = out / "pendulum.gif"
    images = [draw_pendulum(t, a, note=n) for t, a, n in view.frames]
    images[0].save(gif, save_all=True, append_images=images[1:], duration=50, loop=0)
    taus = ", ".join(f"{t}:{n}" for t, n in sorted(result.tau_hist.items()))
    console.print(
        f"decisions {result.decisions} (tau steps:count {taus}), misses {result.misses}, "
        f"corrections {result.corrections}, pre-emptions {result.preemptions}"
    )
    if result.parameters:
        console.print(
            f"planned on {learned_text(started[0])} at the end ({result.adoptions} fit(s) "
            "adopted; the model as built: m=1 g=10)"
        )
    console.print(f"wrote {gif} (one frame per step, 50 ms each) and {telemetry}")
    console.print(f"[bold]return {result.total_return:.2f}[/] over {result.steps} steps")
    return 0
