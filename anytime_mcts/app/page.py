"""What ``run --view web`` and ``view FILE`` do with the live page (:mod:`.web`): serve it,
print its URL, and apply the page's controls to the plant between two steps."""

from __future__ import annotations

import argparse
import contextlib
import os
import shutil
import subprocess
import sys
import tempfile
import time
import webbrowser
from collections.abc import Callable, Iterator
from typing import Any

import numpy as np

from .._errors import ConfigError
from .._model import Refittable
from .._plant import Plant
from ..runtime import Interrupted, StepRow, Telemetry
from .web import WebView, json_or_none


def serve_run(args: argparse.Namespace, plant: Plant, env_id: str, steer: bool) -> WebView:
    """The page of this run, its URL printed as the run's first line (stderr with
    ``--json``, whose stdout is one JSON object), opened in the browser with ``--open``;
    with ``steer``, the controls the plant takes (a push, sliders of its parameters)."""
    sliders = sliders_of(plant)
    controls = (
        [] if not steer else ["push"] * (push_of(plant) is not None) + ["set"] * bool(sliders)
    )
    page = WebView(
        {"plant": env_id, "period": plant.control_period, "parameters": sliders},
        host=args.host, port=args.port, controls=controls,
    )  # fmt: skip
    json_out = getattr(args, "json", False)
    print(page.url, file=sys.stderr if json_out else sys.stdout, flush=True)
    if args.open:
        webbrowser.open(page.url)
    return page


def push_of(plant: Plant) -> np.ndarray | None:
    """The page's push: a quarter of the drift scale (one, without a scale) added to the
    last component of the state, an angular velocity or a speed on the classic plants
    (Pendulum-v1: +4 rad/s, the demo's push); None for a plant that cannot be pushed."""
    unwrapped = getattr(getattr(plant, "env", None), "unwrapped", None)
    if getattr(plant, "kick", None) is None or unwrapped is None:
        return None
    if getattr(unwrapped, "state", None) is None:  # a classic env has one once reset
        plant.reset(0)
    state = getattr(unwrapped, "state", None)
    if state is None:
        return None
    delta = np.zeros(np.size(state))
    scale = plant.drift_scale
    delta[-1] = 1.0 if scale is None else scale[len(delta) - 1] / 4
    return delta


def sliders_of(plant: Plant) -> dict[str, dict[str, float]]:
    """The plant parameters the page offers sliders for: those the runtime fits by default
    (the model's ``adapt_default``), from a quarter to four times the model's value within
    the model's bounds; none for a model that declares none."""
    model = plant.model_spec.build()
    if getattr(plant, "set_parameter", None) is None or not isinstance(model, Refittable):
        return {}
    names = model.adapt_default
    out = {}
    for name in names:
        value = float(model.parameter_values[name])
        lo, hi = model.parameters[name]
        out[name] = {"value": value, "min": max(lo, value / 4), "max": min(hi, value * 4)}
    return out


def page_controls(
    page: WebView, plant: Plant, telemetry: Telemetry
) -> Callable[[StepRow, Any], None]:
    """The plant loop's hook after each step: the page's commands since the last step,
    applied to the plant and written to the telemetry as events."""
    delta = push_of(plant)  # None: no kick to give
    sliders = page.info.get("parameters", {})

    def apply(row: StepRow, _state: Any) -> None:
        for command in page.commands():
            what = command.get("control")
            if what == "push" and delta is not None:
                plant.kick(delta)  # type: ignore[attr-defined]
                telemetry.event(
                    "push", episode=row.episode, step=row.step, delta=delta.tolist(),
                    time=row.time,
                )  # fmt: skip
            elif what == "set" and command.get("name") in sliders:
                name, value, box = command["name"], command.get("value"), sliders[command["name"]]
                if not (
                    isinstance(value, int | float)
                    and not isinstance(value, bool)
                    and box["min"] <= value <= box["max"]
                ):
                    continue  # the slider's own range only; the page offers nothing else
                plant.set_parameter(name, float(value))  # type: ignore[attr-defined]
                telemetry.event(
                    "set", episode=row.episode, step=row.step, name=name, value=float(value),
                    time=row.time,
                )  # fmt: skip

    return apply


@contextlib.contextmanager
def watched(info: dict[str, Any], browser: str | None) -> Iterator[WebView]:
    """A page to watch a benchmark with, and ``browser`` (a Chromium's path; None: no
    browser) headless on it until the end: the benchmark starts once the page connected."""
    page = WebView(info, controls=())
    proc, profile = None, ""
    try:
        if browser is not None:
            profile = tempfile.mkdtemp(prefix="anytime-mcts-browser-")
            try:
                proc = subprocess.Popen(
                    [browser, "--headless=new", "--no-sandbox", "--disable-gpu",
                     f"--user-data-dir={profile}", page.url],
                    stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                    preexec_fn=lambda: os.nice(19),  # below the run, as a background tab
                )  # fmt: skip
            except OSError as err:
                raise ConfigError(f"--browser {browser!r}: {err.strerror or err}") from None
            if not page.wait_connected(30.0):
                raise ConfigError(f"--browser {browser!r} did not open {page.url} in 30 s")
        yield page
    finally:
        if proc is not None:
            proc.terminate()
            try:
                proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
            shutil.rmtree(profile, ignore_errors=True)
        page.close()


def cmd_view(args: argparse.Namespace) -> int:
    """``anytime-mcts view FILE``: a telemetry file in the page, until Ctrl-C (exit 0)."""
    try:
        with open(args.file) as f:
            lines = [line.strip() for line in f if line.strip()]
    except OSError as err:
        raise ConfigError(f"view {args.file!r}: {err.strerror or err}") from None
    plant = args.plant
    for line in lines[:5]:  # the run event opens a file the runtime wrote
        event = json_or_none(line.encode())
        if isinstance(event, dict) and event.get("event") == "run":
            plant = plant or event.get("plant")
    page = WebView(
        {"plant": plant or "", "replay": args.file}, host=args.host, port=args.port,
        controls=(), lines=lines,
    )  # fmt: skip
    print(page.url, flush=True)
    if args.open:
        webbrowser.open(page.url)
    try:
        while True:
            time.sleep(3600)
    except (KeyboardInterrupt, Interrupted):  # Ctrl-C is how a replay ends
        return 0
    finally:
        page.close()
