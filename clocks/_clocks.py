from __future__ import annotations

import asyncio
import time
from typing import Protocol, runtime_checkable


@runtime_checkable
class Clock(Protocol):
    """Time as the runtime sees it, in seconds of plant time."""

    def now(self) -> float:
        """Current time (seconds)."""
        ...

    def expired(self, deadline: float) -> bool:
        """True once ``now() >= deadline`` (an absolute time in seconds)."""
        ...

    async def sleep_until(self, deadline: float) -> float:
        """Return at ``deadline`` (absolute), no earlier; the lateness in seconds."""
        ...


class RealClock:
    """Monotonic wall time scaled to plant time.

    Args:
        scale: Plant seconds per wall second; 0.25 runs the plant at quarter speed.
        origin: Wall time (``time.monotonic()``) of plant time 0; processes that pass the
            same origin share one clock.
        spin: Wall seconds that :meth:`sleep_until` busy-waits before a deadline, because
            event-loop timers fire up to a millisecond or two late.
    """

    def __init__(self, scale: float = 1.0, origin: float | None = None, spin: float = 0.002):
        if not scale > 0.0:
            raise ValueError(f"scale is {scale!r}; allowed: a number > 0")
        if not spin >= 0.0:
            raise ValueError(f"spin is {spin!r}; allowed: a number >= 0")
        self.scale = scale
        self.origin = time.monotonic() if origin is None else origin
        self.spin = spin

    def now(self) -> float:
        return (time.monotonic() - self.origin) * self.scale

    def expired(self, deadline: float) -> bool:
        return self.now() >= deadline

    def wall_time(self, plant_time: float) -> float:
        """The ``time.monotonic()`` value at which ``now()`` reaches ``plant_time``."""
        return self.origin + plant_time / self.scale

    def block_until(self, deadline: float) -> None:
        """Block the calling thread until :meth:`now` reaches ``deadline`` (plant time)."""
        delay = self.wall_time(deadline) - time.monotonic()
        if delay > 0:
            time.sleep(delay)

    async def sleep_until(self, deadline: float) -> float:
        target = self.wall_time(deadline)
        early = target - time.monotonic() - self.spin
        if early > 0:
            await asyncio.sleep(early)
        while time.monotonic() < target:
            pass
        return self.now() - deadline


class SimulatedClock:
    """Time that advances only with simulations: ``sims_per_unit`` simulations are one second.

    Deterministic: the same simulations give the same times, whatever the machine does.
    """

    def __init__(self, sims_per_unit: float) -> None:
        if not sims_per_unit > 0:
            raise ValueError(f"sims_per_unit is {sims_per_unit!r}; allowed: a number > 0")
        self.sims_per_unit = sims_per_unit
        self._sims = 0
        self._jumped = 0.0

    def charge(self, simulations: int) -> None:
        """Advance time by ``simulations`` simulations."""
        if simulations < 0:
            raise ValueError("time can't go backwards")
        self._sims += simulations

    def now(self) -> float:
        return self._sims / self.sims_per_unit + self._jumped

    def expired(self, deadline: float) -> bool:
        return self.now() >= deadline

    async def sleep_until(self, deadline: float) -> float:
        """Nothing to wait for: time jumps to ``deadline`` if it lies ahead."""
        self._jumped += max(deadline - self.now(), 0.0)
        return 0.0
