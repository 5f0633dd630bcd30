"""Action spaces the planner searches over: a box (of scalar or vector actions) or a finite
set of actions."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from ._errors import ConfigError, ModelError


@dataclass(frozen=True, slots=True)
class Box:
    """Continuous actions in [low, high] (the model's own units): a scalar action when
    ``low`` and ``high`` are numbers (or sequences of one), a vector of ``dim`` components
    when they are longer sequences (one bound per component; a model then takes float64
    arrays of that shape)."""

    low: float | tuple[float, ...]
    high: float | tuple[float, ...]

    def __post_init__(self) -> None:
        lo, hi = _bounds(self.low), _bounds(self.high)
        if (
            lo is None
            or hi is None
            or len(lo) != len(hi)
            or not lo
            or not all(
                math.isfinite(x) and math.isfinite(y) and x < y
                for x, y in zip(lo, hi, strict=False)
            )
        ):
            raise ConfigError(
                "Box needs finite low < high, numbers or sequences of the same length, got "
                f"low={self.low!r}, high={self.high!r}"
            )
        object.__setattr__(self, "low", lo[0] if len(lo) == 1 else lo)
        object.__setattr__(self, "high", hi[0] if len(hi) == 1 else hi)

    @property
    def dim(self) -> int:
        """Components of an action (1 for a scalar one, the only kind with one)."""
        return 1 if isinstance(self.low, float) else len(self.low)

    @property
    def lows(self) -> np.ndarray:
        """The lower bounds as a float64 array of ``dim`` entries."""
        return np.atleast_1d(np.asarray(self.low, np.float64))

    @property
    def highs(self) -> np.ndarray:
        """The upper bounds as a float64 array of ``dim`` entries."""
        return np.atleast_1d(np.asarray(self.high, np.float64))

    def middle(self) -> float | np.ndarray:
        """The action in the middle of the box."""
        mid = 0.5 * (self.lows + self.highs)
        return float(mid[0]) if self.dim == 1 else mid

    def check(self, action: Any) -> float | np.ndarray:
        """``action`` as the model takes it (a float, or a float64 array of ``dim``
        entries), or a ModelError saying what it was and what the box allows."""
        low, high = self.low, self.high
        if isinstance(low, float) and isinstance(high, float):
            try:
                a = float(action)
            except (TypeError, ValueError):
                a = math.nan
            if not (math.isfinite(a) and low <= a <= high):
                raise ModelError(f"action {action!r} is outside the box [{self.low}, {self.high}]")
            return a
        try:
            v = np.asarray(action, np.float64)
        except (TypeError, ValueError):
            v = np.full(1, math.nan)
        if not (
            v.shape == (self.dim,)
            and np.all(np.isfinite(v))
            and np.all(v >= self.lows)
            and np.all(v <= self.highs)
        ):
            raise ModelError(
                f"action {action!r} is not {self.dim} numbers in the box "
                f"[{self.lows.tolist()}, {self.highs.tolist()}]"
            )
        return v


def _is_number(x: Any) -> bool:
    return isinstance(x, int | float | np.integer | np.floating) and not isinstance(x, bool)


def _bounds(x: Any) -> tuple[float, ...] | None:
    """``x`` (a number or a sequence of numbers) as a tuple of floats; None if neither."""
    if _is_number(x):
        return (float(x),)
    try:
        items = tuple(np.asarray(x, np.float64).reshape(-1).tolist())
    except (TypeError, ValueError):
        return None
    return items if np.ndim(x) == 1 else None


@dataclass(frozen=True, slots=True)
class Discrete:
    """Actions 0 .. n-1."""

    n: int

    def __post_init__(self) -> None:
        if int(self.n) != self.n or self.n < 1:
            raise ConfigError(f"Discrete needs n >= 1 actions, got n={self.n!r}")

    @property
    def dim(self) -> int:
        """Components of an action: one, the index."""
        return 1

    def check(self, action: float) -> int:
        a = float(action)
        if not (a.is_integer() and 0 <= a < self.n):
            raise ModelError(f"action {action!r} is not one of the integers 0..{self.n - 1}")
        return int(a)


ActionSpace = Box | Discrete
