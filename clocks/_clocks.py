from __future__ import annotations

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


class RealClock:
    """Monotonic wall time scaled to plant time.

    Args:
        scale: Plant seconds per wall second; 0.25 runs the plant at quarter speed.
    """

    def __init__(self, scale: float = 1.0) -> None:
        if not scale > 0.0:
            raise ValueError(f"scale is {scale!r}; allowed: a number > 0")
        self.scale = scale
        self._origin = time.monotonic()

    def now(self) -> float:
        return (time.monotonic() - self._origin) * self.scale

    def expired(self, deadline: float) -> bool:
        return self.now() >= deadline


class SimulatedClock:
    """Time that advances only with simulations: ``sims_per_unit`` simulations are one second.

    Deterministic: the same simulations give the same times, whatever the machine does.
    """

    def __init__(self, sims_per_unit: float) -> None:
        if not sims_per_unit > 0:
            raise ValueError(f"sims_per_unit is {sims_per_unit!r}; allowed: a number > 0")
        self.sims_per_unit = sims_per_unit
        self._sims = 0

    def charge(self, simulations: int) -> None:
        """Advance time by ``simulations`` simulations."""
        if simulations < 0:
            raise ValueError("time can't go backwards")
        self._sims += simulations

    def now(self) -> float:
        return self._sims / self.sims_per_unit

    def expired(self, deadline: float) -> bool:
        return self.now() >= deadline
