"""A planning model for any gymnasium environment that keeps its state in ``unwrapped.state``.

It steps a private copy of the environment after loading the state into it: gymnasium's own
Python step, so tens of microseconds a step instead of the compiled models' tens of
nanoseconds.
"""

from __future__ import annotations

from typing import Any, cast

import gymnasium as gym
import numpy as np

from anytime_mcts import Box

from ._gym import as_vector, spaces_of


class GymStepModel:
    """Planning model of ``env_id`` through its state vector (deterministic environments)."""

    def __init__(self, env_id: str) -> None:
        self.env_id = env_id
        self._env: Any = cast(Any, gym.make(env_id).unwrapped)
        self._env.reset(seed=0)
        self._shape = np.shape(self._env.state)
        self.action_space = spaces_of(env_id, self._env.action_space)
        self._dtype = getattr(self._env.action_space, "dtype", np.float32)

    def step(self, state: Any, action: Any) -> tuple[np.ndarray, float, bool]:
        s = as_vector(state, self._shape, self.env_id)
        env = self._env
        env.state = s.copy()
        if hasattr(env, "steps_beyond_terminated"):
            env.steps_beyond_terminated = None  # each call is a fresh step, not a continuation
        if isinstance(self.action_space, Box):
            a: Any = np.array([action], dtype=self._dtype)
        else:
            a = int(action)
        _, reward, terminated, _, _ = env.step(a)
        return np.array(env.state, dtype=np.float64), float(reward), bool(terminated)


def gym_step_model(env_id: str) -> GymStepModel:
    return GymStepModel(env_id)
