"""A planning model for any gymnasium environment that keeps its state in ``unwrapped.state``.

It steps a private copy of the environment after loading the state into it: gymnasium's own
Python step, so tens of microseconds a step instead of the compiled models' tens of
nanoseconds.
"""

from __future__ import annotations

from typing import Any, cast

import gymnasium as gym
import numpy as np

from anytime_mcts import Box, check_parameters

from ._gym import as_vector, decade_bounds, spaces_of


class GymStepModel:
    """Planning model of ``env_id`` through its state vector (deterministic environments).

    Its physical parameters (:class:`anytime_mcts.Refittable`) are the environment's
    non-zero float attributes, the names a plant's ``params`` sets, each within a factor of
    10 of the environment's value. Which of them the transitions determine, and which are
    derived or thresholds, the model cannot know: ``adapt="auto"`` fits none of them, and a
    user names the ones to fit (``--adapt masspole``). An attribute the environment derives
    from others in its constructor (CartPole's ``total_mass``) does not follow a change of
    theirs, for the model as for the plant.
    """

    def __init__(self, env_id: str, **values: float) -> None:
        self.env_id = self.name = env_id
        self._env: Any = cast(Any, gym.make(env_id).unwrapped)
        self._env.reset(seed=0)
        self._shape = np.shape(self._env.state)
        self.action_space = spaces_of(env_id, self._env.action_space)
        self._dtype = getattr(self._env.action_space, "dtype", np.float32)
        nominal = {
            k: v for k, v in vars(self._env).items()
            if isinstance(v, float) and not k.startswith("_") and v != 0.0
        }  # fmt: skip
        self.parameters = decade_bounds(nominal)
        self.adapt_default: tuple[str, ...] = ()
        for k, v in check_parameters(self, values).items():
            setattr(self._env, k, v)
        self.parameter_values = {k: float(getattr(self._env, k)) for k in nominal}

    def with_parameters(self, **values: float) -> GymStepModel:
        return GymStepModel(self.env_id, **{**self.parameter_values, **values})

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


def gym_step_model(env_id: str, **values: float) -> GymStepModel:
    return GymStepModel(env_id, **values)
