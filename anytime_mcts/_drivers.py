"""The two simulation drivers, side by side. Per simulation both do the same: descend by
UCB1 and widen (:func:`~._search.descend`), run the new edge's transition, sample the path's
rewards anew for a stochastic model, roll out below the leaf, back up, and offer the
simulation as the incumbent plan.

- :class:`CompiledDriver` runs whole simulations in one numba kernel (``simulate`` of
  :mod:`._stepped`), for a model with a step kernel.
- :class:`PythonDriver` calls the same kernels around a plain-Python model's ``step``,
  ``hold`` and rollouts, and checks the model's contract on every new edge.

A model that breaks its contract leaves the tree as it was before the simulation, and a
:class:`~._errors.ModelError` names the state and action it was given.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable
from typing import Any, NoReturn

import numpy as np

from . import _kernels
from . import _tree as T
from ._config import SSPConfig
from ._errors import ModelError
from ._model import Holding, Model, RollingOut, WithPolicy, run_hold, run_rollout
from ._rng import normals
from ._search import (
    backup,
    descend,
    hold_steps,
    noisy,
    offer_plan,
    record_transition,
    rollout_actions,
    rollout_steps,
    stored_rewards,
)
from ._tree import M_STEPS, N_ACTION, N_PARENT, N_STEPPED, N_TERMINAL, N_TIME

ActionOut = Callable[[np.ndarray], Any]  # a node's action fields as the model takes them


def scalar_action(fields: np.ndarray) -> float:
    """A scalar box action from a node's action fields."""
    return float(fields[0])


def index_action(fields: np.ndarray) -> int:
    """A discrete action from a node's action fields."""
    return int(fields[0])


def vector_action(fields: np.ndarray) -> np.ndarray:
    """A vector action from a node's action fields (a copy the tree will not change)."""
    return fields.copy()


# -- the compiled driver ---------------------------------------------------------------------


class CompiledDriver:
    """Simulations of a model with a step kernel, whole in compiled code: the kernels of
    the model's copy of :mod:`._stepped`, compiled once per machine (:mod:`._kernels`)."""

    def __init__(self, kernel: Any, theta: tuple[float, ...], params: np.void, rng: np.ndarray,
                 state_dim: int, action_out: ActionOut, name: str) -> None:  # fmt: skip
        self._kernels = _kernels.specialise(kernel)
        self._theta = theta  # the model's step_params
        self._params, self._rng, self._name = params, rng, name
        self._action_out = action_out
        self._work = np.zeros(state_dim)
        self._entry: Any = None  # the simulate kernel's compiled entry for this tree's types

    def simulate(self, tree: T.Tree, n: int) -> None:
        args = (tree.ref, self._params, n, self._rng, tree.states, self._work, self._theta)
        if self._entry is None:  # the tree's arrays keep their types
            what = f"the search for {self._name}"
            self._entry = _kernels.compiled_entry(self._kernels.simulate, args, what)
        bad, node = self._entry(*args)
        if bad != self._kernels.BAD_NONE:
            k = self._kernels
            new = bad == k.BAD_TRANSITION or bad == k.BAD_ROLLOUT + 1
            what = "an edge" if bad == k.BAD_TRANSITION else "a rollout"
            model_failed(
                tree, int(node), new, f"{what} gave a non-finite reward or state", self._action_out
            )


# -- the Python driver -----------------------------------------------------------------------


class PythonDriver:
    """Simulations of a plain-Python model: the kernels of the search around the model's
    step, hold and rollouts, looked up once (with the random stream for a model that draws
    its own noise, with the planner's action noise for one that has it)."""

    def __init__(
        self,
        model: Model,
        config: SSPConfig,
        params: np.void,
        rng: np.ndarray,
        noise: float,
        draws: bool,
        discrete: bool,
        action_out: ActionOut,
    ) -> None:
        self.config, self._params, self._rng = config, params, rng
        self._stochastic, self._discrete, self._action_out = (
            noise > 0.0 or draws,
            discrete,
            action_out,
        )
        self._checks_left = 64  # expansions whose input state is checked for mutation
        self._dim = model.action_space.dim
        self._vector = self._dim > 1
        step: Any = model.step  # a model that draws its own noise takes rng=
        if draws:
            step = functools.partial(step, rng=rng)
        elif noise and self._vector:
            dim = self._dim
            step = lambda state, action: model.step(  # noqa: E731
                state, action + noise * normals(rng, dim)
            )
        elif noise:
            step = lambda state, action: model.step(state, noisy(action, rng, noise))  # noqa: E731
        self._step = step

        def own(method: Any) -> Any:  # the model's own method, with the stream if it draws
            return functools.partial(method, rng=rng) if draws else method

        self._hold = (
            own(model.hold) if isinstance(model, Holding) else functools.partial(run_hold, step)
        )
        self._rollout = own(model.rollout) if isinstance(model, RollingOut) else None
        self._default = own(model.default_rollout) if isinstance(model, WithPolicy) else None

    def simulate(self, tree: T.Tree, n: int) -> None:
        hold, default = self._hold, self._default
        ref, params, rng = tree.ref, self._params, self._rng
        # The arrays once, not through Tree's attribute fallback at every use.
        path, node_i, node_f, meta_i = tree.path, tree.node_i, tree.node_f, tree.meta_i
        # The rollout's actions by base step: a float each, or a row of a vector action.
        trace = tree.trace.reshape(-1, self._dim) if self._vector else tree.trace
        for _ in range(n):
            length, expanded = descend(ref, params, rng)
            if self.config.open_loop:
                length, state, done = self._resimulate(tree, length, expanded, hold)
            else:
                leaf = int(path[length - 1])
                if expanded:
                    state = tree.states[int(path[length - 2])]
                    a = self._action_out(node_f[leaf, N_ACTION:])
                    k = int(hold_steps(ref, params, leaf))
                    state, r, ran, terminal = self._checked_hold(tree, leaf, hold, state, a, k)
                    tree.states[leaf] = state
                    record_transition(ref, leaf, r, ran, terminal)
                    meta_i[M_STEPS] += ran
                stored_rewards(ref, length)
                if self._stochastic:
                    self._fresh_rewards(tree, length - 1 if expanded else length, hold)
                state, done = tree.states[leaf], bool(node_i[leaf, N_TERMINAL])
            leaf = int(path[length - 1])
            t0 = int(node_i[leaf, N_TIME] - node_i[path[0], N_TIME])
            left = 0 if done else int(rollout_steps(ref, params, leaf))
            value, ran = 0.0, 0
            if left > 0:
                if default is None:
                    rollout_actions(ref, params, rng, t0, left)
                try:
                    if default is not None:  # the model's policy, its actions into the trace
                        value, ran = default(state, left, self.config.gamma, trace[t0:])
                    else:
                        value, ran = self._run_rollout(state, trace[t0 : t0 + left])
                except Exception as err:
                    model_failed(
                        tree, leaf, expanded, f"a rollout raised {_err(err)}", self._action_out
                    )
                if not math.isfinite(value):
                    model_failed(
                        tree, leaf, expanded, f"a rollout returned {value!r}", self._action_out
                    )
                meta_i[M_STEPS] += ran
            g = backup(ref, params, length, value)
            offer_plan(ref, length, g, t0 + ran)

    def _resimulate(
        self, tree: T.Tree, length: int, expanded: bool, hold: Any
    ) -> tuple[int, Any, bool]:
        """Open loop: run the path's edges from the root state, the new edge included,
        keeping each node's newest state. Returns (length simulated, state, terminated)."""
        ni, nf, path = tree.node_i, tree.node_f, tree.path
        state = tree.states[tree.root]
        for k in range(1, length):
            node = int(path[k])
            new = expanded and k == length - 1
            steps = int(hold_steps(tree.ref, self._params, node) if new else ni[node, N_STEPPED])
            action = self._action_out(nf[node, N_ACTION:])
            if new:
                state, r, ran, done = self._checked_hold(tree, node, hold, state, action, steps)
            else:
                state, r, ran, done = hold(state, action, steps, self.config.gamma)
            if new:
                record_transition(tree.ref, node, r, ran, done)
            tree.path_r[k], tree.path_n[k] = r, ran
            tree.states[node] = state
            tree.meta_i[M_STEPS] += ran
            if done:
                return k + 1, state, True
        return length, state, False

    def _checked_hold(
        self, tree: T.Tree, node: int, hold: Any, state: Any, action: Any, steps: int
    ) -> tuple[Any, float, int, bool]:
        """The new edge's transition, with the model's contract checked: no exception, a
        finite reward, a next state like the root's, the input state left alone (checked
        on the first expansions, while the cost of a copy is noticed least)."""
        before = None
        if self._checks_left > 0 and isinstance(state, np.ndarray):
            self._checks_left -= 1
            before = state.copy()
        try:
            out = hold(state, action, steps, self.config.gamma)
        except Exception as err:
            model_failed(tree, node, True, f"its step raised {_err(err)}", self._action_out)
        nxt, r = out[0], out[1]
        if before is not None and not np.array_equal(before, state, equal_nan=True):
            changed = _show(state)
            state[...] = before  # the tree's own state: put it back
            what = f"its step changed the state it was given to {changed}"
            model_failed(tree, node, True, what, self._action_out)
        if not (isinstance(r, int | float | np.floating | np.integer) and math.isfinite(r)):
            model_failed(tree, node, True, f"its step returned reward {r!r}", self._action_out)
        root = tree.states[tree.root]
        if isinstance(nxt, np.ndarray):
            bad = (isinstance(root, np.ndarray) and nxt.shape != root.shape) or (
                nxt.dtype.kind == "f" and not np.all(np.isfinite(nxt))
            )
        else:  # a tuple of floats, say; other states are the model's own business
            bad = isinstance(nxt, tuple) and any(
                isinstance(x, float) and not math.isfinite(x) for x in nxt
            )
        if bad:
            model_failed(
                tree, node, True, f"its step returned state {_show(nxt)}", self._action_out
            )
        return out

    def _fresh_rewards(self, tree: T.Tree, last: int, hold: Any) -> None:
        """A stochastic model: the path's edges sampled anew from their parents' states for
        this simulation's rewards (as the compiled kernels' ``_fresh_rewards``)."""
        ni, nf = tree.node_i, tree.node_f
        for k in range(1, last):
            node = int(tree.path[k])
            parent = tree.states[int(ni[node, N_PARENT])]
            action = self._action_out(nf[node, N_ACTION:])
            _, r, ran, _ = hold(parent, action, int(ni[node, N_STEPPED]), self.config.gamma)
            tree.path_r[k], tree.path_n[k] = r, ran
            tree.meta_i[M_STEPS] += ran

    def _run_rollout(self, state: Any, actions: np.ndarray) -> tuple[float, int]:
        """Apply ``actions`` (one per base step) with the model's Python step; (discounted
        return, steps run)."""
        gamma = self.config.gamma
        if self._discrete:
            actions = actions.astype(np.int64)
        if self._rollout is not None:
            result: tuple[float, int] = self._rollout(state, actions, 1, len(actions), gamma)
            return result
        # Vector actions are rows of a copy; scalar ones Python floats or ints.
        steps = list(actions.copy()) if self._vector else actions.tolist()
        return run_rollout(self._step, state, steps, gamma)


def model_failed(tree: T.Tree, node: int, new: bool, what: str, action_out: ActionOut) -> NoReturn:
    """Undo the simulation's new node (if ``new``) and raise a ModelError naming the
    state and action the model was given; the tree is as before the simulation."""
    ni = tree.node_i
    parent = int(ni[node, N_PARENT])
    state = tree.states[parent] if new else tree.states[node]
    action = action_out(tree.node_f[node, N_ACTION:])
    if new:
        _remove_node(tree, node)
    given = f" with action {action!r}" if new else ""
    raise ModelError(f"the model failed: {what} from state {_show(state)}{given}")


def _show(state: Any) -> str:
    """A state for an error message, cut to a line."""
    text = repr(state.tolist() if isinstance(state, np.ndarray) else state)
    return text if len(text) <= 120 else text[:117] + "..."


def _err(err: BaseException) -> str:
    return f"{type(err).__name__}: {err}"


def _remove_node(tree: T.Tree, node: int) -> None:
    """Take a node added by the current simulation out of the tree again (its row stays
    allocated, marked pruned, and goes at the next compaction)."""
    ni = tree.node_i
    parent, primary = int(ni[node, T.N_PARENT]), int(ni[node, T.N_PRIMARY])
    if primary != node:  # a sampled outcome, chained right after its primary
        ni[primary, T.N_NEXT_OUTCOME] = ni[node, T.N_NEXT_OUTCOME]
        ni[primary, T.N_OUTCOMES] -= 1
    else:
        n = int(ni[parent, T.N_CHILDREN])
        kids = tree.kids[parent]
        k = int(np.flatnonzero(kids[:n] == node)[0])
        kids[k] = kids[n - 1]
        kids[n - 1] = T.NO_NODE
        ni[parent, T.N_CHILDREN] = n - 1
        cell = int(ni[node, T.N_HOO_CELL])
        if cell != T.NO_CELL:  # the cell keeps its pull, valued as the worst seen so far
            lo = tree.meta_f[T.MF_Q_MIN]
            tree.cell_i[cell, T.C_EDGE] = T.NO_NODE
            tree.cell_f[cell, T.C_X_RAW] = lo if math.isfinite(lo) else 0.0
    ni[node, T.N_PRUNED] = 1
    if isinstance(tree.states, list):
        tree.states[node] = None
