"""The runtime's worker processes: their start, a warmed-up spare, and the restart policy.

A worker is a spawned process running :func:`~anytime_mcts.runtime._worker.worker_main`; it
sleeps on its own semaphore and sends its traceback down a pipe if it fails. The plant
loop talks to the active one through the channel and replaces it when it dies, up to
``max_restarts`` times in one episode. Several planning workers have a :class:`Workers`
each.

A worker does not import the caller's main module. ``multiprocessing``'s spawn runs the
parent's ``__main__`` again in every child (as ``__mp_main__``), which is why its users
guard their scripts with ``if __name__ == "__main__":``; a worker needs only its own
module, the caller's import path (``sys.path``) and its folder, so a script without the
guard, ``python -``, a notebook and the interactive interpreter can all open a runtime.
A planner or model factory in the caller's main module is therefore refused in the parent
(:func:`check_importable`).
"""

from __future__ import annotations

import contextlib
import itertools
import multiprocessing.spawn
import signal
import threading
import warnings
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import Any

from .._errors import AnytimeMCTSError, ConfigError
from ._telemetry import Telemetry
from ._worker import WorkerConfig, worker_main

STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)


@contextlib.contextmanager
def stop_signals_held() -> Iterator[None]:
    """A stop signal that arrives inside is delivered when the block ends. A worker whose
    start is cut between its exec and the parent's write of its arguments reads an empty
    pipe and prints a traceback of its own; a semaphore cut between its registration with
    the resource tracker and its finalizer is reported as leaked at exit."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    caught: list[int] = []
    previous = {sig: signal.signal(sig, lambda s, _: caught.append(s)) for sig in STOP_SIGNALS}
    try:
        yield
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
        if caught:
            signal.raise_signal(caught[0])


_spawning = threading.local()  # this thread is starting a worker (see _preparation_data)
_stdlib_preparation_data = multiprocessing.spawn.get_preparation_data


def _preparation_data(name: str) -> dict[str, Any]:
    """What a spawned child sets up before it runs its target: for a worker this thread
    starts, everything but the parent's main module (its path or module name), so that the
    child does not run the caller's script again. Other processes are left as they are."""
    data: dict[str, Any] = _stdlib_preparation_data(name)
    if getattr(_spawning, "worker", False):
        data.pop("init_main_from_path", None)
        data.pop("init_main_from_name", None)
    return data


multiprocessing.spawn.get_preparation_data = _preparation_data


def check_importable(factory: str, what: str) -> None:
    """A ConfigError when ``factory`` (``module:function``) lives in the caller's main
    module, which the workers do not import."""
    module = factory.partition(":")[0]
    if module in ("__main__", "__mp_main__"):
        name = factory.partition(":")[2] or "function"
        raise ConfigError(
            f"{what} factory {factory!r} is in the script being run, which worker processes "
            f"do not import; move {name} to a module of its own (e.g. my_{what}.py beside "
            f"the script) and name it 'my_{what}:{name}'"
        )


def _last_line(text: str) -> str:
    """The last line of a traceback: the exception and its message."""
    lines = [line for line in text.strip().splitlines() if line.strip()]
    return lines[-1].strip() if lines else ""


class WorkerLost(AnytimeMCTSError):
    """No worker could be started to continue the run, or workers failed more often in one
    episode than ``RuntimeConfig.max_restarts`` allows. ``worker_traceback`` is the last
    failed worker's traceback (empty when it died without one, e.g. killed)."""

    def __init__(self, message: str, worker_traceback: str = "") -> None:
        super().__init__(message)
        self.worker_traceback = worker_traceback


@dataclass
class WorkerProc:
    id: int
    process: Any
    ready: Any  # set once the worker has built and compiled its planner
    wake: Any  # the worker sleeps on it; the plant posts it after each message
    errors: Any  # receives the worker's traceback if it fails

    def error(self) -> str:
        """The worker's traceback, if it sent one before it died."""
        with contextlib.suppress(EOFError, OSError):
            if self.errors.poll():
                return str(self.errors.recv())
        return ""


class Workers:
    """The active worker, the spare, and what it takes to start and replace them.

    Args:
        ctx: The multiprocessing context (spawn).
        config_for: The worker configuration for a worker id.
        to_plant: The semaphore on which workers wake the plant loop.
        warm_state: A state to compile the planner's search on while starting.
        standby: Keep a warmed-up spare.
        max_restarts: Workers lost in one episode before :class:`WorkerLost`.
        telemetry, clock: Where worker events go, and their time.
        clear_reply: Resets the reply slot once its writer is dead.
        ids: Worker ids (shared by the planning workers of one runtime: ids never repeat).
    """

    def __init__(
        self, ctx: Any, config_for: Callable[[int], WorkerConfig], to_plant: Any,
        warm_state: Any, standby: bool, max_restarts: int, telemetry: Telemetry, clock: Any,
        clear_reply: Callable[[], None], ids: Iterator[int] | None = None,
    ) -> None:  # fmt: skip
        self._ctx = ctx
        self._config_for = config_for
        self.to_plant = to_plant
        self._warm_state = warm_state
        self._standby = standby
        self._max_restarts = max_restarts
        self.telemetry = telemetry
        self.clock = clock
        self._clear_reply = clear_reply
        self._ids = itertools.count(1) if ids is None else ids
        self.active: WorkerProc | None = None
        self.spare: WorkerProc | None = None
        self.restarts = 0
        self.episode_restarts = 0

    def start(self, wait: bool = True) -> None:
        """The first worker and the spare, started together, and (``wait``) wait until both
        are ready: a spare still compiling while the first episode runs takes the worker's
        core away (Reacher-v5, real clock: a decision 2.2 ms past its deadline and a miss
        in the first episode of one run in three; none with the spare ready first)."""
        self.active = self.spawn()
        if self._standby:
            self.spare = self.spawn()
        if wait:
            self.await_started()

    def await_started(self) -> None:
        """Wait until the workers :meth:`start` started are ready."""
        for w in (self.active, self.spare):
            if w is not None:
                self.await_ready(w)

    def spawn(self) -> WorkerProc:
        """Start a worker (it builds its model and planner; see :meth:`await_ready`)."""
        wid = next(self._ids)
        cfg = self._config_for(wid)
        proc = errors = None
        try:
            with stop_signals_held():
                ready, wake = self._ctx.Event(), self._ctx.Semaphore(0)
                errors, errors_in = self._ctx.Pipe(duplex=False)
                proc = self._ctx.Process(
                    target=worker_main,
                    args=(cfg, wake, self.to_plant, ready, self._warm_state, errors_in),
                    name=f"anytime-mcts-worker-{wid}",
                    daemon=True,
                )
                _spawning.worker = True
                try:
                    proc.start()
                finally:
                    _spawning.worker = False
                    errors_in.close()
        except BaseException:  # e.g. a signal held during the start: nobody else knows of it
            if proc is not None and proc.pid is not None:
                proc.kill()
                proc.join()
            if errors is not None:
                errors.close()
            raise
        return WorkerProc(wid, proc, ready, wake, errors)

    def await_ready(self, w: WorkerProc) -> None:
        """Wait while the worker builds its model and compiles its planner."""
        while not w.ready.wait(0.05):
            if not w.process.is_alive():
                w.process.join(timeout=1.0)
                tb = w.error()
                raise WorkerLost(
                    f"worker {w.id} exited with code {w.process.exitcode} while starting"
                    + (f": {_last_line(tb)}" if tb else ""),
                    tb,
                )

    def replace(self, wait: bool = True) -> WorkerProc:
        """The active worker is gone: promote the spare (or start one) and order another,
        unless this episode has lost ``max_restarts`` workers already. ``wait`` False (the
        real clock, which must keep ticking) returns before the new worker is ready."""
        dead = self.active
        assert dead is not None
        dead.process.join(timeout=1.0)
        if not dead.process.is_alive():  # its reply slot is the plant's to reset now
            self._clear_reply()
        tb = dead.error()
        dead.errors.close()
        self.restarts += 1
        self.episode_restarts += 1
        self.telemetry.event(
            "worker_lost", worker=dead.id, exitcode=dead.process.exitcode,
            error=_last_line(tb), time=self.clock.now(),
        )  # fmt: skip
        cause = f": {_last_line(tb)}" if tb else f" (exit code {dead.process.exitcode})"
        if self.episode_restarts > self._max_restarts:
            raise WorkerLost(
                f"the worker failed {self.episode_restarts} times in one episode "
                f"(max_restarts {self._max_restarts}); last{cause}",
                tb,
            )
        warnings.warn(
            f"worker {dead.id} failed{cause}; replaced ({self.episode_restarts} of at most "
            f"{self._max_restarts} in this episode)",
            RuntimeWarning,
            stacklevel=2,
        )
        if self.spare is not None and self.spare.process.is_alive():
            new, self.spare = self.spare, None
        else:
            new = self.spawn()
        if wait:
            self.await_ready(new)
        self.active = new
        if self._standby:
            self.spare = self.spawn()
        self.telemetry.event("worker_started", worker=new.id, time=self.clock.now())
        return new

    def alive(self) -> bool:
        return self.active is not None and self.active.process.is_alive()

    def stop(self, send_stop: Callable[[], None]) -> None:
        """Ask every worker to stop (``send_stop`` posts the command), wake them, and kill
        those still alive after half a second."""
        procs = [w for w in (self.active, self.spare) if w is not None]
        with contextlib.suppress(Exception):
            send_stop()
            for w in procs:
                w.wake.release()
        for w in procs:
            w.process.join(timeout=0.5)
            if w.process.is_alive():
                w.process.kill()
                w.process.join(timeout=0.5)
            w.errors.close()
