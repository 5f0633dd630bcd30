"""The asynchronous runtime: an asyncio plant loop around a :class:`~._controller.Controller`.

The plant loop owns the loop and the :class:`~anytime_mcts.Plant`; the controller
owns the planning (the workers, the shared memory, what a tick does with a decision). With
the real clock the loop ticks against absolute deadlines and never waits for a worker: at
the end of an edge it takes the newest decision, or applies the miss policy. With the
simulated clock it runs in lockstep with the workers, which makes the run the inline run.

Late decisions are re-targeted: a decision that arrives after its edge should have begun
starts at the next decision point, and the worker re-roots its tree from the observations.
"""

from __future__ import annotations

import asyncio
import contextlib
import signal
import threading
import time
from collections.abc import Callable, Iterator
from typing import IO, Any

from clocks import RealClock, SimulatedClock

from .._errors import AnytimeMCTSError
from .._plant import Plant
from ._controller import Controller
from ._protocol import PlannerSpec
from ._results import EpisodeResult
from ._runtime_config import RuntimeConfig
from ._supervisor import STOP_SIGNALS
from ._telemetry import StepRow, Telemetry


@contextlib.contextmanager
def stop_on_signals() -> Iterator[None]:
    """While inside: SIGINT, SIGTERM and SIGHUP raise :class:`Interrupted` in the main
    thread (a setup step, a sweep between cells), so that whatever is running unwinds and
    releases what it holds. :meth:`Runtime.run` has its own handlers and restores these."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def stop(signum: int, frame: Any) -> None:
        raise Interrupted(signum)

    previous = {sig: signal.signal(sig, stop) for sig in STOP_SIGNALS}
    try:
        yield
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)


class Interrupted(AnytimeMCTSError):
    """SIGINT, SIGTERM or SIGHUP stopped the run (the runtime released everything)."""

    def __init__(self, signum: int) -> None:
        super().__init__(f"stopped by {signal.Signals(signum).name}")
        self.signum = signum


class Runtime:
    """Runs episodes of ``plant`` planned by ``planner`` in worker processes (one, or
    ``config.planners``): the asyncio plant loop around a :class:`Controller`.

    ``planner`` None plans with SSP-MCTS fitted to the plant and ``config`` None is
    ``RuntimeConfig()``: the defaults of ``anytime-mcts run`` (:class:`Controller`).

    Use as a context manager: leaving it stops the workers and releases the shared memory,
    whatever happened.
    """

    def __init__(
        self,
        plant: Plant,
        planner: PlannerSpec | None = None,
        config: RuntimeConfig | None = None,
        telemetry: IO[str] | Telemetry | None = None,
        on_step: Callable[[StepRow, Any], None] | None = None,
    ) -> None:
        self.plant = plant
        self.on_step = on_step
        self.controller = Controller(plant, planner, config, telemetry)
        self.planner = self.controller.planner  # None filled in: the plant's default
        self.config = self.controller.config

    # -- one episode -----------------------------------------------------------------------

    async def episode(self, seed: int) -> EpisodeResult:
        """Run one episode; the plant keeps running through worker faults."""
        ctl = self.controller
        real = self.config.clock == "real"
        plant = self.plant
        period = ctl.period
        # Ticks follow wall time, or the simulations: sims_per_step of them are one period.
        clock: RealClock | SimulatedClock = (
            ctl.clock if real else SimulatedClock(self.config.sims_per_step / period)
        )
        state = plant.reset(seed)
        # Time of tick 0: the plant gives the first decision first_wait while it waits
        # (real clock: tick 0 comes then, or as soon as the first decisions came if later).
        start = ctl.begin(seed, state, clock.now() + period * ctl.first_periods)
        t_start = start if real else clock.now()
        k = 0
        next_yield = time.monotonic()
        while True:
            lateness = await clock.sleep_until(t_start + k * period)
            if real:
                ctl.pick_up(k, t_start, lateness)
            result = plant.step(ctl.action)
            k += 1
            done = result.terminated or result.truncated or k == self.config.max_steps
            state_after = plant.state()
            row = ctl.stepped(k, state_after, result.reward, done, t_start + k * period, lateness)
            if self.on_step is not None:
                self.on_step(row, state_after)
            if done:
                return ctl.result(k, result.terminated)
            if isinstance(clock, SimulatedClock):
                ctl.lockstep(k)
                clock.charge(self.config.sims_per_step)
                if time.monotonic() > next_yield:  # lockstep never sleeps: let signal
                    await asyncio.sleep(0)  # handlers run at least every 20 ms
                    next_yield = time.monotonic() + 0.02

    # -- running ---------------------------------------------------------------------------

    def run(self, episodes: int, seed: int) -> list[EpisodeResult]:
        """Run ``episodes`` episodes on the configured event loop, seeds ``seed``, ``seed+1``...

        SIGINT, SIGTERM and SIGHUP (a closed terminal) stop the run within a second; the
        shared memory is released.
        """

        caught: list[int] = []
        previous = {sig: signal.getsignal(sig) for sig in STOP_SIGNALS}

        async def main() -> list[EpisodeResult]:
            loop = asyncio.get_running_loop()
            task = asyncio.current_task()
            assert task is not None

            def stop(signum: int) -> None:
                caught.append(signum)
                task.cancel()

            for sig in STOP_SIGNALS:
                loop.add_signal_handler(sig, stop, sig)
            try:
                return [await self.episode(seed + i) for i in range(episodes)]
            finally:
                for sig in STOP_SIGNALS:
                    loop.remove_signal_handler(sig)
                    # The caller's handlers again (asyncio would leave the defaults).
                    if previous[sig] is not None:  # None: set outside Python, left alone
                        signal.signal(sig, previous[sig])

        try:
            if self.config.loop == "uvloop":
                import uvloop

                return uvloop.run(main())
            return asyncio.run(main())
        except asyncio.CancelledError:
            if caught:
                self.controller.telemetry.event("stopped", signal=signal.Signals(caught[0]).name)
                raise Interrupted(caught[0]) from None
            raise

    def close(self) -> None:
        """Stop every worker and release the shared memory (idempotent)."""
        self.controller.close()

    def __enter__(self) -> Runtime:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
