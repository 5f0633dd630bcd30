"""Planners and plants that fail on purpose, for the runtime's fault tests."""

from __future__ import annotations

import os
import time
from typing import Any

from anytime_mcts.runtime._protocol import ssp_planner


class _Crashing:
    """SSP-MCTS that raises after ``after`` improve calls, only in its first worker."""

    def __init__(self, inner: Any, after: int, marker: str) -> None:
        self.inner, self.after, self.marker = inner, after, marker

    def __getattr__(self, name: str) -> Any:
        return getattr(self.inner, name)

    @property
    def can_decide(self) -> bool:
        return bool(self.inner.can_decide)

    def improve(self, simulations: Any = None, budget: Any = None) -> int:
        self.after -= 1
        if self.after < 0 and not os.path.exists(self.marker):
            open(self.marker, "w").close()
            raise RuntimeError("planner crashed on purpose")
        return int(self.inner.improve(simulations, budget))


def crashing(model: Any, seed: int, after: int, marker: str, **config: Any) -> _Crashing:
    return _Crashing(ssp_planner(model, seed, **config), after, marker)


class _AlwaysCrashing(_Crashing):
    """SSP-MCTS that raises after ``after`` improve calls in every worker (a model bug)."""

    def improve(self, simulations: Any = None, budget: Any = None) -> int:
        self.after -= 1
        if self.after < 0:
            raise FloatingPointError("the model diverged on purpose")
        return int(self.inner.improve(simulations, budget))


def always_crashing(model: Any, seed: int, after: int, **config: Any) -> _AlwaysCrashing:
    return _AlwaysCrashing(ssp_planner(model, seed, **config), after, "")


class FailingPlant:
    """A plant that raises on its ``fail_at``-th step."""

    def __init__(self, inner: Any, fail_at: int) -> None:
        self.inner, self.fail_at, self.steps = inner, fail_at, 0

    def __getattr__(self, name: str) -> Any:
        return getattr(self.inner, name)

    def step(self, action: Any) -> Any:
        self.steps += 1
        if self.steps == self.fail_at:
            raise ValueError("the plant broke on purpose")
        return self.inner.step(action)


class _Stalling(_Crashing):
    """SSP-MCTS that stops for ``stall`` seconds in every ``every``-th improve call, as a
    worker does that another process keeps from its core; with ``near``, instead in every
    slice that ends less than ``near`` plant seconds from its start (the last before a
    deadline: after what a worker offers for it, before its decision). With ``pace``, an
    expensive model's: every slice takes ``pace`` seconds more and runs one simulation."""

    def __init__(
        self, inner: Any, every: int, stall: float, near: float | None, pace: float
    ) -> None:
        super().__init__(inner, 0, "")
        self.every, self.stall, self.near, self.calls = every, stall, near, 0
        self.pace = pace

    def improve(self, simulations: Any = None, budget: Any = None) -> int:
        self.calls += 1
        if self.near is None:
            stop = self.calls % self.every == 0
        else:
            stop = budget is not None and budget.deadline - budget.clock.now() < self.near
        if stop:
            time.sleep(self.stall)
        if not self.pace or budget is None:
            return int(self.inner.improve(simulations, budget))
        done = int(self.inner.improve(1, budget))
        time.sleep(self.pace)
        return done


def stalling(
    model: Any, seed: int, every: int, stall: float, near: float | None = None,
    pace: float = 0.0, **config: Any,
) -> _Stalling:  # fmt: skip
    return _Stalling(ssp_planner(model, seed, **config), every, stall, near, pace)
