"""What the planner needs of a world: step a state with an action, get reward and termination."""

from __future__ import annotations

import math
from typing import Any, Protocol, runtime_checkable

import numpy as np

from ._errors import ConfigError
from ._spaces import ActionSpace, Box


@runtime_checkable
class Model(Protocol):
    """A planning model: state in and state out.

    ``step`` must not change the state it is given. Actions are floats for a :class:`Box` and
    integers for :class:`Discrete`. Any Python object can be a state.

    ``step`` itself is deterministic: it is the nominal prediction. A model is *stochastic*
    in one of two ways, and the planner then widens the sampled next states of every edge
    (``SSPConfig.state_widening_k``):

    - it has an attribute ``action_noise > 0`` (box actions; see :class:`ActionNoise`): the
      planner adds Gaussian noise of that standard deviation, drawn from its own random
      stream, to the action of every base step it simulates, as a plant with actuator noise
      does;
    - it has ``stochastic = True`` and draws its own noise (an emulator's sticky actions):
      the planner passes its random stream as ``rng=`` to ``step``, ``hold`` and
      ``rollout`` (and ``default_rollout``) in the search, and the model draws from it with
      :func:`uniforms` or :func:`normals`. Called
      without ``rng`` (the runtime's prediction) they are the nominal model. Such a model
      runs in Python: it has no ``step_kernel``.

    Two optional methods let a model whose states are costly to load and save (an emulator)
    do many steps per load; the planner uses them when present (:class:`Holding`,
    :class:`RollingOut`):

    - ``hold(state, action, steps, gamma) -> (state, discounted reward, steps run,
      terminated)``: apply one action for ``steps`` base steps, stopping at termination.
    - ``rollout(state, actions, hold, steps, gamma) -> (discounted return, steps run)``: apply
      ``actions`` in turn, each for ``hold`` base steps, ``steps`` in all or until termination.

    A model that knows a good closed-loop policy (a balancing controller, say) may offer it
    as the leaf evaluation (:class:`WithPolicy`): ``default_rollout(state, steps, gamma,
    actions) -> (discounted return, steps run)`` runs it from ``state`` for up to ``steps``
    base steps and writes the action of each step into ``actions``. The Python driver's
    rollouts below the tree then use it instead of uniform random actions (the incumbent
    plan records its actions).
    """

    @property
    def action_space(self) -> ActionSpace: ...

    def step(self, state: Any, action: Any) -> tuple[Any, float, bool]:
        """The next state, the reward of this base step and whether the episode terminated."""
        ...


@runtime_checkable
class CompiledModel(Model, Protocol):
    """A model whose state is a float64 vector and whose step is also a numba kernel.

    ``step_kernel(state, action, out) -> (reward, terminated)`` is an ``@numba.njit`` function
    writing the next state into ``out`` (which may be ``state`` itself); the action is a
    float64 (the action index for discrete spaces). The planner then runs whole simulations
    in compiled code.

    A model with physical parameters (:class:`Refittable`) passes them to its kernel at run
    time, so that a refit model needs no new compile: ``step_kernel(state, action, out,
    theta)`` then takes a fourth argument, the floats the model has as ``step_params``
    (a tuple: the parameters as the kernel uses them, computed by the model).
    """

    @property
    def state_dim(self) -> int: ...

    @property
    def step_kernel(self) -> Any: ...


# Optional capabilities of a model, declared (see :class:`Model`): the planner and the
# runtime's prediction use each one a model has (``isinstance(model, Holding)``).


@runtime_checkable
class Refittable(Protocol):
    """A model whose physical parameters can be refit to the plant (the runtime's
    estimator does; :func:`refit`).

    ``parameters`` names them with their bounds, ``{"m": (0.1, 10.0), ...}``, under the
    names a plant's ``params`` uses for the same quantities; ``parameter_values`` are the
    values in use; ``with_parameters(**values)`` is a copy of the model with some of them
    changed (the others kept). ``adapt_default`` names the ones ``adapt="auto"`` fits:
    the parameters that the transitions determine together (Pendulum's ``m``, ``l`` and
    ``g`` enter its dynamics only as ``g / l`` and ``m * l**2``, so two of them).
    """

    @property
    def parameters(self) -> dict[str, tuple[float, float]]: ...

    @property
    def parameter_values(self) -> dict[str, float]: ...

    @property
    def adapt_default(self) -> tuple[str, ...]: ...

    def with_parameters(self, **values: float) -> Model: ...


def check_parameters(model: Model, values: dict[str, Any]) -> dict[str, float]:
    """``values`` as floats, or a ConfigError naming the first name that is unknown or the
    value that is not a finite number within the parameter's bounds."""
    # getattr, not isinstance(model, Refittable): a protocol's isinstance costs tens of
    # microseconds, and the estimator refits a model for every evaluation of its fit.
    bounds = getattr(model, "parameters", None) or {}
    out = {}
    for name, value in values.items():
        if name not in bounds:
            known = ", ".join(bounds) if bounds else "none"
            raise ConfigError(
                f"{model_name(model)} has no parameter {name!r}; its parameters: {known}"
            )
        lo, hi = bounds[name]
        ok = isinstance(value, int | float) and not isinstance(value, bool)
        if not (ok and math.isfinite(value) and lo <= value <= hi):
            raise ConfigError(
                f"parameter {name} of {model_name(model)} is {value!r}; allowed: a number "
                f"in [{lo:g}, {hi:g}]"
            )
        out[name] = float(value)
    return out


def refit(model: Model, values: dict[str, Any]) -> Model:
    """A copy of ``model`` with the physical parameters ``values`` (checked), its action
    noise kept."""
    checked = check_parameters(model, values)
    if not checked:
        return model
    if isinstance(model, ActionNoise):
        return ActionNoise(refit(model.model, checked), model.action_noise)
    new: Model = model.with_parameters(**checked)  # type: ignore[attr-defined]
    return new


def step_params(model: Model) -> tuple[float, ...]:
    """What a compiled model's kernel takes as ``theta``: its ``step_params`` as a tuple of
    floats (empty for a kernel of three arguments). A tuple, not an array: the compiled
    loops keep its values in registers (an array could alias the state they write, and
    its loads cost a fifth of MountainCar's throughput)."""
    theta = getattr(model, "step_params", None)
    return () if theta is None else tuple(float(x) for x in np.asarray(theta).ravel())


@runtime_checkable
class Holding(Protocol):
    """A model that holds one action for many base steps per call (one load of an emulator's
    state for all of them)."""

    def hold(
        self, state: Any, action: Any, steps: int, gamma: float
    ) -> tuple[Any, float, int, bool]:
        """(state, discounted reward, steps run, terminated), stopping at termination."""
        ...


@runtime_checkable
class RollingOut(Protocol):
    """A model that runs a rollout's actions in one call."""

    def rollout(
        self, state: Any, actions: Any, hold: int, steps: int, gamma: float
    ) -> tuple[float, int]:
        """Each action for ``hold`` base steps, ``steps`` in all or until termination:
        (discounted return, steps run)."""
        ...


@runtime_checkable
class WithPolicy(Protocol):
    """A model that knows a good closed-loop policy, the leaf evaluation of the search."""

    def default_rollout(
        self, state: Any, steps: int, gamma: float, actions: np.ndarray
    ) -> tuple[float, int]:
        """The policy from ``state`` for up to ``steps`` base steps, its actions written into
        ``actions``: (discounted return, steps run)."""
        ...


@runtime_checkable
class RawFrames(Protocol):
    """An emulated model with a bare-emulator reference rate for the benchmarks."""

    def raw_frames(self, frames: int, seed: int = 0) -> int:
        """Run ``frames`` bare frames or physics steps; returns the number run."""
        ...


def same_state(a: Any, b: Any, tolerance: float = 0.0) -> bool:
    """Equal model states; float vectors may differ by ``tolerance`` (max absolute)."""
    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        a, b = np.asarray(a), np.asarray(b)
        if a.shape != b.shape:
            return False
        if tolerance > 0.0:
            return bool(np.max(np.abs(a - b), initial=0.0) <= tolerance)
        return bool(np.array_equal(a, b))
    return bool(a == b)


class ActionNoise:
    """``model`` made stochastic: every simulated base step applies the action plus Gaussian
    noise of standard deviation ``std`` (action units). Everything else is ``model``'s own,
    its ``step`` (deterministic, the nominal prediction) included.

    Raises:
        ConfigError: ``std`` is not a finite number > 0, ``model`` has no box actions, or it
            steps many base steps per call (``hold``/``rollout``) where noise cannot reach.
    """

    def __init__(self, model: Model, std: float) -> None:
        if isinstance(std, bool) or not (isinstance(std, int | float) and 0.0 < std < math.inf):
            raise ConfigError(f"action_noise is {std!r}; allowed: a finite number > 0")
        if not isinstance(model.action_space, Box):
            raise ConfigError(f"action_noise needs box actions; the model has {model.action_space}")
        if isinstance(model, Holding | RollingOut):
            raise ConfigError(
                "action_noise cannot reach a model that steps many base steps per call "
                "(it has hold/rollout)"
            )
        self.model = model
        self.action_noise = float(std)

    def __getattr__(self, name: str) -> Any:
        model = self.__dict__.get("model")
        if model is None:
            raise AttributeError(name)
        return getattr(model, name)

    @property
    def action_space(self) -> ActionSpace:
        return self.model.action_space

    def step(self, state: Any, action: Any) -> tuple[Any, float, bool]:
        return self.model.step(state, action)


def draws_noise(model: Model) -> bool:
    """True for a model that draws its own noise (``stochastic = True``), validated."""
    flag = getattr(model, "stochastic", False)
    if not isinstance(flag, bool):
        raise ConfigError(f"the model's stochastic is {flag!r}; allowed: True or False")
    if flag and isinstance(model, CompiledModel):
        raise ConfigError(
            "a model that draws its own noise (stochastic = True) runs in Python; this one "
            "also has a step_kernel: use action_noise, or drop one of the two"
        )
    return flag


def action_noise(model: Model) -> float:
    """The model's action noise (0.0 for a deterministic model), validated."""
    std = getattr(model, "action_noise", 0.0)
    if isinstance(std, bool) or not (isinstance(std, int | float) and 0.0 <= std < math.inf):
        raise ConfigError(f"the model's action_noise is {std!r}; allowed: a finite number >= 0")
    if std > 0.0 and not isinstance(model.action_space, Box):
        raise ConfigError(f"action_noise needs box actions; the model has {model.action_space}")
    return float(std)


def run_hold(
    step: Any, state: Any, action: Any, steps: int, gamma: float
) -> tuple[Any, float, int, bool]:
    """Apply ``action`` for ``steps`` base steps with ``step(state, action)``, stopping at
    termination: (state, discounted reward, steps run, terminated)."""
    total, disc = 0.0, 1.0
    for t in range(steps):
        state, r, done = step(state, action)
        total += disc * r
        disc *= gamma
        if done:
            return state, total, t + 1, True
    return state, total, steps, False


def hold(
    model: Model, state: Any, action: Any, steps: int, gamma: float = 1.0
) -> tuple[Any, float, int, bool]:
    """``model`` holding ``action`` for ``steps`` base steps, with its own ``hold`` where it
    has one (one load and one save of an emulator's state): (state, discounted reward,
    steps run, terminated)."""
    if isinstance(model, Holding):
        return model.hold(state, action, steps, gamma)
    return run_hold(model.step, state, action, steps, gamma)


def run_rollout(step: Any, state: Any, actions: Any, gamma: float) -> tuple[float, int]:
    """Apply ``actions`` one base step each with ``step(state, action)``, stopping at
    termination: (discounted return, steps run)."""
    total, disc = 0.0, 1.0
    for t, a in enumerate(actions):
        state, r, done = step(state, a)
        total += disc * r
        disc *= gamma
        if done:
            return total, t + 1
    return total, len(actions)


def model_name(model: Any) -> str:
    """A model's name for messages: its ``name`` attribute (a plant id, say), else its
    class's name."""
    name = getattr(model, "name", None)
    return name if isinstance(name, str) and name else type(model).__name__
