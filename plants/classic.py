"""Fast planning models of gymnasium's Pendulum-v1 and MountainCarContinuous-v0.

Each model's ``step_kernel`` reproduces ``env.unwrapped.step`` exactly when the plant sends
float32 actions (the dtype of both action spaces): the same operations in the same
precision, so states and rewards agree bit for bit.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import numba
import numpy as np
from numba import types

from anytime_mcts import Box, ModelError, check_parameters

from ._gym import as_vector

_F32 = np.float32

# gymnasium squares with NumPy's scalar ``**``, which calls the C library's pow and powf; those
# are not always correctly rounded (they can differ from x * x by one ulp), so the model calls
# the same functions to agree bit for bit. The exponent is computed at run time (2 + 0 * x)
# because LLVM would rewrite pow(x, 2.0) with a constant exponent into x * x.
_pow: Any = types.ExternalFunction("pow", types.float64(types.float64, types.float64))
_powf: Any = types.ExternalFunction("powf", types.float32(types.float32, types.float32))


@numba.njit(cache=True, nogil=True)
def pendulum_step(state, action, out, theta):
    """gymnasium Pendulum-v1: state (theta, theta_dot) float64, action torque; ``theta`` holds
    ``3 g / (2 l)`` and ``3 / (m l**2)`` as gymnasium computes them (``_pendulum_terms``)."""
    th = state[0]
    thdot = state[1]
    u = min(max(_F32(action), _F32(-2.0)), _F32(2.0))
    th_n = ((th + np.pi) % (2 * np.pi)) - np.pi
    # 0.001 * u**2 and 3 / (m l**2) * u are float32 in gymnasium (u is float32).
    two = 2.0 + 0.0 * th
    costs = _pow(th_n, two) + 0.1 * _pow(thdot, two) + np.float64(_F32(0.001) * _powf(u, _F32(two)))
    newthdot = thdot + (theta[0] * np.sin(th) + np.float64(_F32(theta[1]) * u)) * 0.05
    newthdot = min(max(newthdot, -8.0), 8.0)
    out[0] = th + newthdot * 0.05
    out[1] = newthdot
    return -costs, False


def _pendulum_terms(m: float, l: float, g: float) -> tuple[float, float]:  # noqa: E741
    """The two terms of Pendulum-v1's step that its parameters enter, in Python floats as
    gymnasium's step computes them: ``3 * g / (2 * l)`` and ``3.0 / (m * l**2)``."""
    return (3 * g / (2 * l), 3.0 / (m * l**2))


@numba.njit(cache=True, nogil=True)
def _round(x, wide):
    return x if wide else np.float64(_F32(x))


@numba.njit(cache=True, nogil=True)
def mountain_car_step(state, action, out, theta):
    """gymnasium MountainCarContinuous-v0: state (position, velocity); ``theta`` holds the
    engine's ``power``.

    gymnasium keeps the state in float32, except right after reset where it is float64; it
    computes in the precision of the state it holds, and so does this kernel (a state that is
    not exactly float32 is taken as that float64 one).
    """
    position = state[0]
    velocity = state[1]
    wide = np.float64(_F32(position)) != position or np.float64(_F32(velocity)) != velocity
    a32 = np.float64(_F32(action))
    cos_term = 0.0025 * np.cos(_round(3.0 * position, wide))
    if a32 > 1.0 or a32 < -1.0:
        # Clipped to the Python floats 1.0 / -1.0: the increment is a float64 expression.
        force = 1.0 if a32 > 1.0 else -1.0
        increment = _round(force * theta[0] - cos_term, wide)
    else:
        # float32 force times the Python float power stays float32, and so does the difference.
        push = np.float64(_F32(a32 * np.float64(_F32(theta[0]))))
        increment = np.float64(_F32(push - np.float64(_F32(cos_term))))
    velocity = _round(velocity + increment, wide)
    if velocity > _round(0.07, wide):
        velocity = _round(0.07, wide)
    if velocity < _round(-0.07, wide):
        velocity = _round(-0.07, wide)
    position = _round(position + velocity, wide)
    if position > _round(0.6, wide):
        position = _round(0.6, wide)
    if position < _round(-1.2, wide):
        position = _round(-1.2, wide)
    if position == _round(-1.2, wide) and velocity < 0.0:
        velocity = 0.0
    terminated = position >= _round(0.45, wide) and velocity >= 0.0
    reward = 100.0 if terminated else 0.0
    reward -= a32**2 * 0.1
    out[0] = np.float64(_F32(position))
    out[1] = np.float64(_F32(velocity))
    return reward, terminated


class _ClassicModel:
    """A compiled model with a vector state and physical parameters (:class:`Refittable`);
    ``step`` is the same kernel called from Python."""

    def __init__(
        self,
        kernel: Any,
        low: float,
        high: float,
        name: str,
        terms: Callable[..., tuple[float, ...]],
        parameters: dict[str, tuple[float, float]],
        values: dict[str, float],
        adapt_default: tuple[str, ...],
    ) -> None:
        self.step_kernel = kernel
        self.state_dim = 2
        self.action_space = Box(low, high)
        self._bounds = low, high
        self.name = name
        self.parameters = parameters
        self.parameter_values = dict(values)
        self.adapt_default = adapt_default
        self._terms = terms
        self.step_params = terms(**values)

    def with_parameters(self, **values: float) -> _ClassicModel:
        new = {**self.parameter_values, **check_parameters(self, values)}
        return _ClassicModel(
            self.step_kernel, *self._bounds, self.name,
            self._terms, self.parameters, new, self.adapt_default,
        )  # fmt: skip

    def step(self, state: Any, action: Any) -> tuple[np.ndarray, float, bool]:
        s = as_vector(state, (2,), self.name)
        a = float(np.asarray(action).reshape(-1)[0]) if np.ndim(action) else float(action)
        if not np.isfinite(a):
            raise ModelError(f"{self.name} action must be finite, got {action!r}")
        out = np.empty(2)
        r, done = self.step_kernel(s, a, out, self.step_params)
        return out, float(r), bool(done)


class PendulumPython:
    """Pendulum-v1 in plain Python floats, state a (theta, theta_dot) tuple.

    A model as a user would write one, for the planner's Python driver (its benchmark and
    examples). It computes the torque terms in float64 where gymnasium rounds them to
    float32, so one step agrees with gymnasium to about 1e-7 rather than bit for bit; the
    compiled :func:`pendulum_model` is the exact one.
    """

    action_space = Box(-2.0, 2.0)

    def step(self, state: tuple[float, float], u: float) -> tuple[tuple[float, float], float, bool]:
        th, thdot = state
        u = min(max(u, -2.0), 2.0)
        th_n = ((th + math.pi) % (2 * math.pi)) - math.pi
        costs = th_n**2 + 0.1 * thdot**2 + 0.001 * u**2
        newthdot = min(max(thdot + (15.0 * math.sin(th) + 3.0 * u) * 0.05, -8.0), 8.0)
        return (th + newthdot * 0.05, newthdot), -costs, False


def pendulum_model_python() -> PendulumPython:
    """The plain-Python planning model of Pendulum-v1."""
    return PendulumPython()


# Bounds of the parameters a fit may move to: an order of magnitude around gymnasium's.
PENDULUM_PARAMETERS = {"m": (0.1, 10.0), "l": (0.1, 10.0), "g": (1.0, 30.0)}
MOUNTAIN_CAR_PARAMETERS = {"power": (0.0001, 0.015)}


def pendulum_model(**values: float) -> _ClassicModel:
    """The planning model of Pendulum-v1 (torque in [-2, 2]); its parameters ``m``, ``l``
    and ``g`` (gymnasium's 1, 1 and 10 unless given). ``adapt="auto"`` fits ``m`` and
    ``g``: the dynamics depend on ``g / l`` and ``m * l**2`` only, so the transitions
    determine any two of the three, not all three."""
    nominal = _ClassicModel(
        pendulum_step, -2.0, 2.0, "Pendulum-v1", _pendulum_terms, PENDULUM_PARAMETERS,
        {"m": 1.0, "l": 1.0, "g": 10.0}, ("m", "g"),
    )  # fmt: skip
    return nominal.with_parameters(**values) if values else nominal


def mountain_car_model(**values: float) -> _ClassicModel:
    """The planning model of MountainCarContinuous-v0 (force in [-1, 1]); its parameter
    ``power`` (gymnasium's 0.0015 unless given)."""
    nominal = _ClassicModel(
        mountain_car_step, -1.0, 1.0, "MountainCarContinuous-v0", _power_terms,
        MOUNTAIN_CAR_PARAMETERS, {"power": 0.0015}, ("power",),
    )  # fmt: skip
    return nominal.with_parameters(**values) if values else nominal


def _power_terms(power: float) -> tuple[float]:
    return (power,)
