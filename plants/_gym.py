"""Gymnasium environments as plants: the real ``env.step``, the true state as a model state."""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Callable
from typing import Any

import gymnasium as gym
import numpy as np

from anytime_mcts import Box, ConfigError, Discrete, ModelError, ModelSpec, StepResult


def spaces_of(env_id: str, space: Any) -> Box | Discrete:
    """The planner's view of a gymnasium action space, or a ConfigError naming what works."""
    if isinstance(space, gym.spaces.Box) and space.shape == (1,):
        return Box(float(space.low[0]), float(space.high[0]))
    if isinstance(space, gym.spaces.Box) and len(space.shape) == 1 and space.is_bounded():
        return Box(tuple(space.low.tolist()), tuple(space.high.tolist()))
    if isinstance(space, gym.spaces.Discrete) and space.start == 0:
        return Discrete(int(space.n))
    raise ConfigError(
        f"{env_id} has action space {space}; plants support a bounded Box of shape (n,) and "
        "a Discrete starting at 0"
    )


def control_period_of(env: Any) -> float:
    """Seconds of plant time per ``env.step``: the environment's ``dt`` (MuJoCo, Pendulum,
    Acrobot) or ``tau`` (CartPole), else one frame of its render rate (30 fps if none)."""
    unwrapped = env.unwrapped
    period = getattr(unwrapped, "dt", None) or getattr(unwrapped, "tau", None)
    return float(period) if period else 1.0 / float(env.metadata.get("render_fps") or 30)


class GymPlant:
    """A gymnasium environment advanced one base step (one ``env.step``) at a time.

    Args:
        env_id: A registered gymnasium id.
        model_spec: Builds the planning model that mirrors this environment.
        get_state: Reads the true state from ``env.unwrapped`` as a model state.
        tau_range: Default (tau_min, tau_max) in base steps.
        planning: SSPConfig fields suited to this plant.
        max_episode_steps: Override of the registered time limit (base steps).
        actuator_noise: Standard deviation of Gaussian noise added to every continuous action
            before the environment sees it (action units); the model stays noiseless
            unless ``model_noise``.
        model_noise: Hand the actuator noise to the planning model, so that the planner
            plans with it (a stochastic model; see ``anytime_mcts.ActionNoise``).
        params: Attributes of ``env.unwrapped`` to set after construction, to make the plant
            differ from the nominal model (for example ``{"m": 1.3}`` for Pendulum-v1).
        model_params: Physical parameters of the planning model (names as ``params``;
            :func:`anytime_mcts.refit`): given the values of ``params``, the model is the
            plant again (the robustness panel's oracle).
        python_model_spec: A plain-Python version of the model, where one exists.
        drift_scale: Per state dimension, the difference that counts as 1 in the runtime's
            drift measure (model state units); None: edges are never cut for drift.
        preempt: Default drift threshold at which the runtime cuts an edge (scaled units).
        push: One impulse on the plant, ``{"step": k, "delta": [...]}``: right after base
            step ``k`` (0-based) of every episode, ``delta`` is added to the environment's
            state vector (``unwrapped.state``; for Pendulum-v1 ``[0.0, 4.0]`` kicks the
            angular velocity by 4 rad/s). The model knows nothing of it.
    """

    def __init__(
        self,
        env_id: str,
        model_spec: ModelSpec,
        get_state: Callable[[Any], Any],
        *,
        tau_range: tuple[int, int],
        planning: dict[str, Any],
        max_episode_steps: int | None = None,
        actuator_noise: float = 0.0,
        params: dict[str, float] | None = None,
        model_params: dict[str, float] | None = None,
        python_model_spec: ModelSpec | None = None,
        drift_scale: tuple[float, ...] | None = None,
        preempt: float | None = None,
        push: dict[str, Any] | None = None,
        model_noise: bool = False,
    ) -> None:
        kwargs: dict[str, Any] = {}
        if max_episode_steps is not None:
            if isinstance(max_episode_steps, bool) or not (
                isinstance(max_episode_steps, int) and max_episode_steps >= 1
            ):
                raise ConfigError(
                    f"max_episode_steps is {max_episode_steps!r}; allowed: an integer >= 1"
                )
            kwargs["max_episode_steps"] = max_episode_steps
        self.env = gym.make(env_id, **kwargs)
        self.env_id = env_id
        self.model_spec = model_spec
        self.python_model_spec = python_model_spec
        self.drift_scale = drift_scale
        self.preempt = preempt
        self._get_state = get_state
        self.tau_range = tau_range
        self.planning = planning
        self.action_space = spaces_of(env_id, self.env.action_space)
        self._gym_space = self.env.action_space
        number = isinstance(actuator_noise, int | float) and not isinstance(actuator_noise, bool)
        if not (number and actuator_noise >= 0.0 and np.isfinite(actuator_noise)):
            raise ConfigError(f"actuator_noise is {actuator_noise!r}; allowed: a number >= 0")
        if actuator_noise > 0.0 and not isinstance(self.action_space, Box):
            raise ConfigError(
                f"actuator_noise needs continuous actions; {env_id} has {self.action_space}"
            )
        self.actuator_noise = float(actuator_noise)
        if not isinstance(model_noise, bool) or (model_noise and actuator_noise == 0.0):
            raise ConfigError(
                f"model_noise is {model_noise!r}; allowed: true (with actuator_noise > 0) or false"
            )
        if model_noise:
            self.model_spec = self._noisy_model(model_spec, self.actuator_noise)
        if model_params is not None:
            if not isinstance(model_params, dict):
                raise ConfigError(
                    f"model_params is {model_params!r}; allowed: a JSON object of parameter "
                    f"names and numbers, e.g. {self.PARAMS_EXAMPLE}"
                )
            self.model_spec = dataclasses.replace(self.model_spec, parameters=model_params)
            self.model_spec.build()  # a bad name or value is one error, here
        self._set_params({} if params is None else params)
        self._push = self._check_push(push)
        # Exact: nothing the model does not know (the oracle's model knows the parameters).
        truth = {k: float(v) for k, v in (params or {}).items()}
        known = {k: float(v) for k, v in (model_params or {}).items()}
        self.exact = actuator_noise == 0.0 and truth == known and push is None
        self.control_period = control_period_of(self.env)
        self._noise = np.random.default_rng(0)
        self._done = True
        self._steps = 0

    @staticmethod
    def _noisy_model(spec: ModelSpec, std: float) -> ModelSpec:
        """``spec`` made stochastic with actuator noise ``std`` (``model_noise``)."""
        return dataclasses.replace(spec, action_noise=std)

    def _check_push(self, push: dict[str, Any] | None) -> tuple[int, np.ndarray] | None:
        if push is None:
            return None
        state = getattr(self.env.unwrapped, "state", None)
        if state is None and hasattr(self.env.unwrapped, "reset"):
            self.env.reset(seed=0)
            state = getattr(self.env.unwrapped, "state", None)
        dim = None if state is None else np.size(state)
        ok = isinstance(push, dict) and set(push) == {"step", "delta"}
        step = push.get("step") if ok else None
        delta = np.asarray(push.get("delta"), np.float64) if ok else None
        if not (
            dim is not None
            and isinstance(step, int)
            and step >= 0
            and delta is not None
            and delta.shape == (dim,)
            and np.all(np.isfinite(delta))
        ):
            raise ConfigError(
                f"push is {push!r}; allowed: {{'step': an integer >= 0, 'delta': {dim} finite "
                f"numbers}} for a plant with a state vector"
            )
        return step, delta

    PARAMS_EXAMPLE = '{"m": 1.3}'

    def _settable(self) -> dict[str, Callable[[float], None]]:
        """The parameters ``params`` may set, by name, and how to set each."""
        unwrapped = self.env.unwrapped
        names = sorted(
            k for k, v in vars(unwrapped).items() if isinstance(v, float) and not k.startswith("_")
        )
        return {k: functools.partial(setattr, unwrapped, k) for k in names}

    def set_parameter(self, name: str, value: float) -> None:
        """Set one of the parameters ``params`` may set, now, while the plant runs (the
        live page's sliders): the next step runs with it.

        Raises:
            ConfigError: an unknown name or a value that is not a finite number.
        """
        self._set_params({name: value})

    def _set_params(self, params: dict[str, float]) -> None:
        if not isinstance(params, dict) or not all(
            isinstance(v, int | float) and not isinstance(v, bool) and np.isfinite(v)
            for v in params.values()
        ):
            raise ConfigError(
                f"params is {params!r}; allowed: a JSON object of names and finite numbers, "
                f"e.g. {self.PARAMS_EXAMPLE}"
            )
        settable = self._settable()
        for name, value in params.items():
            if name not in settable:
                raise ConfigError(
                    f"{self.env_id} has no parameter {name!r}; settable: {', '.join(settable)}"
                )
            settable[name](float(value))

    @property
    def max_steps(self) -> int | None:
        """The episode's time limit in base steps, if it has one."""
        spec = self.env.spec
        return None if spec is None else spec.max_episode_steps

    def reset(self, seed: int) -> Any:
        self.env.reset(seed=seed)
        self._noise = np.random.default_rng([seed, 0x5EED])
        self._done = False
        self._steps = 0
        return self.state()

    def step(self, action: Any) -> StepResult:
        if self._done:
            raise ModelError(f"{self.env_id}: step after the episode ended; call reset first")
        space = self.action_space
        action = space.check(action)
        if isinstance(space, Box):
            if self.actuator_noise:
                size = space.dim if space.dim > 1 else None
                action = action + self._noise.normal(0.0, self.actuator_noise, size)
            a: Any = np.array(action, dtype=self._gym_space.dtype).reshape(self._gym_space.shape)
        else:
            a = int(action)
        _, reward, terminated, truncated, _ = self.env.step(a)
        if self._push is not None and self._steps == self._push[0]:
            self.kick(self._push[1])
        self._steps += 1
        self._done = bool(terminated or truncated)
        return StepResult(float(reward), bool(terminated), bool(truncated))

    def kick(self, delta: Any) -> None:
        """Add ``delta`` to the environment's state vector now (the ``push`` option's
        impulse, or one from the live page): the next step starts from the moved state.

        Raises:
            ConfigError: the environment has no state vector of ``delta``'s shape, or
                ``delta`` is not finite.
        """
        u: Any = self.env.unwrapped
        state = getattr(u, "state", None)
        delta = np.asarray(delta, np.float64)
        if state is None or delta.shape != np.shape(state) or not np.all(np.isfinite(delta)):
            allowed = f"{np.size(state)} finite numbers" if state is not None else "none"
            raise ConfigError(f"{self.env_id}: a push of {delta.tolist()!r}; allowed: {allowed}")
        u.state = (np.asarray(state, np.float64) + delta).astype(np.asarray(state).dtype)

    def state(self) -> Any:
        return self._get_state(self.env.unwrapped)

    def state_of(self, unwrapped: Any) -> Any:
        """The true state of another environment of this id (its ``unwrapped``), read as
        :meth:`state` reads this plant's."""
        return self._get_state(unwrapped)

    def close(self) -> None:
        self.env.close()


def decade_bounds(nominal: dict[str, float]) -> dict[str, tuple[float, float]]:
    """Bounds of physical parameters within a factor of 10 of their nominal values (none
    of which is 0), for the models that read them from an environment."""
    return {k: (min(v / 10, v * 10), max(v / 10, v * 10)) for k, v in nominal.items()}


def as_vector(state: Any, shape: tuple[int, ...], env_id: str) -> np.ndarray:
    """``state`` as a finite float64 vector of ``shape``, or a ModelError saying what it was."""
    try:
        s = np.asarray(state, dtype=np.float64)
    except (TypeError, ValueError):
        s = None
    if s is None or s.shape != shape or not np.all(np.isfinite(s)):
        raise ModelError(f"{env_id} state must be {shape[0]} finite floats, got {state!r}")
    return s


def vector_state(unwrapped: Any) -> np.ndarray:
    """The ``state`` attribute of a classic-control environment as a float64 vector."""
    return np.array(unwrapped.state, dtype=np.float64)
