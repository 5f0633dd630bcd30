"""Which plant and planning model a gymnasium id gets; users add their own in a few lines."""

from __future__ import annotations

import difflib
import math
import warnings
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import gymnasium as gym

from anytime_mcts import ConfigError, ModelSpec, Plant

from ._gym import GymPlant, control_period_of, vector_state
from .atari import AtariPlant
from .mujoco import MujocoPlant, is_mujoco, mujoco_state, require_mujoco


class SlowModelWarning(UserWarning):
    """A plant is planned with gymnasium's own Python step instead of a fast model."""


@dataclass(frozen=True, slots=True)
class Registration:
    """How to plan for one gymnasium id.

    Attributes:
        model: Builds the planning model (``module:function`` and plain-data kwargs).
        state: Reads the true state from ``env.unwrapped`` as a model state.
        tau_range: Default (tau_min, tau_max), base steps.
        planning: SSPConfig fields suited to the environment.
        python_model: An optional plain-Python twin of ``model``.
        drift_scale: Per state dimension, the difference that counts as 1 when the runtime
            measures how far the plant left a decision's trajectory (model state units);
            None: edges are never cut for drift.
        preempt: The default drift threshold at which an edge is cut (scaled units).
    """

    model: ModelSpec
    state: Callable[[Any], Any] = vector_state
    tau_range: tuple[int, int] = (1, 10)
    planning: dict[str, Any] = field(default_factory=dict)
    python_model: ModelSpec | None = None
    drift_scale: tuple[float, ...] | None = None
    preempt: float | None = None


_REGISTRY: dict[str, Registration] = {}
_warned: set[str] = set()


def register(
    env_id: str,
    model: str | ModelSpec,
    *,
    state: Callable[[Any], Any] = vector_state,
    tau_range: tuple[int, int] = (1, 10),
    planning: dict[str, Any] | None = None,
) -> None:
    """Plan for ``env_id`` with ``model``: a ``"module:function"`` returning the model (or a
    :class:`ModelSpec` with keyword arguments); ``state`` reads the true state from the
    environment's ``unwrapped`` object (default: its ``state`` attribute as a float64 vector).
    """
    spec = ModelSpec(model) if isinstance(model, str) else model
    lo, hi = tau_range
    if not (1 <= lo <= hi):
        raise ConfigError(f"tau_range is {tau_range!r}; allowed: 1 <= tau_min <= tau_max")
    _REGISTRY[env_id] = Registration(spec, state, tau_range, dict(planning or {}))


_REGISTRY["Pendulum-v1"] = Registration(
    ModelSpec("plants.classic:pendulum_model"),
    tau_range=(1, 10),
    planning={"depth": 50, "gamma": 0.99},
    python_model=ModelSpec("plants.classic:pendulum_model_python"),
    drift_scale=(2 * 3.141592653589793, 16.0),  # theta over a turn, theta_dot's range
    preempt=0.005,
)
_REGISTRY["MountainCarContinuous-v0"] = Registration(
    ModelSpec("plants.classic:mountain_car_model"),
    tau_range=(1, 20),
    planning={"depth": 200, "gamma": 1.0, "rollout_hold": 20},
    drift_scale=(1.8, 0.14),  # the ranges of position and velocity
    preempt=0.02,
)


_NEVER = 1e300  # a drift scale that makes a dimension not count

# MuJoCo (the mujoco extra): a control period is the environment's dt (frame skip x
# timestep).

# InvertedPendulum's reward is 1 a step alive. Uniform random forces (the actuator's +-3,
# gear 100) drop the pole within about 4 base steps from any state, so every leaf looked
# alike and the search was blind to the margin left to the +-0.2 rad that ends the
# episode; with no force the pole falls in a time that grows with that margin (simulated
# clock, 30 simulations a step, seeds 0-4 of 1,000 steps: uniform 106, 246, 102, 57, 305
# steps; rest 87, 1,000, 386, 648, 1,000, at the same cost a simulation).
_REGISTRY["InvertedPendulum-v5"] = Registration(
    ModelSpec("plants.mujoco:mujoco_model", {"env_id": "InvertedPendulum-v5", "policy": "rest"}),
    state=mujoco_state,
    tau_range=(1, 5),
    planning={"depth": 50, "gamma": 0.99},
    # (time, cart, pole angle, their velocities, the solver's warm start): the rail, the
    # angle that ends the episode, a velocity range; time and warm start do not count.
    drift_scale=(_NEVER, 2.0, 0.4, 10.0, 10.0, _NEVER, _NEVER),
    preempt=0.01,
)
# Random rollouts drop the double pendulum within a few steps, so every leaf looks lost:
# the model's LQR controller is the rollout policy (20 sims/step, seeds 0-1: 9,349 and
# 9,344 over 1,000 steps; random rollouts: 12 and 9 steps).
_REGISTRY["InvertedDoublePendulum-v5"] = Registration(
    ModelSpec(
        "plants.mujoco:mujoco_model", {"env_id": "InvertedDoublePendulum-v5", "policy": "lqr"}
    ),
    state=mujoco_state,
    tau_range=(1, 2),
    planning={"depth": 20, "gamma": 0.99},
)

# Vector actions (two and six actuators): HOO halves one component of the action at each
# level of a cell, in turn. Reacher's target is reached in about a second (50 steps of
# 20 ms); HalfCheetah's reward is forward speed, so short holds and a short horizon.
_REGISTRY["Reacher-v5"] = Registration(
    ModelSpec("plants.mujoco:mujoco_model", {"env_id": "Reacher-v5", "policy": "rest"}),
    state=mujoco_state,
    tau_range=(1, 4),
    planning={"depth": 20, "gamma": 0.99},
)
_REGISTRY["HalfCheetah-v5"] = Registration(
    ModelSpec("plants.mujoco:mujoco_model", {"env_id": "HalfCheetah-v5"}),
    state=mujoco_state,
    tau_range=(1, 3),
    planning={"depth": 15, "gamma": 0.99},
)


GYM_OPTIONS = (
    "max_episode_steps", "actuator_noise", "model_noise", "params", "model_params", "push",
)  # fmt: skip
MUJOCO_OPTIONS = (*GYM_OPTIONS, "model")
ATARI_OPTIONS = ("frame_skip", "sticky", "model_noise", "max_frames", "full_action_space")


def make(env_id: str, **options: Any) -> Plant:
    """A plant for a gymnasium id.

    ALE ids (``ALE/...``) take ``frame_skip``, ``sticky``, ``max_frames``; other plants take
    ``max_episode_steps``, ``actuator_noise`` and ``params``. Registered ids use their model;
    other environments that keep their state in ``unwrapped.state`` get a generic model
    (with a one-time :class:`SlowModelWarning`).

    Raises:
        ConfigError: ``env_id`` is unknown (the message names close matches), or an option
            is not one the plant takes.
    """
    if env_id not in gym.registry:
        known = sorted({*gym.registry.keys(), *_REGISTRY})
        close = difflib.get_close_matches(env_id, known, n=6, cutoff=0.6)
        close = [c for c in close if buildable(c)][:3]
        hint = f"; did you mean {', '.join(close)}?" if close else ""
        raise ConfigError(f"unknown plant {env_id!r}{hint}")
    atari = env_id.startswith("ALE/")
    allowed = ATARI_OPTIONS if atari else MUJOCO_OPTIONS if is_mujoco(env_id) else GYM_OPTIONS
    unknown = sorted(set(options) - set(allowed))
    if unknown:
        raise ConfigError(
            f"{env_id} has no option {', '.join(map(repr, unknown))}; allowed: {', '.join(allowed)}"
        )
    try:
        if atari:
            return AtariPlant(env_id, **options)
        if is_mujoco(env_id):
            require_mujoco(env_id)
            reg = _REGISTRY.get(env_id) or _mujoco_generic(env_id)
            plant_class: type[GymPlant] = MujocoPlant
        else:
            reg = _REGISTRY.get(env_id) or _generic(env_id)
            plant_class = GymPlant
        return plant_class(
            env_id,
            reg.model,
            reg.state,
            tau_range=reg.tau_range,
            planning=dict(reg.planning),
            python_model_spec=reg.python_model,
            drift_scale=reg.drift_scale,
            preempt=reg.preempt,
            **options,
        )
    except TypeError as err:
        if "unexpected keyword argument" not in str(err):
            raise
        raise ConfigError(f"{env_id}: {err}") from None
    except (gym.error.DependencyNotInstalled, ImportError) as err:
        raise ConfigError(f"{env_id} cannot be made here: {err}") from None


def buildable(env_id: str) -> bool:
    """True when the id's environment can be made here (its optional dependencies, such
    as MuJoCo or jax, are installed)."""
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # deprecated ids warn when made
            gym.make(env_id).close()
    except Exception:  # a missing dependency raises whatever it raises
        return False
    return True


# An unregistered id plans over seconds of plant time, whatever its control period (its
# dt: 8 ms for Hopper-v5, 20 ms for CartPole-v1, 50 ms for Ant-v5, 200 ms for Acrobot-v1):
# a horizon of MuJoCo MPC's default agent horizon, but at least MIN_DEPTH base steps and
# at most an episode; holds of at most a tenth of a second, and of at least the shortest
# period of the registered MuJoCo plants (Reacher-v5's 20 ms), so that every decision
# leaves the worker that long to search for the next.
HORIZON_S = 0.5
MIN_DEPTH = 10
LONGEST_HOLD_S = 0.1
SHORTEST_HOLD_S = 0.02


def time_scale_defaults(
    period: float, episode_steps: int | None = None
) -> tuple[tuple[int, int], dict[str, Any]]:
    """The tau range and planning fields of an unregistered id whose control period is
    ``period`` seconds and whose episodes last at most ``episode_steps`` base steps (None:
    no limit): see :data:`HORIZON_S`, :data:`MIN_DEPTH` and the holds."""
    if not (isinstance(period, int | float) and 0.0 < period < math.inf):
        raise ConfigError(f"period is {period!r}; allowed: a finite number of seconds > 0")
    depth = max(MIN_DEPTH, round(HORIZON_S / period))
    if episode_steps is not None:
        depth = max(1, min(depth, episode_steps))
    tau_max = min(depth, max(1, round(LONGEST_HOLD_S / period)))
    tau_min = min(tau_max, max(1, math.ceil(SHORTEST_HOLD_S / period - 1e-9)))
    return (tau_min, tau_max), {"depth": depth, "gamma": 0.99}


def _period_and_length(env_id: str, probe: Any) -> tuple[float, int | None]:
    """The control period a plant of ``env_id`` reports and the registered episode length."""
    return control_period_of(probe), gym.registry[env_id].max_episode_steps


def _mujoco_generic(env_id: str) -> Registration:
    probe = gym.make(env_id).unwrapped
    try:
        tau_range, planning = time_scale_defaults(*_period_and_length(env_id, probe))
    finally:
        probe.close()
    return Registration(
        ModelSpec("plants.mujoco:mujoco_model", {"env_id": env_id}),
        state=mujoco_state,
        tau_range=tau_range,
        planning=planning,
    )


def _generic(env_id: str) -> Registration:
    probe = gym.make(env_id).unwrapped
    try:
        probe.reset(seed=0)
        has_state = getattr(probe, "state", None) is not None
        tau_range, planning = time_scale_defaults(*_period_and_length(env_id, probe))
    finally:
        probe.close()
    if not has_state:
        raise ConfigError(
            f"no planning model for {env_id!r}: it keeps no state vector in unwrapped.state; "
            "add one with plants.register(env_id, 'module:function', state=...)"
        )
    if env_id not in _warned:
        _warned.add(env_id)
        warnings.warn(
            f"{env_id} has no fast model: planning steps gymnasium's Python env.step through its "
            "state vector, about 10 to 50 us a step instead of well under 1 us",
            SlowModelWarning,
            stacklevel=3,
        )
    return Registration(
        ModelSpec("plants.generic:gym_step_model", {"env_id": env_id}),
        tau_range=tau_range,
        planning=planning,
    )
