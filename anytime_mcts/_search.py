"""One simulation of SSP-MCTS: selection (UCB1), progressive widening with pruning, HOO
proposal, transition, rollout and backup; each a small kernel named as in the paper.

Rollouts follow the *incumbent plan*: the per-base-step actions of the best simulation so
far, indexed by time from the root (with probability ``explore`` a rollout draws uniform
actions instead, as the paper's rollouts do). Every leaf is then valued by the same
continuation, whatever the hold of the edges above it, so a long hold is not favoured for
leaving less of a random rollout below it.

A stochastic model (``action_noise`` > 0) adds state widening (:func:`widen_state`), fresh
rewards for every path edge (``_fresh_rewards`` in :mod:`._stepped`) and Bellman backups; see
``SSPConfig.backup`` and ``SSPConfig.state_widening_k``.

The same kernels serve the two simulation drivers of :mod:`._drivers` (whole simulations
compiled, or around a plain-Python model). Every kernel takes the tree's arrays as one
record, ``tree`` (:class:`~._tree.ArraysRef`), and the configuration as another,
``params`` (a record of :data:`~._tree.PARAMS`): ``descend(tree, params, rng)``.
"""

import math

import numba
import numpy as np

from ._hoo import normalize, propose
from ._rng import normal, randint, uniform
from ._tree import (
    BACKUP_BELLMAN,
    BACKUP_MAX,
    C_EDGE,
    C_X_RAW,
    M_CELLS,
    M_NO_ROOM,
    M_NODES,
    M_PLAN_LEN,
    M_ROOT,
    MF_PLAN_VALUE,
    MF_Q_MAX,
    MF_Q_MIN,
    N_ACTION,
    N_CHILDREN,
    N_HOO_CELL,
    N_NEXT_OUTCOME,
    N_OUTCOMES,
    N_PARENT,
    N_PRIMARY,
    N_PROPOSED,
    N_PRUNED,
    N_REWARD,
    N_STATE_VISITS,
    N_STEPPED,
    N_TAU,
    N_TERMINAL,
    N_TIME,
    N_VALUE,
    N_VALUE_SUM,
    N_VISITS,
    NO_CELL,
    NO_NODE,
    PROPOSAL_HOO,
    PROPOSAL_UNTRIED,
    init_node,
)


@numba.njit(cache=True, nogil=True)
def mean_return(tree, node):
    return tree.node_f[node, N_VALUE]


@numba.njit(cache=True, nogil=True)
def ucb1_select(tree, params, node):
    """The child maximizing X-bar_j + C sqrt(2 ln n / n_j) (paper eq. 1), X-bar normalized."""
    c_ucb = params.ucb_c
    log_n = math.log(max(tree.node_i[node, N_STATE_VISITS], 1))
    best = NO_NODE
    best_u = -np.inf
    for k in range(tree.node_i[node, N_CHILDREN]):
        child = tree.kids[node, k]
        n_j = max(tree.node_i[child, N_VISITS], 1)
        u = normalize(tree, mean_return(tree, child)) + c_ucb * math.sqrt(2.0 * log_n / n_j)
        if u > best_u:
            best, best_u = child, u
    return best


@numba.njit(cache=True, nogil=True)
def widening_allows(tree, params, node):
    """Progressive widening: at most ceil(k * N**alpha) edges proposed from a node."""
    proposed = tree.node_i[node, N_PROPOSED]
    if params.proposal == PROPOSAL_UNTRIED and proposed >= params.n_actions:
        return False
    k = params.widen_k
    if k == np.inf:
        return True
    visits = max(tree.node_i[node, N_STATE_VISITS], 1)
    return proposed < math.ceil(k * visits**params.widen_alpha)


@numba.njit(cache=True, nogil=True)
def prune_worst(tree, node):
    """Drop the child with the lowest mean return; its HOO cell keeps the statistics."""
    n = tree.node_i[node, N_CHILDREN]
    worst_k = 0
    worst_q = np.inf
    for k in range(n):
        q = mean_return(tree, tree.kids[node, k])
        if q < worst_q:
            worst_k, worst_q = k, q
    child = tree.kids[node, worst_k]
    tree.kids[node, worst_k] = tree.kids[node, n - 1]
    tree.kids[node, n - 1] = NO_NODE
    tree.node_i[node, N_CHILDREN] = n - 1
    outcome = child
    while outcome != NO_NODE:
        tree.node_i[outcome, N_PRUNED] = 1
        outcome = tree.node_i[outcome, N_NEXT_OUTCOME]
    cell = tree.node_i[child, N_HOO_CELL]
    if cell != NO_CELL:
        tree.cell_f[cell, C_X_RAW] = worst_q
        tree.cell_i[cell, C_EDGE] = NO_NODE


@numba.njit(cache=True, nogil=True)
def propose_edge(tree, params, node, rng):
    """A new (action, tau) for ``node`` by the configured proposal, the action into
    ``tree.draw``; cell is NO_CELL outside HOO.

    Returns (tau, cell, ok).
    """
    kind = params.proposal
    if kind == PROPOSAL_HOO:
        first = tree.node_i[node, N_PROPOSED] == 0
        tau, cell = propose(tree, params, node, rng)
        if first and cell != NO_CELL and params.n_actions == 0:
            tau = plan_edge(tree, params, node, tau)
        # Cells made before a lower hold limit (limit_tau) may still reach past it.
        return min(tau, params.tau_max), cell, cell != NO_CELL
    t_lo = params.tau_min
    tau = t_lo + randint(rng, params.tau_max - t_lo + 1)
    if kind == PROPOSAL_UNTRIED:
        tree.draw[0] = tree.node_i[node, N_PROPOSED]
    else:
        random_action(params.n_actions, tree.box, rng, tree.draw, 0)
    return tau, NO_CELL, True


@numba.njit(cache=True, nogil=True)
def plan_edge(tree, params, node, tau):
    """The first edge of a box node's HOO: the incumbent plan's action at the node's time,
    held as long as the plan holds it (within the tau range), instead of a uniform point of
    the whole HOO root cell (which the split that follows still covers). Without a plan
    there, the proposed action and ``tau``. Returns the hold."""
    t = tree.node_i[node, N_TIME] - tree.node_i[tree.meta_i[M_ROOT], N_TIME]
    plan_len = tree.meta_i[M_PLAN_LEN]
    if t >= plan_len:
        return tau
    dim = tree.draw.shape[0]
    plan = tree.plan
    tree.draw[:] = plan[t * dim : (t + 1) * dim]
    run = 1
    while t + run < plan_len and _same_action(plan, t * dim, (t + run) * dim, dim):
        run += 1
    return min(max(run, params.tau_min), params.tau_max)


@numba.njit(cache=True, nogil=True)
def _same_action(actions, i, j, dim):
    """The actions at ``actions[i:i + dim]`` and ``actions[j:j + dim]`` are equal."""
    for k in range(dim):  # noqa: SIM110 (a compiled loop; all() over a generator is not)
        if actions[i + k] != actions[j + k]:
            return False
    return True


@numba.njit(cache=True, nogil=True)
def expand(tree, params, node, rng):
    """Add one child edge to ``node`` (pruning the worst child at the cap); NO_NODE if none."""
    tau, cell, ok = propose_edge(tree, params, node, rng)
    if not ok:
        return NO_NODE
    if tree.node_i[node, N_CHILDREN] >= params.max_children:
        prune_worst(tree, node)
    child = tree.meta_i[M_NODES]
    tree.meta_i[M_NODES] = child + 1
    init_node(tree, child, node, tau, tree.node_i[node, N_TIME] + tau)
    for i in range(tree.draw.shape[0]):
        tree.node_f[child, N_ACTION + i] = tree.draw[i]
    tree.node_i[child, N_HOO_CELL] = cell
    if cell != NO_CELL:
        tree.cell_i[cell, C_EDGE] = child
    tree.kids[node, tree.node_i[node, N_CHILDREN]] = child
    tree.node_i[node, N_CHILDREN] += 1
    tree.node_i[node, N_PROPOSED] += 1
    return child


@numba.njit(cache=True, nogil=True)
def descend(tree, params, rng):
    """Selection and expansion: walk down by UCB1 until a node may widen, and widen it.

    Returns:
        (path length, expanded): ``path[:length]`` holds the node ids from the root; the last
        one is a new child whose state is still to be computed when ``expanded`` is true.
    """
    root = tree.meta_i[M_ROOT]
    horizon = tree.node_i[root, N_TIME] + params.depth
    node = root
    tree.path[0] = root
    length = 1
    # A full tree (SSPConfig.max_tree_bytes) adds no node: simulations still run, from
    # the leaves there are.
    room = has_room(tree, params)
    if not room:
        tree.meta_i[M_NO_ROOM] += 1
    while tree.node_i[node, N_TERMINAL] == 0 and tree.node_i[node, N_TIME] < horizon:
        if room and widening_allows(tree, params, node):
            child = expand(tree, params, node, rng)
            if child != NO_NODE:
                tree.path[length] = child
                return length + 1, True
        if tree.node_i[node, N_CHILDREN] == 0:
            break
        edge = ucb1_select(tree, params, node)
        node = edge
        if params.state_k > 0.0:
            node, new = widen_state(tree, params, edge, rng, room)
            if new:
                tree.path[length] = node
                return length + 1, True
        tree.path[length] = node
        length += 1
    return length, False


@numba.njit(cache=True, nogil=True)
def has_room(tree, params):
    """Room for one more node and the HOO cells one expansion may add, in the arrays and
    in the byte budget, which nodes and cells share as the search needs them."""
    nodes = tree.meta_i[M_NODES] + 1
    cells = tree.meta_i[M_CELLS] + 5 + params.n_actions
    used = nodes * params.node_bytes + cells * params.cell_bytes
    return (
        nodes <= tree.node_i.shape[0] and cells <= tree.cell_i.shape[0] and used <= params.max_bytes
    )


@numba.njit(cache=True, nogil=True)
def widen_state(tree, params, edge, rng, room):
    """State progressive widening (MCTS.jl's DPW) for a stochastic model: the edge's visit N
    allows ceil(k * N**alpha) sampled outcomes; below that a new outcome node is added (its
    state still to be sampled), else one of the outcomes is drawn uniformly.

    Returns (node, new).
    """
    n_out = tree.node_i[edge, N_OUTCOMES]
    visits = max(tree.node_i[edge, N_VISITS], 1)
    if room and n_out < math.ceil(params.state_k * visits**params.state_alpha):
        node = tree.meta_i[M_NODES]
        tree.meta_i[M_NODES] = node + 1
        parent = tree.node_i[edge, N_PARENT]
        tau = tree.node_i[edge, N_TAU]
        time = tree.node_i[parent, N_TIME] + tau
        init_node(tree, node, parent, tau, time)
        tree.node_f[node, N_ACTION:] = tree.node_f[edge, N_ACTION:]
        tree.node_i[node, N_PRIMARY] = edge
        tree.node_i[node, N_NEXT_OUTCOME] = tree.node_i[edge, N_NEXT_OUTCOME]
        tree.node_i[edge, N_NEXT_OUTCOME] = node
        tree.node_i[edge, N_OUTCOMES] = n_out + 1
        return node, True
    node = edge
    for _ in range(randint(rng, n_out)):
        node = tree.node_i[node, N_NEXT_OUTCOME]
    return node, False


@numba.njit(cache=True, nogil=True)
def record_transition(tree, child, reward, steps, terminal):
    """Store what the model said about a new edge: discounted reward and steps really run."""
    tree.node_f[child, N_REWARD] = reward
    tree.node_i[child, N_STEPPED] = steps
    if not terminal and steps < tree.node_i[child, N_TAU]:
        tree.node_i[child, N_TAU] = steps  # cut at the horizon: the edge is what was simulated
    tree.node_i[child, N_TIME] = tree.node_i[tree.node_i[child, N_PARENT], N_TIME] + steps
    tree.node_i[child, N_TERMINAL] = 1 if terminal else 0


@numba.njit(cache=True, nogil=True)
def rollout_steps(tree, params, node):
    """Base steps left to the horizon below ``node`` (0 at a terminal)."""
    if tree.node_i[node, N_TERMINAL] == 1:
        return 0
    root = tree.meta_i[M_ROOT]
    return max(tree.node_i[root, N_TIME] + params.depth - tree.node_i[node, N_TIME], 0)


@numba.njit(cache=True, nogil=True)
def hold_steps(tree, params, node):
    """Base steps to run for the new edge into ``node``: its tau, cut at the horizon."""
    root = tree.meta_i[M_ROOT]
    horizon = tree.node_i[root, N_TIME] + params.depth
    return min(tree.node_i[node, N_TAU], horizon - tree.node_i[tree.node_i[node, N_PARENT], N_TIME])


@numba.njit(cache=True, nogil=True)
def stored_rewards(tree, length):
    """This simulation's edge rewards and steps are the ones stored in the tree (a
    deterministic model from an unchanged root)."""
    for k in range(1, length):
        tree.path_r[k] = tree.node_f[tree.path[k], N_REWARD]
        tree.path_n[k] = tree.node_i[tree.path[k], N_STEPPED]


@numba.njit(cache=True, nogil=True)
def backup(tree, params, length, value):
    """Propagate the leaf value up: G <- r_edge + gamma**steps * G at every edge of the path,
    with this simulation's edge rewards ``path_r`` and steps ``path_n``.

    Backup "max" keeps each edge's best G; "mean" its mean G; "bellman" (a stochastic model)
    its mean over samples of r_edge + gamma**steps * V, where V is the best child value of
    the state the sample reached (the search's own choice there, not its exploration).

    Returns the simulation's return from the root state.
    """
    gamma = params.gamma
    mode = params.backup
    g = value
    below = value
    for k in range(length - 1, 0, -1):
        node = tree.path[k]
        disc = gamma ** tree.path_n[k]
        g = tree.path_r[k] + disc * g
        edge = tree.node_i[node, N_PRIMARY]
        tree.node_f[edge, N_VALUE_SUM] += (
            tree.path_r[k] + disc * below if mode == BACKUP_BELLMAN else g
        )
        n = tree.node_i[edge, N_VISITS] + 1
        tree.node_i[edge, N_VISITS] = n
        if mode == BACKUP_MAX:
            tree.node_f[edge, N_VALUE] = g if n == 1 else max(tree.node_f[edge, N_VALUE], g)
        else:
            tree.node_f[edge, N_VALUE] = tree.node_f[edge, N_VALUE_SUM] / n
        tree.node_i[node, N_STATE_VISITS] += 1
        if g < tree.meta_f[MF_Q_MIN]:
            tree.meta_f[MF_Q_MIN] = g
        if g > tree.meta_f[MF_Q_MAX]:
            tree.meta_f[MF_Q_MAX] = g
        if mode == BACKUP_BELLMAN and k > 1:  # the root's value is not backed up further
            parent = tree.node_i[node, N_PARENT]
            best = -np.inf
            for j in range(tree.node_i[parent, N_CHILDREN]):
                best = max(best, tree.node_f[tree.kids[parent, j], N_VALUE])
            below = best
    tree.node_i[tree.path[0], N_VISITS] += 1
    tree.node_i[tree.path[0], N_STATE_VISITS] += 1
    return g


@numba.njit(cache=True, nogil=True)
def rollout_actions(tree, params, rng, t0, steps):
    """The rollout's action for each base step ``t0 .. t0 + steps - 1`` from the root, into
    ``trace``: the incumbent plan's where it has one (unless this rollout explores), else
    uniform actions held ``rollout_hold`` steps."""
    plan_len = tree.meta_i[M_PLAN_LEN]
    follow = plan_len > t0 and uniform(rng) >= params.explore
    hold = params.hold
    n_act = params.n_actions
    trace, plan, box = tree.trace, tree.plan, tree.box  # locals: see _tree._move
    dim = box.shape[1]
    if dim == 1:  # one component: the loop without the components' (8% more simulations)
        a, lo, hi = 0.0, box[0, 0], box[1, 0]
        for j in range(steps):
            t = t0 + j
            if follow and t < plan_len:
                a = plan[t]
            elif j % hold == 0 or (follow and t == plan_len):
                if n_act > 0:  # noqa: SIM108 (kept apart: measured, not guessed)
                    a = randint(rng, n_act)
                else:
                    a = lo + uniform(rng) * (hi - lo)
            trace[t] = a
        return
    # Element loops, not slice copies: a slice is a new array view per base step.
    for j in range(steps):
        t = t0 + j
        at = t * dim
        if follow and t < plan_len:
            for i in range(dim):
                trace[at + i] = plan[at + i]
        elif j % hold == 0 or (follow and t == plan_len):
            random_action(n_act, box, rng, trace, at)
        else:  # the previous step's action, held
            for i in range(dim):
                trace[at + i] = trace[at - dim + i]


@numba.njit(cache=True, nogil=True)
def offer_plan(tree, length, g, end):
    """Make this simulation the incumbent plan if its return ``g`` beats the incumbent's.

    ``trace[t]`` already holds the rollout's actions; the tree edges of ``path`` fill the
    steps before it. ``end`` is the base step (from the root) where the simulation stopped.
    """
    if not g > tree.meta_f[MF_PLAN_VALUE]:
        return
    dim = tree.draw.shape[0]
    root_time = tree.node_i[tree.path[0], N_TIME]
    for k in range(1, length):
        node = tree.path[k]
        t = tree.node_i[tree.node_i[node, N_PARENT], N_TIME] - root_time
        for j in range(tree.node_i[node, N_STEPPED]):
            at = (t + j) * dim
            for i in range(dim):
                tree.trace[at + i] = tree.node_f[node, N_ACTION + i]
    tree.plan[: end * dim] = tree.trace[: end * dim]
    tree.meta_i[M_PLAN_LEN] = end
    tree.meta_f[MF_PLAN_VALUE] = g


@numba.njit(cache=True, nogil=True)
def random_action(n_act, box, rng, out, at):
    """A uniform action into ``out[at:at + dim]``: one of ``n_act`` indices, or (``n_act``
    0) a point of the ``box`` (2, dim)."""
    if n_act > 0:
        out[at] = randint(rng, n_act)
        return
    for j in range(box.shape[1]):
        lo = box[0, j]
        out[at + j] = lo + uniform(rng) * (box[1, j] - lo)


@numba.njit(cache=True, nogil=True)
def noisy(action, rng, noise):
    """The action a stochastic model applies: ``action`` plus N(0, noise**2) (noise 0: as is)."""
    if noise > 0.0:
        return action + noise * normal(rng)
    return action


@numba.njit(cache=True, nogil=True)
def noisy_actions(actions, rng, noise):
    """``actions`` with this simulation's noise drawn for each base step, in order (a new
    array; ``actions`` itself when ``noise`` is 0)."""
    if noise == 0.0:
        return actions
    out = np.empty(actions.shape[0])
    for t in range(actions.shape[0]):
        out[t] = actions[t] + noise * normal(rng)
    return out
