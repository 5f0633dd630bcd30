"""The kernels that call a compiled model's step: whole simulations of the search
(:func:`simulate`) and a list of actions run in turn (:func:`run_actions`).

Each compiled model gets its own copy of this module, made and loaded by
:func:`~._kernels.specialise`, in which ``step`` below is that model's step kernel. A call
to a *global* jitted function is compiled into its caller, so numba caches these kernels
on disk (``cache=True``) and the next process loads them instead of compiling: a jitted
function passed as an *argument* would not be cached (its type names the dispatcher of one
process; numba issue #6264). The module is only ever loaded as a copy: imported as itself,
``bound_step`` refuses.
"""

import math

import numba
import numpy as np

from anytime_mcts._kernels import bound_step
from anytime_mcts._search import (
    backup,
    descend,
    hold_steps,
    noisy_actions,
    offer_plan,
    record_transition,
    rollout_actions,
    rollout_steps,
    stored_rewards,
)
from anytime_mcts._tree import M_STEPS, N_ACTION, N_PARENT, N_STEPPED, N_TERMINAL, N_TIME

# The model's step(state, action, out, theta) -> (reward, terminated); ``theta`` is the
# model's ``step_params`` (its physical parameters as the kernel takes them). A step
# kernel of three arguments takes none: it is called through an adapter that drops theta.
_model_step = bound_step(__name__)
if _model_step.py_func.__code__.co_argcount == 4:
    step = _model_step
else:

    @numba.njit(cache=True, nogil=True)
    def step(state, action, out, theta):
        return _model_step(state, action, out)


BAD_NONE = 0
BAD_TRANSITION = 1  # the new edge's reward or state is not finite (the node is new)
BAD_ROLLOUT = 2  # the rollout's return or end state is not finite (+1: the leaf is new)


@numba.njit(cache=True, nogil=True)
def simulate(tree, params, n, rng, states, work, theta):
    """Run ``n`` simulations of the search, the model's transitions and rollouts in
    ``states`` (a row per node) and ``work`` (one state).

    Returns (BAD_NONE, 0) when all ran; else the simulation stopped before its backup
    because the model returned a non-finite reward or state: (BAD_TRANSITION, new node)
    for the new edge, (BAD_ROLLOUT, leaf) for the rollout below the leaf.
    """
    gamma = params.gamma
    noise = params.action_noise
    for _ in range(n):
        length, expanded = descend(tree, params, rng)
        if params.open_loop == 1:
            length, done = _resimulate(tree, params, rng, states, work, length, expanded, theta)
            if not finite(tree.path_r[length - 1], work):
                return BAD_TRANSITION if expanded else BAD_ROLLOUT, tree.path[length - 1]
        else:
            leaf = tree.path[length - 1]
            if expanded:
                parent = tree.path[length - 2]
                states[leaf, :] = states[parent, :]
                k = hold_steps(tree, params, leaf)
                a = tree.node_f[leaf, N_ACTION]
                r, ran, done = hold(states[leaf], a, k, gamma, rng, noise, theta)
                tree.meta_i[M_STEPS] += ran
                if not finite(r, states[leaf]):
                    return BAD_TRANSITION, leaf
                record_transition(tree, leaf, r, ran, done)
            stored_rewards(tree, length)
            if noise > 0.0:
                _fresh_rewards(
                    tree, params, rng, states, work, length - 1 if expanded else length, theta
                )
            work[:] = states[leaf, :]
            done = tree.node_i[leaf, N_TERMINAL] == 1
        leaf = tree.path[length - 1]
        value = 0.0
        t0 = tree.node_i[leaf, N_TIME] - tree.node_i[tree.path[0], N_TIME]
        left = 0 if done else rollout_steps(tree, params, leaf)
        ran = 0
        if left > 0:
            rollout_actions(tree, params, rng, t0, left)
            actions = noisy_actions(tree.trace[t0 : t0 + left], rng, noise)
            value, ran, _ = run_actions(work, actions, gamma, theta)
            tree.meta_i[M_STEPS] += ran
            if not finite(value, work):
                return BAD_ROLLOUT + expanded, leaf
        g = backup(tree, params, length, value)
        offer_plan(tree, length, g, t0 + ran)
    return BAD_NONE, 0


@numba.njit(cache=True, nogil=True)
def _resimulate(tree, params, rng, states, work, length, expanded, theta):
    """Open loop: run the path's edges from the root state into ``work``, the new edge
    included, keeping each node's newest state. Returns (length simulated, terminated)."""
    work[:] = states[tree.path[0], :]
    for k in range(1, length):
        node = tree.path[k]
        new = expanded and k == length - 1
        steps = hold_steps(tree, params, node) if new else tree.node_i[node, N_STEPPED]
        action = tree.node_f[node, N_ACTION]
        r, ran, done = hold(work, action, steps, params.gamma, rng, params.action_noise, theta)
        if new:
            record_transition(tree, node, r, ran, done)
        tree.path_r[k] = r
        tree.path_n[k] = ran
        states[node, :] = work
        tree.meta_i[M_STEPS] += ran
        if done:
            return k + 1, True
    return length, False


@numba.njit(cache=True, nogil=True)
def _fresh_rewards(tree, params, rng, states, work, last, theta):
    """A stochastic model: every edge of the path before ``last`` is sampled anew from its
    parent's state for this simulation's reward, so an edge's value averages fresh noise
    instead of the few outcomes that state widening keeps (the continuation still comes
    from the outcome's subtree). The new edge's reward was just sampled."""
    for k in range(1, last):
        node = tree.path[k]
        work[:] = states[tree.node_i[node, N_PARENT], :]
        action = tree.node_f[node, N_ACTION]
        steps = tree.node_i[node, N_STEPPED]
        r, ran, _ = hold(work, action, steps, params.gamma, rng, params.action_noise, theta)
        tree.path_r[k] = r
        tree.path_n[k] = ran
        tree.meta_i[M_STEPS] += ran


@numba.njit(cache=True, nogil=True)
def finite(reward, state):
    """A reward and a state vector without NaN or infinity."""
    if not math.isfinite(reward):
        return False
    for x in state:  # noqa: SIM110 (a compiled loop; all() over a generator is not)
        if not math.isfinite(x):
            return False
    return True


@numba.njit(cache=True, nogil=True)
def hold(state, action, steps, gamma, rng, noise, theta):
    """Apply ``action`` for ``steps`` base steps in place, with N(0, noise**2) added at
    every step; (discounted reward, steps run, terminated)."""
    if noise > 0.0:
        return run_actions(state, noisy_actions(np.full(steps, action), rng, noise), gamma, theta)
    total = 0.0
    disc = 1.0
    for t in range(steps):
        r, done = step(state, action, state, theta)
        total += disc * r
        disc *= gamma
        if done:
            return total, t + 1, True
    return total, steps, False


@numba.njit(cache=True, nogil=True)
def run_actions(state, actions, gamma, theta):
    """Apply ``actions`` one base step each, in place; (discounted return, steps run,
    terminated)."""
    total = 0.0
    disc = 1.0
    for t in range(actions.shape[0]):
        r, done = step(state, actions[t], state, theta)
        total += disc * r
        disc *= gamma
        if done:
            return total, t + 1, True
    return total, actions.shape[0], False


@numba.njit(cache=True, nogil=True)
def step_rows(states, actions, theta, out):
    """One base step of every row of ``states`` with the action of its row, into ``out``
    (the estimator's predictions, for the parameters ``theta``)."""
    for i in range(states.shape[0]):
        out[i, :] = states[i, :]
        step(out[i], actions[i], out[i], theta)
