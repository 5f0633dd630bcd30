"""The paper's evaluation as a command: return curves, tau distributions and the Atari table.

A sweep is a list of cells (environment, planner, budget, episode seed); each cell is one
episode with the simulated clock, so results do not depend on the machine. Finished cells
are appended to the CSV as they come in, so an interrupted sweep resumes where it stopped.
"""

from __future__ import annotations

import csv
import dataclasses
import functools
import io
import json
import math
import os
import pathlib
import signal
import statistics
from collections import defaultdict
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from importlib import resources
from typing import Any

from clocks import RealClock

from .._errors import ConfigError
from .._plant import EpisodeCapped
from ..runtime import Interrupted, planner_spec, run_episode_inline, stop_on_signals
from .compose import planner_config
from .stats import ci95

COLUMNS = [
    "experiment",
    "env",
    "planner",
    "budget",
    "seed",
    "return",
    "steps",
    "decisions",
    "terminated",
    "corrections",
    "misses",
    "tau_hist",
    "seconds",
    "seconds_per_step",
    "planners",
    "commit",
    "date",
]
# The columns that differ between machines and runs of the same cells.
TIMING = {"seconds", "seconds_per_step", "commit", "date"}


@dataclass(frozen=True, slots=True)
class SweepCell:
    """One episode of a sweep.

    ``env`` is the gymnasium id; ``label`` names the plant variant in the results (default:
    the id). ``planner`` names the planner in the results; ``preset`` is the planner it
    runs (default: ``planner``), with ``overrides`` (config fields; ``"tau"`` fixes the hold,
    an integer or ``"max"`` for the plant's longest).
    """

    experiment: str
    env: str
    planner: str
    budget: int  # simulations per base step (0 with the real clock)
    seed: int
    max_steps: int | None = None
    plant_options: dict[str, Any] = field(default_factory=dict)
    overrides: dict[str, Any] = field(default_factory=dict)
    label: str = ""
    preset: str = ""
    clock: str = "sim"
    planners: int = 1  # planning workers (searches merged at each decision)

    @property
    def key(self) -> tuple[str, str, int, int, str]:
        return (self.label or self.env, self.planner, self.budget, self.seed, self.clock)


def row_key(row: dict[str, Any]) -> tuple[str, str, int, int, str]:
    return (row["env"], row["planner"], row["budget"], row["seed"], row.get("clock") or "sim")


@dataclass(frozen=True, slots=True)
class Preset:
    """A sweep's settings. ``seeds`` episodes per (environment, planner, budget)."""

    envs: tuple[str, ...]
    planners: tuple[str, ...]
    budgets: tuple[int, ...]
    seeds: int
    max_steps: int | None = None
    plant_options: dict[str, Any] = field(default_factory=dict)
    overrides: dict[str, Any] = field(default_factory=dict)
    description: str = ""

    def cells(self, experiment: str) -> list[SweepCell]:
        return [
            SweepCell(
                experiment,
                env,
                planner,
                budget,
                seed,
                self.max_steps,
                dict(self.plant_options),
                dict(self.overrides),
            )
            for env in self.envs
            for planner in self.planners
            for budget in self.budgets
            for seed in range(self.seeds)
        ]


CONTINUOUS_ENVS = ("Pendulum-v1", "MountainCarContinuous-v0")
ATARI_GAMES = ("Asterix", "BeamRider", "Freeway", "Seaquest", "SpaceInvaders")
ATARI_ENVS = tuple(f"ALE/{g}-v5" for g in ATARI_GAMES)

SWEEP_PRESETS: dict[str, dict[str, Preset]] = {
    "continuous": {
        "smoke": Preset(
            CONTINUOUS_ENVS,
            ("pw", "pw_hoot", "ssp"),
            (5, 20),
            1,
            max_steps=40,
            description="2 budgets, 1 episode cut at 40 steps",
        ),
        "here": Preset(
            CONTINUOUS_ENVS,
            ("pw", "pw_hoot", "ssp"),
            (5, 10, 20, 50, 100, 200, 500),
            100,
            description="7 budgets, 100 full episodes each (about 10 minutes here)",
        ),
        "paper": Preset(
            CONTINUOUS_ENVS,
            ("pw", "pw_hoot", "ssp"),
            (5, 10, 20, 50, 100, 200, 500, 1000),
            500,
            description="8 budgets, 500 full episodes each (the paper's Mountain Car count)",
        ),
    },
    "atari": {
        "smoke": Preset(
            ATARI_ENVS,
            ("ssp", "uct"),
            (4,),
            1,
            max_steps=20,
            plant_options={"max_frames": 100},
            overrides={"depth": 10},
            description="4 simulations per step, depth 50 frames, 100 frames",
        ),
        "here": Preset(
            ATARI_ENVS,
            ("ssp", "uct"),
            (20,),
            5,
            plant_options={"max_frames": 3000},
            overrides={"depth": 20},
            description="20 simulations per step, depth 100 frames, episodes cut "
            "at 3,000 frames, 5 episodes per game (about 40 minutes here)",
        ),
        "paper": Preset(
            ATARI_ENVS,
            ("ssp", "uct"),
            (500,),
            10,
            plant_options={"max_frames": 18_000},
            overrides={"depth": 60},
            description="500 simulations per step, depth 300 frames, 18,000-frame "
            "episodes, 10 episodes per game",
        ),
    },
}


# Model error panel: (label, gymnasium id, plant options, sims per step, config overrides).
ROBUST_PLANTS: tuple[tuple[str, str, dict[str, Any], int, dict[str, Any]], ...] = (
    ("Pendulum-v1", "Pendulum-v1", {}, 100, {}),
    ("Pendulum-v1 noise 0.2", "Pendulum-v1", {"actuator_noise": 0.2}, 100, {}),
    ("Pendulum-v1 noise 0.5", "Pendulum-v1", {"actuator_noise": 0.5}, 100, {}),
    ("Pendulum-v1 m=1.3", "Pendulum-v1", {"params": {"m": 1.3}}, 100, {}),
    ("Pendulum-v1 g=12", "Pendulum-v1", {"params": {"g": 12.0}}, 100, {}),
    ("MountainCarContinuous-v0", "MountainCarContinuous-v0", {}, 100, {}),
    ("MountainCarContinuous-v0 noise 0.3", "MountainCarContinuous-v0", {"actuator_noise": 0.3},
     100, {}),
    ("MountainCarContinuous-v0 power=0.0012", "MountainCarContinuous-v0",
     {"params": {"power": 0.0012}}, 100, {}),
    # MuJoCo's models step in Python: 20 simulations per step. The masses are the model's
    # 4.2 (pole2) and 0.0356 (each arm link) made 5.0 and 2.8 times heavier.
    ("InvertedDoublePendulum-v5 pole2=5.0", "InvertedDoublePendulum-v5",
     {"params": {"body_mass:pole2": 5.0}}, 20, {}),
    ("Reacher-v5 arms x2.8", "Reacher-v5",
     {"params": {"body_mass:body0": 0.0997, "body_mass:body1": 0.0997}}, 20, {}),
    # The emulator is the model: 20 simulations per step of depth 100 frames, as the Atari
    # here preset, so that a row takes minutes rather than hours here.
    ("ALE/Pong-v5 sticky 0.25", "ALE/Pong-v5", {"max_frames": 1000}, 20, {"depth": 20}),
)  # fmt: skip
# (label, planner, overrides); "model_noise" plans with the plant's own noise (a stochastic
# model: its actuator noise, or the ALE's sticky actions), on the plants that have it;
# "adapt" fits the model's parameters to the plant as it runs (RuntimeConfig.adapt "auto"),
# on the plants whose models declare parameters (all but the ALE's); "oracle" plans on the
# plant's true parameters (the ceiling of adapting), on the plants with other parameters.
# Every other row plans on the model as built, adapting nothing.
ROBUST_PLANNERS: tuple[tuple[str, str, dict[str, Any]], ...] = (
    ("ssp", "ssp", {}),
    ("ssp adapt", "ssp", {"adapt": True}),
    ("oracle", "ssp", {"oracle": True}),
    ("ssp noise model", "ssp", {"model_noise": True}),
    ("ssp tau=1", "ssp", {"tau": 1}),
    ("ssp tau=3", "ssp", {"tau": 3}),
    ("ssp tau=max", "ssp", {"tau": "max"}),
    ("pw_hoot", "pw_hoot", {}),
    ("ps", "ps", {}),
)
# preset: (sim episodes, real episodes, Atari sim episodes, Atari real episodes, max steps,
# plants run with the real clock: the first n of ROBUST_PLANTS)
ROBUST_PRESETS: dict[str, tuple[int, int, int, int, int | None, int]] = {
    "smoke": (1, 1, 1, 1, 12, 1),
    "here": (20, 10, 5, 2, None, len(ROBUST_PLANTS)),
}


def robustness_cells(name: str) -> list[SweepCell]:
    """The model-error panel: every plant variant x planner x clock."""
    if name not in ROBUST_PRESETS:
        raise ConfigError(f"unknown preset robustness/{name}; allowed: smoke, here")
    sim_n, real_n, atari_sim_n, atari_real_n, max_steps, real_plants = ROBUST_PRESETS[name]
    cells = []
    for clock in ("sim", "real"):
        panel = ROBUST_PLANTS if clock == "sim" else ROBUST_PLANTS[:real_plants]
        for label, env, options, budget, base in panel:
            atari = env.startswith("ALE/")
            n = (atari_sim_n if atari else sim_n) if clock == "sim" else (
                atari_real_n if atari else real_n
            )  # fmt: skip
            for planner, preset_name, over in ROBUST_PLANNERS:
                over = dict(over)
                plant_options = dict(options)
                if over.pop("model_noise", False):
                    if not (options.get("actuator_noise") or atari):  # ALE: sticky 0.25
                        continue
                    plant_options["model_noise"] = True
                if (over.get("adapt") and atari) or (
                    over.get("oracle") and "params" not in options
                ):
                    continue
                overrides = {**base, **over} if preset_name != "ps" else over
                cells += [
                    SweepCell("robustness", env, planner, budget if clock == "sim" else 0, seed,
                         max_steps, plant_options, overrides, label, preset_name, clock)
                    for seed in range(n)
                ]  # fmt: skip
    return cells


def sweep_preset(experiment: str, name: str) -> Preset:
    if experiment == "robustness":
        robustness_cells(name)  # validates the name
        envs = tuple(dict.fromkeys(label for label, *_ in ROBUST_PLANTS))
        return Preset(
            envs,
            tuple(p for p, *_ in ROBUST_PLANNERS),
            (0,),
            0,
            description=f"model-error panel, {ROBUST_PRESETS[name][0]} simulated and "
            f"{ROBUST_PRESETS[name][1]} real-clock episodes per row",
        )
    try:
        return SWEEP_PRESETS[experiment][name]
    except KeyError:
        known = ", ".join(SWEEP_PRESETS.get(experiment, {}))
        raise ConfigError(f"unknown preset {experiment}/{name}; allowed: {known}") from None


# -- one cell ------------------------------------------------------------------------------


def cell_config(plant: Any, cell: SweepCell) -> Any:
    """The planner configuration of ``cell`` on ``plant``."""

    cfg = planner_config(plant, cell.preset or cell.planner)
    overrides = dict(cell.overrides)
    tau = overrides.pop("tau", None)
    if tau is not None and cell.preset != "ps":
        tau = plant.tau_range[1] if tau == "max" else int(tau)
        overrides.update(tau_min=tau, tau_max=tau)
    return dataclasses.replace(cfg, **overrides) if overrides else cfg


def run_cell(cell: SweepCell, progress: Any = None) -> dict[str, Any]:
    """Run one cell in this process; ``progress.put((key, steps))`` reports as it goes."""
    import plants

    from ..runtime import estimator_for

    learning = dict(cell.overrides)
    adapt = "auto" if learning.pop("adapt", False) else "off"
    options = dict(cell.plant_options)
    if learning.pop("oracle", False):  # the model with the plant's own parameters
        options["model_params"] = options["params"]
    plant = plants.make(cell.env, **options)
    cell = dataclasses.replace(cell, overrides=learning)
    cfg = cell_config(plant, cell)
    total = cell.max_steps or (plant.max_steps if isinstance(plant, EpisodeCapped) else 1000)

    def on_step(step: int, action: Any, reward: float) -> None:
        if progress is not None and step % 20 == 0:
            progress.put((cell.key, step, total))

    clock = RealClock()
    t0 = clock.now()
    if cell.clock == "real":
        from ..runtime import Runtime, RuntimeConfig

        rcfg = RuntimeConfig(
            clock="real", max_steps=cell.max_steps, standby=False,
            adapt=adapt, planners=cell.planners,
        )  # fmt: skip
        with Runtime(plant, planner_spec(cfg), rcfg) as runtime:
            (ep,) = runtime.run(1, cell.seed)
    else:
        model = plant.model_spec.build()
        ep = run_episode_inline(
            plant,
            model,
            planner_spec(cfg).build,
            sims_per_step=cell.budget,
            seed=cell.seed,
            max_steps=cell.max_steps,
            on_step=on_step,
            estimator=estimator_for(plant, model, adapt),
            planners=cell.planners,
        )
    seconds = clock.now() - t0
    plant.close()
    if progress is not None:
        progress.put((cell.key, -1, total))
    row = {
        "experiment": cell.experiment,
        "env": cell.label or cell.env,
        "planner": cell.planner,
        "budget": cell.budget,
        "seed": cell.seed,
        "return": ep.total_return,
        "steps": ep.steps,
        "decisions": ep.decisions,
        "terminated": int(ep.terminated),
        "corrections": ep.corrections,
        "misses": ep.misses,
        "tau_hist": json.dumps({str(k): v for k, v in sorted(ep.tau_hist.items())}),
        "seconds": round(seconds, 3),
        "seconds_per_step": round(seconds / max(ep.steps, 1), 5),
        "planners": cell.planners,
    }
    if cell.experiment == "robustness":
        row.update(clock=cell.clock, preemptions=ep.preemptions)
    return row


# -- results on disk -----------------------------------------------------------------------


ROBUST_COLUMNS = [*COLUMNS, "clock", "preemptions"]
# What the rows of a CSV written before a column was added hold in it: one planner, and an
# unknown commit and date.
BEFORE = {"planners": 1, "commit": "", "date": ""}


def provenance() -> dict[str, str]:
    """The code a sweep runs and when: the clone's commit (``+`` after it when the tree
    has changes; the package's version where it is not a clone) and today's date (UTC)."""
    import datetime
    import subprocess

    here = pathlib.Path(__file__).resolve().parent
    try:
        git = ["git", "-C", str(here)]
        run = functools.partial(subprocess.run, capture_output=True, text=True, check=True)
        commit = run([*git, "rev-parse", "--short", "HEAD"]).stdout.strip()
        dirty = run([*git, "status", "--porcelain", "--untracked-files=no"]).stdout.strip()
        commit += "+" if dirty else ""
    except (OSError, subprocess.CalledProcessError):
        from importlib.metadata import version

        commit = f"v{version('anytime-mcts')}"
    return {"commit": commit, "date": datetime.datetime.now(datetime.UTC).date().isoformat()}


class ResultsFile:
    """The sweep's CSV: read what is done, append each finished cell at once (fsync'd)."""

    def __init__(self, path: pathlib.Path, columns: list[str] | None = None) -> None:
        self.path = path
        self.columns = columns or COLUMNS

    def done(self) -> list[dict[str, Any]]:
        if not self.path.exists():
            return []
        text = self.path.read_text()
        if text and not text.endswith("\n"):  # an interrupted write: drop the partial line
            text = text[: text.rfind("\n") + 1]
            self.path.write_text(text)
        reader = csv.DictReader(text.splitlines())
        rows = [_typed(r) for r in reader]
        missing = {k: v for k, v in BEFORE.items() if k not in (reader.fieldnames or [k])}
        if missing:
            # Written before the columns: rewritten with them (whole, then renamed over the
            # old file, so that a kill midway loses nothing), so that new rows line up.
            for r in rows:
                r.update(missing)
            out = io.StringIO()
            writer = csv.DictWriter(out, fieldnames=self.columns, lineterminator="\n")
            writer.writeheader()
            writer.writerows(rows)
            tmp = self.path.with_name(self.path.name + ".tmp")
            with open(tmp, "w", newline="") as f:
                f.write(out.getvalue())
                f.flush()
                os.fsync(f.fileno())
            os.replace(tmp, self.path)
        return rows

    def append(self, row: dict[str, Any]) -> None:
        new = not self.path.exists() or self.path.stat().st_size == 0
        with open(self.path, "a", newline="") as f:
            writer = csv.DictWriter(f, fieldnames=self.columns, lineterminator="\n")
            if new:
                writer.writeheader()
            writer.writerow(row)
            f.flush()
            os.fsync(f.fileno())


def _typed(row: dict[str, str]) -> dict[str, Any]:
    out: dict[str, Any] = dict(row)
    for k in ("budget", "seed", "steps", "decisions", "terminated", "corrections", "misses"):
        out[k] = int(row[k])
    if row.get("planners"):
        out["planners"] = int(row["planners"])
    if "preemptions" in row:
        out["preemptions"] = int(row["preemptions"])
    for k in ("return", "seconds", "seconds_per_step"):
        out[k] = float(row[k])
    return out


# -- executors -----------------------------------------------------------------------------


def run_local(
    cells: list[SweepCell],
    workers: int,
    on_result: Callable[[dict[str, Any]], None],
    on_progress: Callable[[tuple[Any, int, int]], None],
) -> None:
    """Cells on a pool of ``workers`` spawned processes. The pool's processes ignore
    SIGINT (the sweep's process stops them), die with the sweep's process, and are
    terminated at once when the sweep stops early."""
    import multiprocessing
    import queue

    ctx = multiprocessing.get_context("spawn")
    progress = ctx.Queue()
    pool = ctx.Pool(workers, initializer=_pool_worker, initargs=(progress,))
    try:
        pending = [pool.apply_async(_run_pooled, (c,)) for c in cells]
        while pending:
            pending[0].wait(0.2)
            while True:
                try:
                    on_progress(progress.get_nowait())
                except queue.Empty:
                    break
            for res in [r for r in pending if r.ready()]:
                pending.remove(res)
                on_result(res.get())
        pool.close()
    finally:
        pool.terminate()
        pool.join()
        progress.close()
        progress.join_thread()


_PROGRESS: Any = None  # a pool process's progress queue


def _pool_worker(progress: Any) -> None:
    global _PROGRESS
    from ..runtime._worker import _die_with_parent

    signal.signal(signal.SIGINT, signal.SIG_IGN)
    _die_with_parent()
    _PROGRESS = progress


def _run_pooled(cell: SweepCell) -> dict[str, Any]:
    return run_cell(cell, _PROGRESS)


SHIPPED_PACKAGES = ("anytime_mcts", "plants", "clocks")


def project_wheel(folder: pathlib.Path) -> pathlib.Path:
    """A wheel of the installed project (PEP 427) written into ``folder``: the packages as
    they are installed here and the distribution's own metadata, whose ``Requires-Dist``
    lists the runtime dependencies. Installed on a node (Ray installs a ``py_modules``
    wheel with ``pip install --target``, no virtualenv needed), it brings them along."""
    import base64
    import hashlib
    import importlib
    import importlib.metadata as md
    import zipfile

    dist = md.distribution("anytime-mcts")
    metadata = dist.read_text("METADATA") or dist.read_text("PKG-INFO")
    if not metadata:
        raise ConfigError("the anytime-mcts distribution has no metadata to ship; reinstall it")
    name, version = "anytime_mcts", dist.version
    info = f"{name}-{version}.dist-info"
    files: dict[str, bytes] = {}
    for package in SHIPPED_PACKAGES:
        root = pathlib.Path(importlib.import_module(package).__file__ or "").parent
        for path in sorted(root.rglob("*")):
            if path.is_file() and "__pycache__" not in path.parts and path.suffix != ".pyc":
                files[f"{package}/{path.relative_to(root).as_posix()}"] = path.read_bytes()
    files[f"{info}/METADATA"] = metadata.encode()
    files[f"{info}/WHEEL"] = (
        b"Wheel-Version: 1.0\nGenerator: anytime-mcts\nRoot-Is-Purelib: true\nTag: py3-none-any\n"
    )
    record = []
    for arc, data in files.items():
        digest = base64.urlsafe_b64encode(hashlib.sha256(data).digest()).rstrip(b"=").decode()
        record.append(f"{arc},sha256={digest},{len(data)}")
    record.append(f"{info}/RECORD,,")
    files[f"{info}/RECORD"] = ("\n".join(record) + "\n").encode()
    out = folder / f"{name}-{version}-py3-none-any.whl"
    with zipfile.ZipFile(out, "w", zipfile.ZIP_DEFLATED) as whl:
        for arc, data in files.items():
            whl.writestr(arc, data)
    return out


def ray_runtime_env(option: str | None, folder: pathlib.Path) -> dict[str, Any] | None:
    """The ``runtime_env`` that ships the project to a cluster's nodes.

    ``option`` None: the default, a wheel of the installed project as ``py_modules``.
    ``"none"``: nothing (the nodes have the project installed). A JSON object: the default
    updated with its keys, a key set to null dropped (``{"py_modules": null, "conda":
    "myenv"}`` replaces the wheel by a conda environment; ``{"env_vars": {...}}`` adds to it).
    """
    if option is not None and option.strip().lower() == "none":
        return None
    env: dict[str, Any] = {"py_modules": [str(project_wheel(folder))]}
    if option is None:
        return env
    try:
        extra = json.loads(option)
    except json.JSONDecodeError as err:
        raise ConfigError(
            f"--ray-runtime-env is {option!r} ({err.msg}); allowed: none or a JSON object, "
            'e.g. \'{"conda": "myenv", "py_modules": null}\''
        ) from None
    if not isinstance(extra, dict):
        raise ConfigError(f"--ray-runtime-env is {option!r}; allowed: none or a JSON object")
    env.update(extra)
    return {k: v for k, v in env.items() if v is not None} or None


def _check_reachable(address: str) -> None:
    """A cluster address that nothing answers on is one line at once (Ray itself retries
    for minutes)."""
    import socket

    host, sep, port = address.rpartition(":")
    if not sep or not port.isdigit() or "://" in address:
        return  # "auto", "ray://...": Ray's to resolve
    try:
        socket.create_connection((host, int(port)), timeout=5.0).close()
    except OSError as err:
        raise ConfigError(
            f"no Ray cluster answers at {address} ({err.strerror or err}); start its head "
            "with: ray start --head --port=" + port
        ) from None


def _ray_error(err: BaseException, address: str | None) -> ConfigError:
    """One line for what went wrong on the cluster, and the flag that helps."""
    text = str(err).strip()
    lines = [line.strip() for line in text.splitlines() if line.strip()]
    last = lines[-1] if lines else type(err).__name__
    where = f"the Ray cluster at {address}" if address else "Ray"
    if "version mismatch" in text.lower():
        import re

        rays, pythons = re.findall(r"Ray: (\S+)", text), re.findall(r"Python: (\S+)", text)
        if len(rays) == 2 and len(pythons) == 2:  # the cluster's, then this process's
            found = (
                f"Ray {rays[0]} on Python {pythons[0]}, this driver Ray {rays[1]} on Python "
                f"{pythons[1]}"
            )
        else:
            found = " ".join(lines)[:200]
        return ConfigError(
            f"{where} runs another Ray or Python than this driver ({found}); start the "
            "cluster with the driver's versions"
        )
    if "virtualenv" in text:
        return ConfigError(
            f"{where} cannot build the project's environment: {last}; install ray[default] "
            "on the nodes, or pass --ray-runtime-env none where anytime-mcts is installed"
        )
    if "ModuleNotFoundError" in text or "No module named" in text:
        missing = next((line for line in reversed(lines) if "No module named" in line), last)
        return ConfigError(
            f"a node of {where} lacks a dependency ({missing}); drop --ray-runtime-env none "
            "to ship the project, or install it on the nodes"
        )
    return ConfigError(f"{where} failed: {last}")


def run_ray(
    cells: list[SweepCell],
    address: str | None,
    on_result: Callable[[dict[str, Any]], None],
    on_progress: Callable[[tuple[Any, int, int]], None],
    runtime_env: str | None = None,
) -> None:
    """Cells as Ray tasks on a local instance started for the run, or on the cluster at
    ``address``, whose nodes get the project through ``runtime_env`` (see
    :func:`ray_runtime_env`; a local instance uses this machine's environment as it is)."""
    import tempfile

    try:
        import ray
        from ray.util.queue import Empty, Queue
    except ImportError:
        raise ConfigError("--executor ray needs Ray: pip install '.[ray]'") from None
    started = not ray.is_initialized()
    with tempfile.TemporaryDirectory(prefix="anytime-mcts-ship-") as folder:
        env = ray_runtime_env(runtime_env, pathlib.Path(folder)) if address else None
        if started and address:
            _check_reachable(address)
        if started:
            try:
                ray.init(
                    address=address, include_dashboard=False, log_to_driver=False,
                    runtime_env=env,
                )  # fmt: skip
            except (ConnectionError, RuntimeError) as err:
                ray.shutdown()  # a failed init leaves state that breaks the next one
                raise _ray_error(err, address) from None
        try:
            progress = Queue()
            task = ray.remote(run_cell)
            pending = [task.remote(c, progress) for c in cells]
            while pending:
                finished, pending = ray.wait(pending, num_returns=1, timeout=0.2)
                while True:
                    try:
                        on_progress(progress.get_nowait())
                    except Empty:
                        break
                for ref in finished:
                    try:
                        row = ray.get(ref)
                    except (ray.exceptions.RayError, ImportError) as err:
                        raise _ray_error(err, address) from None
                    on_result(row)
        finally:
            if started:
                ray.shutdown()


# -- the sweep -----------------------------------------------------------------------------


def sweep(
    experiment: str,
    preset_name: str,
    out: pathlib.Path,
    *,
    executor: str = "local",
    workers: int | None = None,
    ray_address: str | None = None,
    ray_runtime_env: str | None = None,
    show_progress: bool = True,
    clocks: tuple[str, ...] = ("sim", "real"),
    planners: int = 1,
) -> list[dict[str, Any]]:
    """Run (or finish) a sweep and write its CSV, plots and summary under ``out``;
    ``clocks`` limits the robustness panel to some clocks this time (resume for the rest).
    ``planners``: planning workers (searches merged at each decision) in every episode,
    each with the cell's budget; a folder holds the episodes of one count."""
    from rich.progress import BarColumn, Progress, TextColumn, TimeRemainingColumn

    spec = sweep_preset(experiment, preset_name)
    robust = experiment == "robustness"
    out.mkdir(parents=True, exist_ok=True)
    results = ResultsFile(out / f"{experiment}.csv", ROBUST_COLUMNS if robust else None)
    if isinstance(planners, bool) or not isinstance(planners, int) or planners < 1:
        raise ConfigError(f"planners is {planners!r}; allowed: an integer >= 1")
    rows = results.done()
    stamp = provenance()  # each row says what code made it, and when
    held = sorted({r["planners"] for r in rows} - {planners})
    if held:
        raise ConfigError(
            f"{results.path} holds episodes of {held[0]} planner(s); planners {planners} "
            "needs a folder of its own: pass another --out"
        )
    done_keys = {row_key(r) for r in rows}
    cells = robustness_cells(preset_name) if robust else spec.cells(experiment)
    if planners != 1:
        cells = [dataclasses.replace(c, planners=planners) for c in cells]
    todo = [c for c in cells if c.key not in done_keys and c.clock in clocks]
    # Real-clock episodes want the machine to themselves: one at a time, in this process.
    real = [c for c in todo if c.clock == "real"]
    todo = [c for c in todo if c.clock != "real"]
    with Progress(
        TextColumn("{task.description}"),
        BarColumn(),
        TextColumn("{task.completed}/{task.total}"),
        TimeRemainingColumn(),
        disable=not show_progress,
        transient=True,
    ) as bar:
        overall = bar.add_task(f"{experiment}/{preset_name}", total=len(todo) + len(real))
        per_cell: dict[Any, Any] = {}

        def on_progress(msg: tuple[Any, int, int]) -> None:
            key, step, total = msg
            key = tuple(key)
            if step < 0:
                if key in per_cell:
                    bar.remove_task(per_cell.pop(key))
                return
            if key not in per_cell:
                per_cell[key] = bar.add_task(
                    f"  {key[0]} {key[1]} b={key[2]} s={key[3]}", total=total
                )
            bar.update(per_cell[key], completed=step)

        def on_result(row: dict[str, Any]) -> None:
            row = {**row, **stamp}
            results.append(row)
            rows.append(row)
            bar.advance(overall)

        if executor not in ("local", "ray"):
            raise ConfigError(f"executor is {executor!r}; allowed: local, ray")
        with stop_on_signals():
            try:
                if todo and executor == "ray":
                    run_ray(todo, ray_address, on_result, on_progress, ray_runtime_env)
                elif todo:
                    run_local(todo, workers or os.cpu_count() or 1, on_result, on_progress)
                for c in real:
                    on_result(run_cell(c))
            except Interrupted as stop:
                # Counted in the file: the signal may have come between a row's write and
                # its append to ``rows``.
                kept = len(results.done())
                stop.args = (
                    f"{stop.args[0]}; {kept} finished cells kept in {results.path} "
                    "(run the same command again to go on)",
                )
                raise
    report(experiment, spec, preset_name, rows, out)
    return rows


# -- reports -------------------------------------------------------------------------------


def _groups(rows: Iterable[dict[str, Any]]) -> dict[tuple[str, str, int], list[dict[str, Any]]]:
    groups: dict[tuple[str, str, int], list[dict[str, Any]]] = defaultdict(list)
    for r in rows:
        groups[(r["env"], r["planner"], r["budget"])].append(r)
    return groups


def paper_table1() -> dict[str, dict[str, float]]:
    """Published Table 1 (SSP-MCTS and UCT, depth 100 frames), keyed by game."""
    text = resources.files("anytime_mcts").joinpath("data/ssp_mcts_paper_table1.csv").read_text()
    out = {}
    for r in csv.DictReader(text.splitlines()):
        out[r["game"].lower()] = {k: float(v) for k, v in r.items() if k != "game"}
    return out


def report(
    experiment: str, spec: Preset, preset_name: str, rows: list[dict[str, Any]], out: pathlib.Path
) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    groups = _groups(rows)
    n = max((r.get("planners", 1) for r in rows), default=1)
    workers = f", {n} planners merged at each decision" if n > 1 else ""
    lines = [f"# {experiment} ({preset_name}: {spec.description}{workers})", ""]
    if experiment == "robustness":
        lines += robustness_report(spec, rows, out, plt)
    elif experiment == "continuous":
        lines += [
            "| env | planner | sims/step | episodes | mean return | 95% CI | goal rate |",
            "| --- | --- | ---: | ---: | ---: | ---: | ---: |",
        ]
        fig, axes = plt.subplots(1, len(spec.envs), figsize=(6 * len(spec.envs), 4))
        for ax, env in zip(axes, spec.envs, strict=True):
            for planner in spec.planners:
                pts = [
                    (b, groups[(env, planner, b)])
                    for b in spec.budgets
                    if groups.get((env, planner, b))
                ]
                if not pts:
                    continue
                xs = [b for b, _ in pts]
                means = [statistics.fmean(r["return"] for r in g) for _, g in pts]
                cis = [ci95([r["return"] for r in g]) for _, g in pts]
                ax.plot(xs, means, marker="o", label=planner)
                ax.fill_between(
                    xs,
                    [m - c for m, c in zip(means, cis, strict=True)],
                    [m + c for m, c in zip(means, cis, strict=True)],
                    alpha=0.2,
                )
                for (b, g), m, c in zip(pts, means, cis, strict=True):
                    goal = statistics.fmean(r["terminated"] for r in g)
                    lines.append(
                        f"| {env} | {planner} | {b} | {len(g)} | {m:.1f} | ±{c:.1f} | {goal:.0%} |"
                    )
            ax.set_xscale("log")
            ax.set_xlabel("simulations per step")
            ax.set_ylabel("mean return (95% CI)")
            ax.set_title(env)
            ax.legend()
        fig.tight_layout()
        fig.savefig(out / "continuous_returns.png", dpi=110)
        plt.close(fig)
        top = max(spec.budgets)
        fig, axes = plt.subplots(1, len(spec.envs), figsize=(6 * len(spec.envs), 3.5))
        for ax, env in zip(axes, spec.envs, strict=True):
            hist: dict[int, int] = defaultdict(int)
            for r in groups.get((env, "ssp", top), []):
                for t, n in json.loads(r["tau_hist"]).items():
                    hist[int(t)] += n
            total = sum(hist.values()) or 1
            ax.bar(list(hist), [n / total for n in hist.values()])
            ax.set_xlabel("chosen tau (base steps)")
            ax.set_ylabel("share of decisions")
            ax.set_title(f"{env}, ssp, {top} sims/step")
        fig.tight_layout()
        fig.savefig(out / "continuous_tau.png", dpi=110)
        plt.close(fig)
    else:
        paper = paper_table1()
        lines += [
            "| game | ssp score | uct score | ssp s/step | uct s/step | paper ssp | paper uct |",
            "| --- | ---: | ---: | ---: | ---: | ---: | ---: |",
        ]
        budget = spec.budgets[0]
        for env in spec.envs:
            game = env.split("/")[1].split("-")[0]
            cols = []
            for planner in ("ssp", "uct"):
                g = groups.get((env, planner, budget), [])
                cols.append(
                    (
                        statistics.fmean(r["return"] for r in g) if g else math.nan,
                        statistics.fmean(r["seconds_per_step"] for r in g) if g else math.nan,
                    )
                )
            p = paper.get(game.lower(), {})
            lines.append(
                f"| {game} | {cols[0][0]:.0f} | {cols[1][0]:.0f} | {cols[0][1]:.3f} | "
                f"{cols[1][1]:.3f} | {p.get('ssp_mcts_score', math.nan):.0f} | "
                f"{p.get('uct_score', math.nan):.0f} |"
            )
        lines += [
            "",
            "Paper columns: Table 1 of the SSP-MCTS paper (500 simulations per step, "
            "depth 100 frames, full episodes, their machine's seconds per step).",
        ]
    (out / f"{experiment}_summary.md").write_text("\n".join(lines) + "\n")


def paired(rows: list[dict[str, Any]], base: list[dict[str, Any]]) -> tuple[float, float, int]:
    """The mean of ``rows``' returns minus ``base``'s on the same seeds, its 95% interval's
    half-width, and the number of seeds they share (0: none, and the others nan)."""
    by_seed = {r["seed"]: r["return"] for r in base}
    diffs = [r["return"] - by_seed[r["seed"]] for r in rows if r["seed"] in by_seed]
    if not diffs:
        return math.nan, math.nan, 0
    return statistics.fmean(diffs), ci95(diffs), len(diffs)


def robustness_table(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """One entry per (clock, plant variant, planner): mean return, CI, decisions, misses,
    pre-emptions, goal rate; ``ok`` says whether the default ssp is within the 95% CI of,
    or above, the best of the fixed-tau variants and ps on that plant and clock.

    Paired on the same seeds (the same starting states): every row but ssp has ``diff``,
    its mean return minus ssp's, with ``diff_ci95``; ``ssp adapt`` on a plant with an
    ``oracle`` row has ``vs_oracle`` and ``vs_oracle_ci95`` (adapt minus oracle), and
    ``adapt_ok``: within that interval of the oracle, or above it."""
    groups: dict[tuple[str, str, str], list[dict[str, Any]]] = defaultdict(list)
    for r in rows:
        groups[(r.get("clock") or "sim", r["env"], r["planner"])].append(r)
    table: list[dict[str, Any]] = []
    for (clock, env, planner), g in groups.items():
        returns = [r["return"] for r in g]
        table.append(
            {
                "clock": clock,
                "plant": env,
                "planner": planner,
                "episodes": len(g),
                "mean_return": statistics.fmean(returns),
                "ci95": ci95(returns),
                "decisions": statistics.fmean(r["decisions"] for r in g),
                "misses": statistics.fmean(r["misses"] for r in g),
                "preemptions": statistics.fmean(r.get("preemptions", 0) for r in g),
                "goal_rate": statistics.fmean(r["terminated"] for r in g),
            }
        )
    order = {p: i for i, (p, *_) in enumerate(ROBUST_PLANNERS)}
    plants_order = {label: i for i, (label, *_) in enumerate(ROBUST_PLANTS)}
    table.sort(
        key=lambda t: (t["clock"], plants_order.get(t["plant"], 99), order.get(t["planner"], 99))
    )
    for t in table:
        rows_of = {p: g for (c, e, p), g in groups.items() if (c, e) == (t["clock"], t["plant"])}
        if t["planner"] != "ssp":
            d, ci, n = paired(rows_of[t["planner"]], rows_of.get("ssp", []))
            if n:
                t["diff"], t["diff_ci95"] = d, ci
            if t["planner"] == "ssp adapt" and "oracle" in rows_of:
                d, ci, n = paired(rows_of["ssp adapt"], rows_of["oracle"])
                if n:
                    t["vs_oracle"], t["vs_oracle_ci95"] = d, ci
                    t["adapt_ok"] = d + ci >= 0.0
            continue
        rivals = [
            u for u in table
            if u["clock"] == t["clock"] and u["plant"] == t["plant"]
            and (u["planner"].startswith("ssp tau=") or u["planner"] == "ps")
        ]  # fmt: skip
        if rivals:
            best = max(rivals, key=lambda u: u["mean_return"])
            t["ok"] = t["mean_return"] + t["ci95"] >= best["mean_return"] - best["ci95"]
    return table


def robustness_report(
    spec: Preset, rows: list[dict[str, Any]], out: pathlib.Path, plt: Any
) -> list[str]:
    table = robustness_table(rows)
    lines = [
        "Paired columns: the row's return minus ssp's (or the oracle's) on the same seeds, "
        "with the 95% interval of those differences.",
        "",
        "| clock | plant | planner | episodes | mean return | 95% CI | − ssp (paired) "
        "| − oracle (paired) | decisions | misses | pre-emptions | goal rate | ssp ok "
        "| adapt ok |",
        "| --- | --- | --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: "
        "| --- | --- |",
    ]

    def diff(t: dict[str, Any], key: str) -> str:
        if key not in t:
            return ""
        return f"{t[key]:+.1f} ± {t[key + '_ci95']:.1f}"

    for t in table:
        ok = "" if "ok" not in t else ("yes" if t["ok"] else "no")
        adapt_ok = "" if "adapt_ok" not in t else ("yes" if t["adapt_ok"] else "no")
        lines.append(
            f"| {t['clock']} | {t['plant']} | {t['planner']} | {t['episodes']} | "
            f"{t['mean_return']:.1f} | ±{t['ci95']:.1f} | {diff(t, 'diff')} | "
            f"{diff(t, 'vs_oracle')} | {t['decisions']:.1f} | "
            f"{t['misses']:.1f} | {t['preemptions']:.1f} | {t['goal_rate']:.0%} | {ok} | "
            f"{adapt_ok} |"
        )
    families = list(dict.fromkeys(label.split(" ")[0] for label, *_ in ROBUST_PLANTS))
    clocks = ["sim", "real"]
    fig, axes = plt.subplots(
        len(clocks), len(families), figsize=(5 * len(families), 3.6 * len(clocks)), squeeze=False
    )
    for i, clock in enumerate(clocks):
        for j, fam in enumerate(families):
            ax = axes[i][j]
            variants = [label for label, *_ in ROBUST_PLANTS if label.split(" ")[0] == fam]
            for planner, *_ in ROBUST_PLANNERS:
                pts = [
                    (k, t) for k, v in enumerate(variants) for t in table
                    if t["clock"] == clock and t["plant"] == v and t["planner"] == planner
                ]  # fmt: skip
                if pts:
                    ax.errorbar(
                        [k for k, _ in pts], [t["mean_return"] for _, t in pts],
                        yerr=[t["ci95"] for _, t in pts], marker="o", capsize=3, label=planner,
                    )  # fmt: skip
            ax.set_xticks(range(len(variants)))
            ax.set_xticklabels([v[len(fam) :].strip() or "exact" for v in variants], fontsize=8)
            ax.set_title(f"{fam}, {clock} clock", fontsize=9)
            ax.set_ylabel("mean return (95% CI)")
    axes[0][0].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(out / "robustness_returns.png", dpi=110)
    plt.close(fig)
    return lines


def comparable(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Rows without the timing columns, sorted: what two executors must agree on."""
    return sorted(
        ({k: v for k, v in r.items() if k not in TIMING} for r in rows),
        key=row_key,
    )
