"""Gymnasium environments as plants: the real ``env.step``, the true state as a model state."""

from __future__ import annotations

import difflib
from collections.abc import Callable
from typing import Any

import gymnasium as gym
import numpy as np

from anytime_mcts import Box, ConfigError, Discrete, ModelError
from anytime_mcts.runtime import ModelSpec, StepResult


class GymPlant:
    """A gymnasium environment with a one-dimensional Box or a Discrete action space.

    Args:
        env_id: A registered gymnasium id.
        model_spec: Builds the planning model that mirrors this environment.
        python_model_spec: A plain-Python version of that model, where one exists.
        get_state: Reads the true state from ``env.unwrapped`` as a model state.
        tau_range: Default (tau_min, tau_max) in base steps.
        planning: SSPConfig fields suited to this plant.
        max_episode_steps: Override of the registered time limit (base steps).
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
        python_model_spec: ModelSpec | None = None,
    ) -> None:
        kwargs: dict[str, Any] = {}
        if max_episode_steps is not None:
            kwargs["max_episode_steps"] = max_episode_steps
        self.env = gym.make(env_id, **kwargs)
        self.env_id = env_id
        self.model_spec = model_spec
        self.python_model_spec = python_model_spec
        self._get_state = get_state
        self.tau_range = tau_range
        self.planning = planning
        space = self.env.action_space
        if isinstance(space, gym.spaces.Box) and space.shape == (1,):
            self.action_space: Box | Discrete = Box(float(space.low[0]), float(space.high[0]))
        elif isinstance(space, gym.spaces.Discrete) and space.start == 0:
            self.action_space = Discrete(int(space.n))
        else:
            raise ConfigError(
                f"{env_id} has action space {space}; plants support Box of shape (1,) "
                "and Discrete starting at 0"
            )
        self._gym_space = space
        dt = getattr(self.env.unwrapped, "dt", None)
        fps = self.env.metadata.get("render_fps") or 30
        self.control_period = float(dt) if dt is not None else 1.0 / float(fps)
        self._done = True

    def reset(self, seed: int) -> Any:
        self.env.reset(seed=seed)
        self.env.action_space.seed(seed)
        self._done = False
        return self.state()

    def step(self, action: Any) -> StepResult:
        if self._done:
            raise ModelError(f"{self.env_id}: step after the episode ended; call reset first")
        self.action_space.check(action)
        if isinstance(self.action_space, Box):
            a: Any = np.array([action], dtype=self._gym_space.dtype)
        else:
            a = int(action)
        _, reward, terminated, truncated, _ = self.env.step(a)
        self._done = bool(terminated or truncated)
        return StepResult(float(reward), bool(terminated), bool(truncated))

    def state(self) -> Any:
        return self._get_state(self.env.unwrapped)

    def close(self) -> None:
        self.env.close()


def _vector_state(unwrapped: Any) -> np.ndarray:
    return np.array(unwrapped.state, dtype=np.float64)


_CLASSIC: dict[str, dict[str, Any]] = {
    "Pendulum-v1": {
        "model": ModelSpec("plants.classic:pendulum_model"),
        "python_model": ModelSpec("plants.classic:pendulum_model_python"),
        "tau_range": (1, 10),
        "planning": {"depth": 50, "gamma": 0.99},
    },
    "MountainCarContinuous-v0": {
        "model": ModelSpec("plants.classic:mountain_car_model"),
        "tau_range": (1, 20),
        "planning": {"depth": 200, "gamma": 1.0, "rollout_hold": 20},
    },
}


def make(env_id: str, **options: Any) -> GymPlant:
    """A plant for a gymnasium id; ``options`` go to the plant (e.g. ``max_episode_steps``).

    Raises:
        ConfigError: ``env_id`` is not a plant this package can build; the message names
            close matches.
    """
    spec = _CLASSIC.get(env_id)
    if spec is None:
        known = sorted(_CLASSIC)
        close = difflib.get_close_matches(env_id, [*known, *gym.registry.keys()], n=3)
        hint = f"; did you mean {', '.join(close)}?" if close else ""
        raise ConfigError(f"unknown plant {env_id!r}; available: {', '.join(known)}{hint}")
    return GymPlant(
        env_id,
        spec["model"],
        _vector_state,
        tau_range=spec["tau_range"],
        planning=dict(spec["planning"]),
        python_model_spec=spec.get("python_model"),
        **options,
    )
