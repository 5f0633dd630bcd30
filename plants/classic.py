"""Fast planning models of gymnasium's Pendulum-v1 and MountainCarContinuous-v0.

Each model's ``step_kernel`` reproduces ``env.unwrapped.step`` exactly when the plant sends
float32 actions (the dtype of both action spaces): the same operations in the same
precision, so states and rewards agree bit for bit.
"""

from __future__ import annotations

from typing import Any

import numba
import numpy as np

from anytime_mcts import Box, ModelError

_F32 = np.float32


@numba.njit(cache=True, nogil=True)
def pendulum_step(state, action, out):  # type: ignore[no-untyped-def]
    """gymnasium Pendulum-v1 (g = 10): state (theta, theta_dot) float64, action torque."""
    th = state[0]
    thdot = state[1]
    u = min(max(_F32(action), _F32(-2.0)), _F32(2.0))
    th_n = ((th + np.pi) % (2 * np.pi)) - np.pi
    # 0.001 * u**2 and 3 / (m l**2) * u are float32 products in gymnasium (u is float32).
    costs = th_n**2 + 0.1 * thdot**2 + np.float64(_F32(0.001) * (u * u))
    newthdot = thdot + (15.0 * np.sin(th) + np.float64(_F32(3.0) * u)) * 0.05
    newthdot = min(max(newthdot, -8.0), 8.0)
    out[0] = th + newthdot * 0.05
    out[1] = newthdot
    return -costs, False


@numba.njit(cache=True, nogil=True)
def mountain_car_step(state, action, out):  # type: ignore[no-untyped-def]
    """gymnasium MountainCarContinuous-v0: state (position, velocity) held as float32 values."""
    position = _F32(state[0])
    velocity = _F32(state[1])
    a32 = _F32(action)
    cos_term = 0.0025 * np.cos(np.float64(_F32(3.0) * position))
    if a32 > _F32(1.0) or a32 < _F32(-1.0):
        # gymnasium clips to the Python floats -1.0 / 1.0 and stays in float64 here.
        force = 1.0 if a32 > _F32(1.0) else -1.0
        velocity = _F32(velocity + _F32(force * 0.0015 - cos_term))
    else:
        velocity = _F32(velocity + _F32(_F32(a32 * _F32(0.0015)) - _F32(cos_term)))
    if velocity > _F32(0.07):
        velocity = _F32(0.07)
    if velocity < _F32(-0.07):
        velocity = _F32(-0.07)
    position = _F32(position + velocity)
    if position > _F32(0.6):
        position = _F32(0.6)
    if position < _F32(-1.2):
        position = _F32(-1.2)
    if position == _F32(-1.2) and velocity < _F32(0.0):
        velocity = _F32(0.0)
    terminated = position >= _F32(0.45) and velocity >= _F32(0.0)
    reward = 100.0 if terminated else 0.0
    reward -= np.float64(a32) ** 2 * 0.1
    out[0] = position
    out[1] = velocity
    return reward, terminated


class _ClassicModel:
    """A compiled model with a vector state; ``step`` is the same kernel called from Python."""

    def __init__(self, kernel: Any, low: float, high: float, name: str) -> None:
        self.step_kernel = kernel
        self.state_dim = 2
        self.action_space = Box(low, high)
        self.name = name

    def step(self, state: Any, action: Any) -> tuple[np.ndarray, float, bool]:
        s = np.asarray(state, dtype=np.float64)
        if s.shape != (2,) or not np.all(np.isfinite(s)):
            raise ModelError(f"{self.name} state must be 2 finite floats, got {state!r}")
        a = float(np.asarray(action).reshape(-1)[0]) if np.ndim(action) else float(action)
        if not np.isfinite(a):
            raise ModelError(f"{self.name} action must be finite, got {action!r}")
        out = np.empty(2)
        r, done = self.step_kernel(s, a, out)
        return out, float(r), bool(done)


def pendulum_model() -> _ClassicModel:
    """The planning model of Pendulum-v1 (torque in [-2, 2])."""
    return _ClassicModel(pendulum_step, -2.0, 2.0, "Pendulum-v1")


def mountain_car_model() -> _ClassicModel:
    """The planning model of MountainCarContinuous-v0 (force in [-1, 1])."""
    return _ClassicModel(mountain_car_step, -1.0, 1.0, "MountainCarContinuous-v0")
