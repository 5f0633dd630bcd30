"""Action spaces the planner searches over: a 1-D box or a finite set of actions."""

from __future__ import annotations

import math
from dataclasses import dataclass

from ._errors import ConfigError, ModelError


@dataclass(frozen=True, slots=True)
class Box:
    """A continuous scalar action in [low, high] (the model's own units)."""

    low: float
    high: float

    def __post_init__(self) -> None:
        if not (math.isfinite(self.low) and math.isfinite(self.high) and self.low < self.high):
            raise ConfigError(
                f"Box needs finite low < high, got low={self.low!r}, high={self.high!r}"
            )

    def check(self, action: float) -> float:
        a = float(action)
        if not (math.isfinite(a) and self.low <= a <= self.high):
            raise ModelError(f"action {action!r} is outside the box [{self.low}, {self.high}]")
        return a


@dataclass(frozen=True, slots=True)
class Discrete:
    """Actions 0 .. n-1."""

    n: int

    def __post_init__(self) -> None:
        if int(self.n) != self.n or self.n < 1:
            raise ConfigError(f"Discrete needs n >= 1 actions, got n={self.n!r}")

    def check(self, action: float) -> int:
        a = float(action)
        if not (a.is_integer() and 0 <= a < self.n):
            raise ModelError(f"action {action!r} is not one of the integers 0..{self.n - 1}")
        return int(a)


ActionSpace = Box | Discrete
