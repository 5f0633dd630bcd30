"""Where the cells run: a local pool of processes or a Ray cluster (with the project's wheel),
and the sweep that feeds them and resumes."""

from __future__ import annotations

import dataclasses
import json
import os
import pathlib
import signal
from collections.abc import Callable
from typing import Any

from ..._errors import ConfigError
from ...runtime import Interrupted, stop_on_signals
from .cells import run_cell
from .presets import SweepCell, robustness_cells, row_key, sweep_preset
from .report import report
from .store import ROBUST_COLUMNS, ResultsFile, provenance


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
    from ...runtime import die_with_parent

    signal.signal(signal.SIGINT, signal.SIG_IGN)
    die_with_parent()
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
