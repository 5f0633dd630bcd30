"""gymnasium's MuJoCo environments as plants, and planning models on MuJoCo's own state API.

The state is MuJoCo's full physics state and the solver's warm start (``mj_getState`` with
``mjSTATE_FULLPHYSICS | mjSTATE_WARMSTART``: time, qpos, qvel, act, plugin state,
qacc_warmstart) as a float64 vector, so a model in another process rebuilds the plant's
physics from it exactly.

:class:`MujocoModel` steps a private copy of the environment from that state: one
``mj_step`` call per base step, with the reward and termination of gymnasium's source
(written out for the ids in :data:`NATIVE`, the environment's own ``step`` for the others).

MuJoCo is an optional dependency: ``pip install 'anytime-mcts[mujoco]'``.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import sys
import warnings
from collections.abc import Callable
from typing import Any, cast

import gymnasium as gym
import numpy as np

from anytime_mcts import Box, ConfigError, ModelError, ModelSpec, check_parameters, normals

from ._gym import GymPlant, as_vector, spaces_of

# Imported by require_mujoco, not here: `import mujoco` runs glfw's version probe in a child
# process, and `import plants` must not start processes for users who never touch MuJoCo.
mujoco: Any = None


class MujocoWarning(UserWarning):
    """A warning of MuJoCo's own (e.g. a deprecated attribute in an environment's XML)."""


# Deprecations in gymnasium's own XML files, not shown: the plant and the model load the
# same file, and the attribute still takes effect (HalfCheetah's settotalmass="14": the
# compiled model's masses add up to 14).
_UPSTREAM = ("compiler attribute 'settotalmass' is deprecated",)
_shown: set[str] = set()  # every other warning once per process


def _warn(message: str) -> None:
    text = f"MuJoCo: {message.strip()}"
    if text in _shown or any(known in text for known in _UPSTREAM):
        return
    _shown.add(text)
    try:
        warnings.warn(text, MujocoWarning, stacklevel=2)
    except Exception:  # warnings made errors (-W error): MuJoCo aborts if its callback raises
        print(text, file=sys.stderr)


INSTALL_HINT = "MuJoCo plants need the mujoco extra: pip install 'anytime-mcts[mujoco]'"

# The constraint solver starts from the last step's accelerations (the warm start), so two
# datas with equal physics states but different histories can step apart by a few ulps once
# a joint limit is active: the warm start is part of the state. Set by require_mujoco.
STATE_SPEC = 0


def require_mujoco(env_id: str) -> None:
    """Import MuJoCo (once), or say which extra to install."""
    global mujoco, STATE_SPEC
    if mujoco is not None:
        return
    try:
        import mujoco as module
    except ImportError:
        raise ConfigError(f"{env_id}: {INSTALL_HINT}") from None
    # MuJoCo's default handler prints and appends to MUJOCO_LOG.TXT in the working
    # directory: a file left behind in the user's folder. Its warnings become Python's.
    module.set_mju_user_warning(_warn)
    STATE_SPEC = int(module.mjtState.mjSTATE_FULLPHYSICS) | int(module.mjtState.mjSTATE_WARMSTART)
    mujoco = module


def is_mujoco(env_id: str) -> bool:
    """True for ids whose environment is one of gymnasium's MuJoCo environments."""
    spec = gym.registry.get(env_id)
    entry = getattr(spec, "entry_point", "")
    return isinstance(entry, str) and entry.startswith("gymnasium.envs.mujoco")


def full_state(model: Any, data: Any) -> np.ndarray:
    """MuJoCo's full physics state and warm start of ``data`` as a new float64 vector."""
    out = np.empty(mujoco.mj_stateSize(model, STATE_SPEC))
    mujoco.mj_getState(model, data, out, STATE_SPEC)
    return out


# -- base steps, from gymnasium's source -----------------------------------------------------
# Each makes the base step of one id: (env, data) -> step(ctrl) -> (reward, terminated),
# where ctrl is the action as the plant sends env.step (the action space's dtype) and the
# step sets data.ctrl, runs mj_step for the frame skip and computes the id's terms.
# Python floats square with the C library's pow, as NumPy's float64 scalars do.

BaseStep = Callable[[Any], tuple[float, bool]]


def _physics(env: Any, data: Any) -> Callable[[Any], None]:
    """MujocoEnv.do_simulation: ctrl in, mj_step for the frame skip (gymnasium then calls
    mj_rnePostConstraint, for contact forces that none of these terms reads)."""
    model, ctrl, skip = env.model, data.ctrl, int(env.frame_skip)

    def run(u: Any) -> None:
        ctrl[:] = u
        mujoco.mj_step(model, data, skip)

    return run


def _inverted_pendulum(env: Any, data: Any) -> BaseStep:
    # inverted_pendulum_v5.py: obs = (qpos, qvel); terminated = not all finite or
    # |obs[1]| > 0.2; reward = int(not terminated)
    qpos, qvel = data.qpos, data.qvel  # views into the data, read after every mj_step
    physics = _physics(env, data)

    def step(u: Any) -> tuple[float, bool]:
        physics(u)
        obs = qpos.tolist() + qvel.tolist()
        terminated = not all(map(math.isfinite, obs)) or abs(obs[1]) > 0.2
        return float(not terminated), terminated

    return step


def _inverted_double_pendulum(env: Any, data: Any) -> BaseStep:
    # inverted_double_pendulum_v5.py: x, _, y = site_xpos[0] (after mj_step with RK4: the
    # kinematics of its last stage, which only the data holds); terminated = y <= 1;
    # reward = healthy_reward * alive - (0.01 x^2 + (y - 2)^2) - (1e-3 v1^2 + 5e-3 v2^2).
    site, qvel, healthy = data.site_xpos, data.qvel, env._healthy_reward
    physics = _physics(env, data)

    def step(u: Any) -> tuple[float, bool]:
        physics(u)
        x, _, y = site[0].tolist()
        _, v1, v2 = qvel.tolist()
        terminated = y <= 1
        dist_penalty = 0.01 * x**2 + (y - 2) ** 2
        vel_penalty = 1e-3 * v1**2 + 5e-3 * v2**2
        alive_bonus = healthy * int(not terminated)
        return alive_bonus - dist_penalty - vel_penalty, terminated

    return step


def _reacher(env: Any, data: Any) -> BaseStep:
    # reacher_v5.py: after do_simulation, vec = body_com(fingertip) - body_com(target);
    # reward = -|vec| * reward_dist_weight - sum(action^2) * reward_control_weight (the
    # action as env.step got it: float32 sums); never terminates.
    tip, target = data.body("fingertip").xpos, data.body("target").xpos
    w_dist, w_ctrl = env._reward_dist_weight, env._reward_control_weight
    physics = _physics(env, data)

    def step(u: Any) -> tuple[float, bool]:
        physics(u)
        reward_dist = -np.linalg.norm(tip - target) * w_dist
        reward_ctrl = -np.square(u).sum() * w_ctrl
        return float(reward_dist + reward_ctrl), False

    return step


# Ids whose reward and termination are functions of qpos and the action alone: their terms
# are written once for many base steps, (qpos (n+1, nq): before and after each base step,
# ctrl (n, nu) as env.step got it) -> (rewards (n,), terminated (n,)), so that a rollout runs
# its physics in one mujoco.rollout call and its rewards in a few NumPy operations.

Terms = Callable[[np.ndarray, np.ndarray], tuple[np.ndarray, np.ndarray]]


def _half_cheetah_terms(env: Any) -> Terms:
    # half_cheetah_v5.py: x_velocity = (qpos[0] after - before) / dt; reward =
    # forward_reward_weight * x_velocity - ctrl_cost_weight * sum(action^2) (float32 sums);
    # never terminates.
    dt, w_fwd, w_ctrl = env.dt, env._forward_reward_weight, env._ctrl_cost_weight

    def terms(qpos: np.ndarray, ctrl: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        x = qpos[:, 0]
        rewards = w_fwd * ((x[1:] - x[:-1]) / dt) - w_ctrl * np.sum(np.square(ctrl), axis=1)
        return rewards, np.zeros(len(ctrl), bool)

    return terms


def _walker2d_terms(env: Any) -> Terms:
    # walker2d_v5.py: x_velocity as HalfCheetah's; healthy = min_z < z < max_z and
    # min_angle < angle < max_angle for (z, angle) = qpos[1:3] after the step; reward =
    # (forward_reward_weight * x_velocity + healthy * healthy_reward) - ctrl_cost_weight *
    # sum(action^2) (float32 sums); terminated = not healthy (terminate_when_unhealthy).
    dt, w_fwd, w_ctrl = env.dt, env._forward_reward_weight, env._ctrl_cost_weight
    (z_lo, z_hi), (a_lo, a_hi) = env._healthy_z_range, env._healthy_angle_range
    alive, stop = env._healthy_reward, bool(env._terminate_when_unhealthy)

    def terms(qpos: np.ndarray, ctrl: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        x, z, angle = qpos[:, 0], qpos[1:, 1], qpos[1:, 2]
        healthy = (z_lo < z) & (z < z_hi) & (a_lo < angle) & (angle < a_hi)
        forward = w_fwd * ((x[1:] - x[:-1]) / dt)
        rewards = (forward + healthy * alive) - w_ctrl * np.sum(np.square(ctrl), axis=1)
        return rewards, ~healthy if stop else np.zeros(len(ctrl), bool)

    return terms


TERMS: dict[str, Callable[[Any], Terms]] = {
    "HalfCheetah-v5": _half_cheetah_terms,
    "Walker2d-v5": _walker2d_terms,
}
"""Ids whose terms are functions of qpos and the action (a rollout in one MuJoCo call)."""


def _from_terms(make_terms: Callable[[Any], Terms]) -> Callable[[Any, Any], BaseStep]:
    """The base step of an id of :data:`TERMS`: its physics, then its terms of one step."""

    def native(env: Any, data: Any) -> BaseStep:
        qpos, terms, physics = data.qpos, make_terms(env), _physics(env, data)

        def step(u: Any) -> tuple[float, bool]:
            before = qpos.copy()
            physics(u)
            rewards, terminated = terms(np.stack((before, qpos)), np.reshape(u, (1, -1)))
            return float(rewards[0]), bool(terminated[0])

        return step

    return native


NATIVE: dict[str, Callable[[Any, Any], BaseStep]] = {
    "InvertedPendulum-v5": _inverted_pendulum,
    "InvertedDoublePendulum-v5": _inverted_double_pendulum,
    "Reacher-v5": _reacher,
    **{env_id: _from_terms(terms) for env_id, terms in TERMS.items()},
}
"""Ids whose base step is written out here (read from gymnasium's source), so a base step
is one ``mj_step`` call and a few reads; others call the environment's ``step``."""


# -- the model -------------------------------------------------------------------------------


# The fields of an MjModel that plants' ``params`` and models' parameters set, by kind:
# "<field>:<body name>", "<field>:<joint name>" (its first dof), "<field>:<actuator name>"
# (the gear's first component).
FIELDS: dict[str, str] = {
    "body_mass": "body",
    "dof_damping": "joint",
    "dof_armature": "joint",
    "actuator_gear": "actuator",
}

# What adapt="auto" fits on each id (the masses of the moving links), under the names of
# the plant's params; the other settable fields are declared and fit when named.
ADAPT_DEFAULT: dict[str, tuple[str, ...]] = {
    "InvertedPendulum-v5": ("body_mass:pole",),
    "InvertedDoublePendulum-v5": ("body_mass:pole", "body_mass:pole2"),
    "Reacher-v5": ("body_mass:body0", "body_mass:body1"),
    "HalfCheetah-v5": ("body_mass:torso",),
}


def model_fields(model: Any) -> dict[str, tuple[np.ndarray, Any]]:
    """The settable fields of an MjModel: name -> (a view of its array, the index)."""
    out: dict[str, tuple[np.ndarray, Any]] = {}
    for field, kind in FIELDS.items():
        values = getattr(model, field)  # a view of the MjModel's own array
        rows: list[tuple[str, Any]]
        if kind == "body":
            rows = [(model.body(b).name, b) for b in range(1, model.nbody)]  # 0: world
        elif kind == "joint":
            rows = [(model.joint(j).name, int(model.jnt_dofadr[j])) for j in range(model.njnt)]
        else:
            rows = [(model.actuator(a).name, (a, 0)) for a in range(model.nu)]
        for name, i in rows:
            out[f"{field}:{name}"] = (values, i)
    return out


INTEGRATORS = ("Euler", "RK4", "implicit", "implicitfast")
MODEL_OPTIONS = ("frames", "integrator", "iterations", "contacts")
""":class:`MujocoModel`'s fidelity options (a plant's ``model`` option sets them)."""


def _fidelity(
    env_id: str, frames: Any, integrator: Any, iterations: Any, contacts: Any
) -> dict[str, Any]:
    """The model options checked, each bad value one line: the options that differ from
    the environment's own (None: the plant's)."""
    if frames is not None and (
        isinstance(frames, bool) or not isinstance(frames, int) or frames < 1
    ):
        raise ConfigError(
            f"{env_id}: frames is {frames!r}; allowed: an integer >= 1 or None (the plant's)"
        )
    if integrator is not None and integrator not in INTEGRATORS:
        allowed = ", ".join(map(repr, INTEGRATORS))
        raise ConfigError(f"{env_id}: integrator is {integrator!r}; allowed: {allowed} or None")
    if iterations is not None and (
        isinstance(iterations, bool) or not isinstance(iterations, int) or iterations < 1
    ):
        raise ConfigError(
            f"{env_id}: iterations is {iterations!r}; allowed: an integer >= 1 or None"
        )
    if not isinstance(contacts, bool):
        raise ConfigError(f"{env_id}: contacts is {contacts!r}; allowed: true or false")
    return {
        "frames": frames,
        "integrator": integrator,
        "iterations": iterations,
        "contacts": contacts,
    }


class MujocoModel:
    """Planning model of a MuJoCo id on a private copy of the environment.

    Its physical parameters (:class:`anytime_mcts.Refittable`) are the MjModel's fields
    that a plant's ``params`` sets (:data:`FIELDS`), those that are not zero, each within
    a factor of 10 of the environment's value; ``adapt="auto"`` fits
    :data:`ADAPT_DEFAULT`'s for the id. ``values`` set some of them.

    A base step is what the environment's ``step`` does: ``ctrl`` set to the action (in the
    action space's dtype, as the plant sends it), ``mj_step`` for the frame skip, then the
    reward and termination, written out here for the ids in :data:`NATIVE` and the
    environment's own ``step`` for the others. ``hold`` loads the state once and steps on
    from there: one ``mj_setState`` and, per base step, one call into MuJoCo. ``rollout`` of
    an id in :data:`TERMS` runs its physics in ``mujoco.rollout`` (C, the GIL released) and
    its terms in NumPy, equal bit for bit to the base steps one at a time.

    The model options make it coarser than the plant, so that a simulation costs less:
    ``frames`` physics steps a base step (the timestep scaled so that a base step still
    lasts the plant's period: ``frames=1`` is one ``mj_step`` of the whole period), the
    ``integrator`` (one of :data:`INTEGRATORS`), the solver's ``iterations`` and
    ``contacts=False`` (collisions left out). None keeps the environment's own; all
    defaults give the exact model. States are the plant's either way (the same qpos,
    qvel and warm start), so the runtime corrects and refits a coarse model as the exact one.
    """

    def __init__(
        self,
        env_id: str,
        policy: str | None = None,
        noise: float = 0.0,
        frames: int | None = None,
        integrator: str | None = None,
        iterations: int | None = None,
        contacts: bool = True,
        **values: float,
    ) -> None:
        require_mujoco(env_id)
        self.options = _fidelity(env_id, frames, integrator, iterations, contacts)
        if policy not in (None, "lqr", "rest"):
            raise ConfigError(f"policy is {policy!r}; allowed: 'lqr', 'rest' or None")
        number = isinstance(noise, int | float) and not isinstance(noise, bool)
        if not (number and 0.0 <= noise < math.inf):
            raise ConfigError(f"noise is {noise!r}; allowed: a finite number >= 0")
        self.env_id = env_id
        # With noise, the search's base steps apply the action plus N(0, noise**2) drawn
        # from the planner's stream (rng=), as the plant's actuator noise does; without
        # rng, step, hold and rollout are the nominal model (the runtime's prediction).
        self.noise = float(noise)
        self.stochastic = self.noise > 0.0
        self._env: Any = cast(Any, gym.make(env_id).unwrapped)
        self._env.reset(seed=0)
        self.action_space = spaces_of(env_id, self._env.action_space)
        self._dtype = self._env.action_space.dtype
        self._model, self._data = self._env.model, self._env.data
        self._coarsen(frames, integrator, iterations, contacts)
        self.frame_skip = int(self._env.frame_skip)  # physics steps a base step, this model's
        self.name, self._policy = env_id, policy
        fields = model_fields(self._model)
        nominal = {k: float(a[i]) for k, (a, i) in fields.items() if a[i] != 0.0}
        self.parameters = {
            k: (min(v / 10, v * 10), max(v / 10, v * 10)) for k, v in nominal.items()
        }
        self.adapt_default = ADAPT_DEFAULT.get(env_id, ())
        for k, v in check_parameters(self, values).items():
            array, i = fields[k]
            array[i] = v
        self.parameter_values = {k: float(fields[k][0][fields[k][1]]) for k in nominal}
        self._size = int(mujoco.mj_stateSize(self._model, STATE_SPEC))
        native, terms = NATIVE.get(env_id), TERMS.get(env_id)
        self._native = None if native is None else native(self._env, self._data)
        self._terms = None if terms is None else terms(self._env)
        if self._terms is not None:  # mujoco.rollout's runner, its data and the state's parts
            from mujoco import rollout as mj_rollout

            self._rollouts = (mj_rollout.Rollout(nthread=0), mujoco.MjData(self._model))
            self._physics_index, self._warm_index = self._state_parts()
        self._gym_shape = self._env.action_space.shape
        self._nu = int(np.prod(self._gym_shape))
        self._vector = self.action_space.dim > 1
        self._raw_data: list[Any] | None = None  # raw_frames' own
        self._gain: np.ndarray | None = None
        if policy == "lqr":
            self._gain = self._lqr_gain()
            self.default_rollout = self._lqr_rollout
        elif policy == "rest":
            self.default_rollout = self._rest_rollout

    def with_parameters(self, **values: float) -> MujocoModel:
        merged = {**self.parameter_values, **values}
        kwargs: dict[str, Any] = {**self.options, **merged}
        return MujocoModel(self.env_id, self._policy, self.noise, **kwargs)

    def _coarsen(
        self, frames: int | None, integrator: str | None, iterations: int | None, contacts: bool
    ) -> None:
        m, env = self._model, self._env
        if frames is not None:  # the base step's period kept: env.dt = timestep * frame_skip
            m.opt.timestep = m.opt.timestep * env.frame_skip / frames
            env.frame_skip = frames
        if integrator is not None:
            m.opt.integrator = INTEGRATORS.index(integrator)  # mjtIntegrator's order
        if iterations is not None:
            m.opt.iterations = iterations
            m.opt.ls_iterations = max(1, iterations // 2)
        if not contacts:
            m.opt.disableflags |= int(mujoco.mjtDisableBit.mjDSBL_CONTACT)

    def _lqr_gain(self) -> np.ndarray:
        """The discrete LQR gain of one base step about the model's rest pose (``qpos0``,
        at rest): the base step (frame skip physics steps, any integrator) linearized by
        central differences, and the Riccati recursion iterated to its fixed point. Costs:
        10 per unit of position, 1 of velocity, 0.1 of control."""
        m, nv = self._model, self._model.nv
        if m.nq != nv or m.na or m.nu != 1:
            raise ConfigError(
                f"{self.env_id}: policy 'lqr' needs hinge or slide joints and one actuator"
            )
        d, n = mujoco.MjData(m), 2 * nv

        def base_step(x: np.ndarray, u: float) -> np.ndarray:
            mujoco.mj_resetData(m, d)
            d.qpos[:], d.qvel[:], d.ctrl[0] = m.qpos0 + x[:nv], x[nv:], u
            mujoco.mj_step(m, d, self.frame_skip)
            return np.concatenate((d.qpos - m.qpos0, d.qvel))

        eps, rest = 1e-6, np.zeros(n)
        a = np.stack(
            [(base_step(e * eps, 0.0) - base_step(-e * eps, 0.0)) / (2 * eps) for e in np.eye(n)],
            axis=1,
        )
        b = ((base_step(rest, eps) - base_step(rest, -eps)) / (2 * eps))[:, None]
        q = np.diag([10.0] * nv + [1.0] * nv)
        r = np.array([[0.1]])
        p = q.copy()
        for _ in range(10_000):
            gain = np.linalg.solve(r + b.T @ p @ b, b.T @ p @ a)
            p_next = q + a.T @ p @ (a - b @ gain)
            if np.allclose(p_next, p, rtol=1e-12, atol=1e-12):
                break
            p = p_next
        return cast(np.ndarray, gain[0])

    def _lqr_rollout(
        self,
        state: Any,
        steps: int,
        gamma: float,
        actions: np.ndarray,
        rng: np.ndarray | None = None,
    ) -> tuple[float, int]:
        """The LQR policy from ``state`` for up to ``steps`` base steps (closed loop, the
        control clipped to the actuator's range), its actions into ``actions``:
        (discounted return, steps run)."""
        assert self._gain is not None
        self._load(state)
        gain, data = self._gain, self._data
        space = cast(Box, self.action_space)
        lo, hi = float(space.lows[0]), float(space.highs[0])
        qpos0 = self._model.qpos0
        noise = self._draws(rng, steps)
        total, disc = 0.0, 1.0
        for t in range(steps):
            x = np.concatenate((data.qpos - qpos0, data.qvel))
            a = min(max(-float(gain @ x), lo), hi)
            actions[t] = a
            r, done = self._base_step(float(self._dtype.type(a + noise[t])))
            total += disc * r
            disc *= gamma
            if done:
                return total, t + 1
        return total, steps

    def _rest_rollout(
        self,
        state: Any,
        steps: int,
        gamma: float,
        actions: np.ndarray,
        rng: np.ndarray | None = None,
    ) -> tuple[float, int]:
        """No control from ``state`` (the middle of the box, zero torque for the ids here)
        for up to ``steps`` base steps, its actions into ``actions``: (discounted return,
        steps run)."""
        rest = cast(Box, self.action_space).middle()
        _, total, ran, _ = self.hold(state, rest, steps, gamma, rng)
        actions[:ran] = rest
        return total, ran

    @property
    def state_size(self) -> int:
        return self._size

    def _load(self, state: Any) -> None:
        s = as_vector(state, (self._size,), self.env_id)
        mujoco.mj_setState(self._model, self._data, s, STATE_SPEC)

    def _action(self, action: Any) -> Any:
        """``action`` as a float (one actuator) or a float64 vector of one entry per
        actuator, or a ModelError saying what it was."""
        if not self._vector:
            a = float(np.asarray(action).reshape(-1)[0]) if np.ndim(action) else float(action)
            if not np.isfinite(a):
                raise ModelError(f"{self.env_id} action must be finite, got {action!r}")
            return a
        v = np.asarray(action, np.float64).reshape(-1)
        if v.shape != (self._nu,) or not np.all(np.isfinite(v)):
            raise ModelError(
                f"{self.env_id} action must be {self._nu} finite numbers, got {action!r}"
            )
        return v

    def _draws(self, rng: np.ndarray | None, steps: int) -> Any:
        """The actuator noise of ``steps`` base steps (a row of one per actuator for vector
        actions): drawn from ``rng`` when the model is stochastic and the planner passed
        its stream, zeros otherwise."""
        width = self._nu if self._vector else 1
        if rng is None or not self.stochastic:
            return np.zeros((steps, width)) if self._vector else [0.0] * steps
        draws = self.noise * normals(rng, steps * width)
        return draws.reshape(steps, width) if self._vector else draws.tolist()

    def _controls(self, action: Any, steps: int, rng: np.ndarray | None) -> list[Any]:
        """The ``ctrl`` of each of ``steps`` base steps holding ``action``: the action plus
        its noise, in the action space's dtype (what the plant sends ``env.step``)."""
        a = self._action(action)
        if self._vector:
            return list((a + self._draws(rng, steps)).astype(self._dtype))
        cast_to = self._dtype.type
        return [float(cast_to(a + n)) for n in self._draws(rng, steps)]

    def _base_step(self, ctrl: Any) -> tuple[float, bool]:
        if self._native is None:
            u = np.asarray(ctrl, self._dtype).reshape(self._gym_shape)
            _, reward, terminated, _, _ = self._env.step(u)
            return float(reward), bool(terminated)
        return self._native(ctrl)

    def step(
        self, state: Any, action: Any, rng: np.ndarray | None = None
    ) -> tuple[np.ndarray, float, bool]:
        self._load(state)
        reward, terminated = self._base_step(self._controls(action, 1, rng)[0])
        return full_state(self._model, self._data), reward, terminated

    def hold(
        self, state: Any, action: Any, steps: int, gamma: float, rng: np.ndarray | None = None
    ) -> tuple[np.ndarray, float, int, bool]:
        """Apply ``action`` for ``steps`` base steps, stopping at termination: (state,
        discounted reward, steps run, terminated)."""
        if self._terms is not None:
            a = np.reshape(self._action(action), (1, -1))
            total, ran, done, end = self._batched(state, np.repeat(a, steps, axis=0), gamma, rng)
            return end(), total, ran, done
        self._load(state)
        total, disc = 0.0, 1.0
        for t, ctrl in enumerate(self._controls(action, steps, rng)):
            r, done = self._base_step(ctrl)
            total += disc * r
            disc *= gamma
            if done:
                return full_state(self._model, self._data), total, t + 1, True
        return full_state(self._model, self._data), total, steps, False

    def rollout(
        self,
        state: Any,
        actions: np.ndarray,
        hold: int,
        steps: int,
        gamma: float,
        rng: np.ndarray | None = None,
    ) -> tuple[float, int]:
        """Apply ``actions`` in turn, each for ``hold`` base steps, ``steps`` in all or until
        termination: (discounted return, steps run)."""
        if self._terms is not None:
            a = np.asarray(actions, dtype=np.float64).reshape(-1, self._nu)
            total, ran, _, _ = self._batched(state, np.repeat(a, hold, axis=0)[:steps], gamma, rng)
            return total, ran
        self._load(state)
        total, disc, ran = 0.0, 1.0, 0
        for a in np.asarray(actions, dtype=np.float64).tolist():
            for ctrl in self._controls(a, min(hold, steps - ran), rng):
                r, done = self._base_step(ctrl)
                total += disc * r
                disc *= gamma
                ran += 1
                if done:
                    return total, ran
            if ran >= steps:
                break
        return total, ran

    # Base steps a mujoco.rollout call runs before the terms are read for termination: the
    # physics run past a termination is at most this many base steps less one.
    CHUNK = 8

    def _batched(
        self, state: Any, actions: np.ndarray, gamma: float, rng: np.ndarray | None
    ) -> tuple[float, int, bool, Callable[[], np.ndarray]]:
        """``actions`` (one row a base step) from ``state`` for an id in :data:`TERMS`: the
        controls at once, the physics in ``mujoco.rollout`` calls of :attr:`CHUNK` base
        steps, the rewards from the qpos it returns, with the operations of one base step at
        a time (so the same bits). Returns (discounted return, steps run, terminated, the
        last state's getter: the full state, warm start included, made only when asked)."""
        if not np.all(np.isfinite(actions)):
            self._action(actions[~np.all(np.isfinite(actions), axis=1)][0])  # its ModelError
        given = as_vector(state, (self._size,), self.env_id)
        if len(actions) == 0:
            return 0.0, 0, False, given.copy
        draws = np.reshape(self._draws(rng, len(actions)), (len(actions), -1))
        ctrl = (actions + draws).astype(self._dtype)
        runner, data = self._rollouts
        skip, nq = self.frame_skip, self._model.nq
        physics, warm = given[self._physics_index], given[self._warm_index]
        rewards, ran, done = [], 0, False
        while ran < len(ctrl) and not done:
            chunk, start, start_warm = ctrl[ran : ran + self.CHUNK], physics, warm
            out = self._physics_of(runner, data, start, start_warm, chunk)
            qpos = np.concatenate((start[None, 1 : 1 + nq], out[skip - 1 :: skip, 1 : 1 + nq]))
            r, terminated = cast(Terms, self._terms)(qpos, chunk)
            if terminated.any():
                r, done = r[: int(np.argmax(terminated)) + 1], True
                if len(r) < len(chunk):  # the data to end at the terminal step
                    out = self._physics_of(runner, data, start, start_warm, chunk[: len(r)])
            rewards.append(r)
            ran += len(r)
            physics, warm = out[-1], data.qacc_warmstart.copy()
        r = np.concatenate(rewards)
        disc = np.cumprod(np.concatenate(([1.0], np.full(len(r) - 1, gamma))))

        def end() -> np.ndarray:
            full = np.empty(self._size)
            full[self._physics_index], full[self._warm_index] = physics, warm
            return full

        return float(np.cumsum(disc * r)[-1]), ran, done, end

    def _physics_of(
        self, runner: Any, data: Any, physics: np.ndarray, warm: np.ndarray, ctrl: np.ndarray
    ) -> np.ndarray:
        """One ``mujoco.rollout`` call: the physics states after each physics step of the
        base steps ``ctrl`` (one row each, held for the frame skip)."""
        m, n = self._model, len(ctrl) * self.frame_skip
        out = np.empty((1, n, physics.size))
        controls = np.repeat(ctrl.astype(np.float64), self.frame_skip, axis=0)[None]
        runner.rollout(
            [m], [data], physics[None], controls,
            control_spec=int(mujoco.mjtState.mjSTATE_CTRL), skip_checks=True, nstep=n,
            initial_warmstart=warm[None], state=out, sensordata=np.empty((1, n, m.nsensordata)),
        )  # fmt: skip
        return out[0]

    def _state_parts(self) -> tuple[np.ndarray, np.ndarray]:
        """Where mujoco.rollout's two inputs, the physics state and the warm start, stand in
        a full state: (their indices), read off a state whose entries are their positions."""
        m, d = self._model, mujoco.MjData(self._model)
        mujoco.mj_setState(m, d, np.arange(self._size, dtype=np.float64), STATE_SPEC)
        physics = int(mujoco.mjtState.mjSTATE_FULLPHYSICS)
        probe = np.empty(mujoco.mj_stateSize(m, physics))
        mujoco.mj_getState(m, d, probe, physics)
        return probe.astype(np.int64), d.qacc_warmstart.astype(np.int64)

    def raw_frames(self, frames: int, seed: int = 0) -> int:
        """Run ``frames`` physics steps in one ``mujoco.rollout`` call (one thread, random
        controls from the reset state, no rewards, no Python per step): the benchmark's
        reference rate, MuJoCo's own C loop. Returns the steps run."""
        from mujoco import rollout

        physics = int(mujoco.mjtState.mjSTATE_FULLPHYSICS)  # rollout's state: no warm start
        s = np.empty(mujoco.mj_stateSize(self._model, physics))
        mujoco.mj_getState(self._model, self._data, s, physics)
        space = self._env.action_space
        controls = np.random.default_rng(seed).uniform(space.low, space.high, (1, frames, self._nu))
        if self._raw_data is None:
            self._raw_data = [mujoco.MjData(self._model)]
        rollout.rollout(self._model, self._raw_data, s[None, :], controls)
        return frames


def mujoco_model(
    env_id: str, policy: str | None = None, noise: float = 0.0, **values: Any
) -> MujocoModel:
    """The planning model of a MuJoCo id (``policy``: its default rollout policy; ``noise``:
    the actuator noise the search simulates; ``values``: the model options of
    :data:`MODEL_OPTIONS` and physical parameters by name)."""
    return MujocoModel(env_id, policy, noise, **values)


# -- the plant -------------------------------------------------------------------------------


class MujocoPlant(GymPlant):
    """A gymnasium MuJoCo environment as a plant; its state is MuJoCo's full physics state.

    ``params`` set fields of the environment's ``MjModel`` by name, ``"<field>:<name>"`` for
    the per-body, per-joint and per-actuator fields of :data:`FIELDS` (e.g.
    ``{"body_mass:pole": 6.0}``, ``{"dof_damping:hinge": 0.5}``), so the plant differs
    from the nominal model; the model's parameters have the same names.

    ``model`` chooses the planning model's fidelity (:class:`MujocoModel`'s options):
    ``"exact"`` the plant's own physics, a dict of options (``{"frames": 2,
    "integrator": "implicitfast"}``) in place of the registration's, None the
    registration's (the exact model for every id today; docs/plants.md)."""

    def __init__(
        self, env_id: str, model_spec: ModelSpec, *args: Any, model: Any = None, **kwargs: Any
    ) -> None:
        spec = model_spec
        if model is not None:
            kept = {k: v for k, v in spec.kwargs.items() if k not in MODEL_OPTIONS}
            if model == "exact":
                spec = dataclasses.replace(spec, kwargs=kept)
            elif isinstance(model, dict) and set(model) <= set(MODEL_OPTIONS):
                spec = dataclasses.replace(spec, kwargs=kept | model)
            else:
                raise ConfigError(
                    f"{env_id}: model is {model!r}; allowed: 'exact' or a JSON object of "
                    f'{", ".join(MODEL_OPTIONS)}, e.g. {{"frames": 2}}'
                )
            spec.build()  # a bad option value is one line, here
        super().__init__(env_id, spec, *args, **kwargs)
        # Exact also needs the model's physics to be the plant's.
        self.exact = self.exact and not set(self.model_spec.kwargs) & set(MODEL_OPTIONS)

    @staticmethod
    def _noisy_model(spec: ModelSpec, std: float) -> ModelSpec:
        # The model steps many base steps per call: it draws the noise itself.
        return dataclasses.replace(spec, kwargs=spec.kwargs | {"noise": std})

    @property
    def frame_skip(self) -> int:
        """Physics steps per base step (gymnasium's frame skip)."""
        return int(cast(Any, self.env.unwrapped).frame_skip)

    PARAMS_EXAMPLE = '{"body_mass:pole": 6.0}'

    def _settable(self) -> dict[str, Callable[[float], None]]:
        fields = model_fields(cast(Any, self.env.unwrapped).model)
        return {k: functools.partial(a.__setitem__, i) for k, (a, i) in fields.items()}


def mujoco_state(unwrapped: Any) -> np.ndarray:
    """The plant's state: MuJoCo's full physics state of the environment's data."""
    return full_state(unwrapped.model, unwrapped.data)


_RENDER = """
import sys, numpy as np, gymnasium as gym
from PIL import Image
import plants.mujoco as pm
env_id, states, gif, width, height, fps = sys.argv[1:7]
pm.require_mujoco(env_id)
mujoco, STATE_SPEC = pm.mujoco, pm.STATE_SPEC
env = gym.make(env_id, render_mode="rgb_array", width=int(width), height=int(height))
env.reset(seed=0)
u = env.unwrapped
frames = []
for s in np.load(states):
    mujoco.mj_setState(u.model, u.data, s, STATE_SPEC)
    mujoco.mj_forward(u.model, u.data)
    frames.append(Image.fromarray(env.render()).quantize(64))
env.close()
frames[0].save(gif, save_all=True, append_images=frames[1:], duration=round(1000 / float(fps)),
               loop=0)
"""


def render_gif(
    env_id: str, states: list[np.ndarray], gif: str, fps: float, size: tuple[int, int] = (240, 180)
) -> None:
    """Render ``states`` with gymnasium's camera for ``env_id`` to an animated GIF, offscreen.

    It runs in a child process whose OpenGL is MuJoCo's EGL (with Mesa's software renderer
    where there is no GPU), so that the caller's process keeps no GL context.

    Raises:
        RuntimeError: This machine cannot render offscreen; the message is one line.
    """
    import os
    import subprocess
    import sys
    import tempfile

    with tempfile.TemporaryDirectory(prefix="anytime-mcts-render-") as folder:
        path = os.path.join(folder, "states.npy")
        np.save(path, np.stack(states))
        env = dict(os.environ, MUJOCO_GL="egl", PYOPENGL_PLATFORM="egl")
        args = [env_id, path, gif, str(size[0]), str(size[1]), str(fps)]
        try:
            proc = subprocess.run(
                [sys.executable, "-c", _RENDER, *args], env=env, capture_output=True,
                text=True, timeout=600,
            )  # fmt: skip
        except subprocess.TimeoutExpired:
            raise RuntimeError("MuJoCo's offscreen renderer took over 10 minutes") from None
    if proc.returncode != 0 or not os.path.exists(gif):
        lines = [line.strip() for line in proc.stderr.splitlines() if line.strip()]
        raise RuntimeError(
            f"this machine cannot render MuJoCo offscreen (EGL): {lines[-1] if lines else '?'}"
        )


__all__ = [
    "INSTALL_HINT",
    "MujocoModel",
    "MujocoPlant",
    "MujocoWarning",
    "full_state",
    "is_mujoco",
    "mujoco_model",
    "mujoco_state",
    "render_gif",
]
