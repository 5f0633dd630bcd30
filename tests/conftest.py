"""Small models with known answers, shared by the planner tests."""

from __future__ import annotations

from typing import Any

import numba
import numpy as np
import pytest

from anytime_mcts import Box, Discrete


@pytest.fixture(scope="session", autouse=True)
def compiled_kernels() -> None:
    """The compiled models' kernels in the disk cache before any test, as after a first
    run on the machine (``anytime-mcts compile``, which the install runs too): the workers
    the tests start load them, whichever test comes first."""
    from anytime_mcts.app.cli import main

    assert main(["compile"]) == 0


class BanditModel:
    """One pull, then the episode ends: reward ``means[action]``."""

    def __init__(self, means: list[float]) -> None:
        self.means = means
        self.action_space = Discrete(len(means))

    def step(self, state: Any, action: int) -> tuple[Any, float, bool]:
        return state + 1, self.means[action], True


class HoldModel:
    """A chain: action 1 moves right, action 0 stays. Pressing 0 at position ``goal`` wins 1
    and ends the episode; moving past ``goal`` ends it with nothing. The best first edge is
    "hold 1 for exactly ``goal`` steps"."""

    def __init__(self, goal: int) -> None:
        self.goal = goal
        self.action_space = Discrete(2)

    def step(self, x: int, action: int) -> tuple[int, float, bool]:
        if action == 1:
            return x + 1, 0.0, x + 1 > self.goal
        if x == self.goal:
            return x, 1.0, True
        return x, 0.0, False


@numba.njit(cache=True)
def _peak_step(state, action, out):
    # Reward -(a - 0.3)^2 each step; state counts steps.
    out[0] = state[0] + 1.0
    return -((action - 0.3) ** 2), False


class _KernelModel:
    """A compiled box model on [-1, 1] with a 1-D state; ``step`` calls the kernel."""

    action_space = Box(-1.0, 1.0)
    state_dim = 1
    step_kernel: Any

    def step(self, state: Any, action: float) -> tuple[np.ndarray, float, bool]:
        out = np.empty(1)
        r, done = self.step_kernel(np.asarray(state, np.float64), float(action), out)
        return out, float(r), bool(done)


class PeakModel(_KernelModel):
    """A compiled box model whose best action is a = 0.3 at every step."""

    step_kernel = staticmethod(_peak_step)


@pytest.fixture
def peak_model() -> PeakModel:
    return PeakModel()


@numba.njit(cache=True)
def _dead_zone_step(state, action, out):
    # Actions within 0.3 of zero do nothing; beyond, x moves by the excess. Reward -|x|.
    push = 0.0
    if action > 0.3:
        push = action - 0.3
    elif action < -0.3:
        push = action + 0.3
    x = min(max(state[0] + push, -5.0), 5.0)
    out[0] = x
    return -abs(x), False


class DeadZoneModel(_KernelModel):
    """Stay at x = 0, where any action within 0.3 of zero keeps x still (compiled; reward
    -|x| per step). Without noise, holding such an action for the whole horizon is optimal;
    with noise on the action, x wanders off during a long open-loop hold, and only a
    search that re-decides at the states the noise reaches can steer it back."""

    step_kernel = staticmethod(_dead_zone_step)


class DeadZoneModelPython:
    """:class:`DeadZoneModel` in plain Python (the planner's Python driver)."""

    action_space = Box(-1.0, 1.0)

    def step(self, x: float, a: float) -> tuple[float, float, bool]:
        push = a - 0.3 if a > 0.3 else a + 0.3 if a < -0.3 else 0.0
        x = min(max(x + push, -5.0), 5.0)
        return x, -abs(x), False
