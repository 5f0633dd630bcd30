"""The parent's side of the planning workers: :class:`Supervisor` (the channels, the
messages, the merge of candidates, replacement) over :class:`Workers` (the processes of
one planning worker: their start, a warmed-up spare, and the restart policy).

A worker is a spawned process running :func:`~anytime_mcts.runtime._worker.worker_main`; it
sleeps on its own semaphore and sends its traceback down a pipe if it fails. The plant
loop talks to the active one through the channel and replaces it when it dies, up to
``max_restarts`` times in one episode.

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
import functools
import itertools
import multiprocessing
import multiprocessing.spawn
import os
import signal
import threading
import warnings
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from typing import Any

from .._errors import AnytimeMCTSError, ConfigError
from ._channel import (
    CMD_STOP,
    REPLY_DECISION,
    REPLY_OFFER,
    Channel,
    Control,
    Observation,
    Reply,
    spin_then_wait,
)
from ._parallel import merge
from ._telemetry import Telemetry
from ._worker import ALL_WORKERS, WorkerConfig, worker_main

STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)
_EXITED_NOWAIT = os.WEXITED | os.WNOHANG | os.WNOWAIT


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
        are ready: a spare still compiling while the first episode runs would take the
        worker's core away (docs/runtime.md, "Design notes")."""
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
        """The active worker runs: one ``waitid`` that leaves its exit for ``join`` to
        collect (``Process.is_alive`` reaps it, with a ``getpid`` and three frames more: the
        plant loop asks at every tick)."""
        w = self.active
        if w is None:
            return False
        try:
            return os.waitid(os.P_PID, w.process.pid, _EXITED_NOWAIT) is None
        except ChildProcessError:  # collected already
            return False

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


@dataclass(slots=True)
class Link:
    """One planning worker's channel and processes (the active worker, and its spare)."""

    channel: Channel
    workers: Workers
    joining: bool = False  # real clock: a new worker is starting; it takes over once ready
    # Real clock: the reply slot's sequence word when last decoded, and what it held (a
    # tick decodes the slot only when it changed: most ticks find the same reply).
    seen: int = -1
    reply: Reply | None = None


class Supervisor:
    """A controller's planning workers: a :class:`Link` for each, the control messages to
    them, the observations out and the replies in, the merge of several workers'
    candidates, and the replacement of a lost worker.

    Args:
        worker_config: The worker configuration for a worker id, a place among the
            planning workers and their number (``WorkerConfig`` but those three fields).
        planners: Planning workers (one channel each).
        real_clock, sims_per_step: What every control message tells the workers.
        standby, max_restarts: See :class:`RuntimeConfig`.
        warm_state: A state to compile the planner's search on while starting.
        channel_sizes: ``Channel.create``'s sizes (state, action, estimate, plan).
        deterministic: The model is deterministic (how candidates are merged).
        telemetry, clock: Where worker events go, and their time.

    The workers are started (and compiled) together; the constructor returns once they
    are ready. :meth:`stop` stops them and releases the shared memory.
    """

    BEAT = 0.005  # wall seconds: a searching worker beats once a slice (2 ms)

    def __init__(
        self, worker_config: Callable[..., WorkerConfig], planners: int, real_clock: bool,
        sims_per_step: int, standby: bool, max_restarts: int, warm_state: Any,
        channel_sizes: tuple[int, int, int, int], deterministic: bool, telemetry: Telemetry,
        clock: Any,
    ) -> None:  # fmt: skip
        self.links: list[Link] = []
        self.real_clock, self.sims_per_step = real_clock, sims_per_step
        self.deterministic = deterministic
        self.handoffs: list[float] = []  # simulated clock: worker publish to plant read (s)
        self.clock = clock
        ctx = multiprocessing.get_context("spawn")
        ids = itertools.count(1)
        try:
            with stop_signals_held():  # a resource is registered for clean-up once made
                self.to_plant = ctx.Semaphore(0)
                for member in range(planners):
                    channel = Channel.create(*channel_sizes)
                    config_for = functools.partial(
                        _named_config, worker_config, channel.name, member, planners
                    )
                    workers = Workers(
                        ctx, config_for, self.to_plant, warm_state,
                        standby and planners == 1, max_restarts, telemetry, clock,
                        channel.clear_reply, ids,
                    )  # fmt: skip
                    self.links.append(Link(channel, workers))
            for link in self.links:  # every worker starts (compiles) at once
                link.workers.start(wait=False)
            for link in self.links:
                link.workers.await_started()
        except BaseException:
            self.stop(0)
            raise

    @property
    def active(self) -> WorkerProc | None:
        """The (first) worker that plans now."""
        return self.links[0].workers.active if self.links else None

    @property
    def spare(self) -> WorkerProc | None:
        """The warmed-up worker that takes over when the (first) active one is lost."""
        return self.links[0].workers.spare if self.links else None

    @property
    def restarts(self) -> int:
        """Workers replaced since the workers started."""
        return sum(link.workers.restarts for link in self.links)

    def lost(self, link: Link, now: float) -> bool:
        """Real clock, at plant time ``now``: the link's active worker is gone. A worker
        that searched within :attr:`BEAT` (wall seconds) says so in the channel (one read);
        only a quiet one costs a system call (:meth:`Workers.alive`)."""
        quiet = now - link.channel.last_beat > self.BEAT * self.clock.scale
        return quiet and not link.workers.alive()

    def new_episode(self) -> None:
        for link in self.links:
            link.workers.episode_restarts = 0

    # -- messages --------------------------------------------------------------------------

    def control(
        self, command: int, episode: int, seed: int, step: int,
        links: Sequence[Link] | None = None,
    ) -> None:  # fmt: skip
        """Send a command to the active worker of each of ``links`` (default: all)."""
        for link in self.links if links is None else links:
            active = link.workers.active
            assert active is not None
            link.channel.send_control(
                Control(
                    episode=episode, seed=seed, command=command, worker=active.id,
                    real_clock=self.real_clock, sims_per_step=self.sims_per_step, step=step,
                )
            )  # fmt: skip
            active.wake.release()

    def send(self, observation: Observation, packed: tuple[int, bytes] | None = None) -> None:
        """An observation to every worker (the simulated clock wakes them for it);
        ``packed``: its state as the channel carries it, if packed already."""
        for link in self.links:
            link.channel.send_observation(observation, packed)
            if not self.real_clock and link.workers.active is not None:
                link.workers.active.wake.release()

    def send_begun(self, episode: int, time: float) -> None:
        """The plant has every first decision of ``episode``; its step 0 began at ``time``."""
        for link in self.links:
            link.channel.send_begun(episode, time)

    def wait_replies(self, episode: int, step: int) -> list[Reply | None]:
        """Block until every planning worker answers for ``step`` (None for one that
        died)."""
        return [self._wait_reply(link, episode, step) for link in self.links]

    def _wait_reply(self, link: Link, episode: int, step: int) -> Reply | None:
        got: list[Reply] = []
        seen = [-1]  # the reply slot's sequence word when last read

        def ready() -> bool:
            # The spin reads one word until it changes: decoding a reply on every turn
            # makes garbage, whose collection would land in the handoff.
            seq = link.channel.reply.seq
            if seq == seen[0]:
                return False
            seen[0] = seq
            _, r = link.channel.read_reply()
            active = link.workers.active
            if (
                r.episode == episode
                and active is not None
                and r.worker == active.id
                and r.for_step == step
            ):
                got.append(r)
            return bool(got)

        if spin_then_wait(ready, self.to_plant, link.workers.alive):
            self.handoffs.append(self.clock.now() - got[0].time)
            return got[0]
        return None

    def newest_decision(self, link: Link, episode: int, in_force: int) -> tuple[Reply | None, bool]:
        """The worker's newest decision or offer of ``episode``, if it is not the one in
        force, and whether it is new since the last call (its estimate then counts)."""
        fresh = link.channel.reply.seq != link.seen
        if fresh:
            link.seen, link.reply = link.channel.read_reply()
        r = link.reply
        if r is None:
            return None, False
        active = link.workers.active
        ok = (
            r.episode == episode
            and r.kind in (REPLY_DECISION, REPLY_OFFER)
            and r.decision_id != in_force
            and active is not None
            and r.worker == active.id
        )
        return (r, fresh) if ok else (None, False)

    def merged(self, replies: Sequence[Reply]) -> Reply:
        """The decision of several workers' candidates (:func:`~._parallel.merge`). The
        winner's plan (from the end of its edge) goes to every other worker before the
        observation that shows the edge began, so that a worker which re-roots there
        starts from it (``_parallel.seed``)."""
        if len(self.links) == 1:
            return replies[0]
        r = replies[0] if len(replies) == 1 else replies[merge(replies, self.deterministic)]
        if r.plan:
            for link in self.links:
                active = link.workers.active
                if active is not None and active.id != r.worker:
                    link.channel.send_plan(r.decision_id, r.plan)
        return r

    def replace_lost(self, wait: bool = True) -> list[Link]:
        """Every link whose active worker died gets the spare or a new worker (``wait``
        False: without waiting for it to be ready); the links replaced."""
        lost = [link for link in self.links if not link.workers.alive()]
        for link in lost:
            link.workers.replace(wait=wait)
        return lost

    def stop(self, episode: int) -> None:
        """Stop every worker and release the shared memory."""
        stop = Control(
            episode=episode, seed=0, command=CMD_STOP, worker=ALL_WORKERS, real_clock=False,
            sims_per_step=1, step=0,
        )  # fmt: skip
        try:
            for link in self.links:
                link.workers.stop(functools.partial(link.channel.send_control, stop))
        finally:
            for link in self.links:
                link.channel.close()


def _named_config(
    worker_config: Callable[..., WorkerConfig], channel: str, member: int, members: int,
    worker_id: int,
) -> WorkerConfig:  # fmt: skip
    return worker_config(channel=channel, worker_id=worker_id, member=member, members=members)
