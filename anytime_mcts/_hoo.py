"""HOO trees of the search nodes: lazy refresh of R-hat, U and B, and proposal of (a, tau).

Box actions: a cell covers a box of actions times [tau_lo, tau_hi] and splits both at once
into four children (two along a once tau is a single step), halving one component of the
action: the component (depth mod action_dim), so that a vector action's cells shrink along
every component in turn (the only one for a scalar action). Discrete actions: the root has one child
per action, and each of those is a 1-D binary HOO over tau. A cell that holds a point is
split when the next proposal passes through it.
"""

import math

import numba
import numpy as np

from ._rng import randint, uniform
from ._tree import (
    C_A_LO,
    C_ACTION,
    C_B,
    C_DEPTH,
    C_EDGE,
    C_FIRST_CHILD,
    C_HAS_X,
    C_NUM_CHILDREN,
    C_OWNER,
    C_PULLS,
    C_R,
    C_TAU_HI,
    C_TAU_LO,
    C_X_RAW,
    M_CELLS,
    MF_Q_MAX,
    MF_Q_MIN,
    N_HOO_ROOT,
    N_VALUE,
    NO_CELL,
    NO_NODE,
    hoo_cells,
)


@numba.njit(cache=True, nogil=True)
def normalize(tree, q):
    """A return mapped to [0, 1] by the tree's min-max range (0.5 while the range is empty)."""
    lo = tree.meta_f[MF_Q_MIN]
    hi = tree.meta_f[MF_Q_MAX]
    if hi > lo:
        return (q - lo) / (hi - lo)
    return 0.5


@numba.njit(cache=True, nogil=True)
def _new_cell(tree, src, axis, upper, tau_lo, tau_hi):
    """A new leaf cell below cell ``src`` (its owner, its action, a level deeper) over
    [tau_lo, tau_hi], with ``src``'s action bounds and component ``axis`` of them halved
    (the upper half if ``upper``; axis -1: none). ``src`` NO_CELL: a HOO root over the
    tree's whole box, whose owner the caller sets."""
    c = tree.meta_i[M_CELLS]
    tree.meta_i[M_CELLS] = c + 1
    tree.cell_i[c, :] = 0
    tree.cell_i[c, C_FIRST_CHILD] = NO_CELL
    tree.cell_i[c, C_EDGE] = NO_NODE
    tree.cell_i[c, C_TAU_LO] = tau_lo
    tree.cell_i[c, C_TAU_HI] = tau_hi
    if src == NO_CELL:
        tree.cell_i[c, C_ACTION] = -1
    else:
        tree.cell_i[c, C_DEPTH] = tree.cell_i[src, C_DEPTH] + 1
        tree.cell_i[c, C_ACTION] = tree.cell_i[src, C_ACTION]
        tree.cell_i[c, C_OWNER] = tree.cell_i[src, C_OWNER]
    dim = tree.draw.shape[0]
    for j in range(dim):
        if src == NO_CELL:
            lo, hi = tree.box[0, j], tree.box[1, j]
        else:
            lo, hi = tree.cell_f[src, C_A_LO + j], tree.cell_f[src, C_A_LO + dim + j]
        if j == axis:
            mid = 0.5 * (lo + hi)
            if upper:
                lo = mid
            else:
                hi = mid
        tree.cell_f[c, C_A_LO + j] = lo
        tree.cell_f[c, C_A_LO + dim + j] = hi
    tree.cell_f[c, C_X_RAW] = 0.0
    tree.cell_f[c, C_R] = 0.0
    tree.cell_f[c, C_B] = np.inf
    return c


@numba.njit(cache=True, nogil=True)
def hoo_root(tree, params, node):
    """The root cell of ``node``'s HOO tree, made on first use."""
    root = tree.node_i[node, N_HOO_ROOT]
    if root != NO_CELL:
        return root
    t_lo = params.tau_min
    t_hi = params.tau_max
    n_act = params.n_actions
    root = _new_cell(tree, NO_CELL, -1, False, t_lo, t_hi)
    tree.cell_i[root, C_OWNER] = node
    if n_act > 0:
        first = tree.meta_i[M_CELLS]
        for a in range(n_act):
            child = _new_cell(tree, root, -1, False, t_lo, t_hi)
            tree.cell_i[child, C_ACTION] = a
        tree.cell_i[root, C_FIRST_CHILD] = first
        tree.cell_i[root, C_NUM_CHILDREN] = n_act
    tree.node_i[node, N_HOO_ROOT] = root
    return root


@numba.njit(cache=True, nogil=True)
def _splittable(tree, c):
    # Box cells can always halve along a; discrete cells only along tau.
    return tree.cell_i[c, C_ACTION] < 0 or tree.cell_i[c, C_TAU_HI] > tree.cell_i[c, C_TAU_LO]


@numba.njit(cache=True, nogil=True)
def refresh(tree, params, root):
    """Recompute R-hat (eq. 4), U (eq. 2) and B (eq. 3) of every cell under ``root``.

    X-bar of a cell is the current normalized mean return of the edge it proposed, or the
    frozen mean of that edge once it was pruned. Children come after parents in ``scratch``,
    so one reverse pass is bottom-up.
    """
    c_hoo = params.hoo_c
    v1 = params.hoo_v1
    rho = params.hoo_rho
    n_total = tree.cell_i[root, C_PULLS]
    log_n = math.log(max(n_total, 1))
    size = hoo_cells(tree, root, tree.scratch, 0)
    for k in range(size - 1, -1, -1):
        c = tree.scratch[k]
        n = tree.cell_i[c, C_PULLS]
        if n == 0:
            tree.cell_f[c, C_R] = 0.0
            tree.cell_f[c, C_B] = np.inf
            continue
        total = 0.0
        if tree.cell_i[c, C_HAS_X] == 1:
            edge = tree.cell_i[c, C_EDGE]
            raw = tree.node_f[edge, N_VALUE] if edge != NO_NODE else tree.cell_f[c, C_X_RAW]
            total += normalize(tree, raw)
        b_max = -np.inf
        first = tree.cell_i[c, C_FIRST_CHILD]
        for j in range(tree.cell_i[c, C_NUM_CHILDREN]):
            ch = first + j
            total += tree.cell_i[ch, C_PULLS] * tree.cell_f[ch, C_R]
            b_max = max(b_max, tree.cell_f[ch, C_B])
        r_hat = total / n
        u = r_hat + c_hoo * math.sqrt(2.0 * log_n / n) + v1 * rho ** tree.cell_i[c, C_DEPTH]
        tree.cell_f[c, C_R] = r_hat
        if tree.cell_i[c, C_NUM_CHILDREN] > 0:
            tree.cell_f[c, C_B] = min(u, b_max)
        elif _splittable(tree, c) or tree.cell_i[c, C_EDGE] == NO_NODE:
            tree.cell_f[c, C_B] = u
        else:
            # A single point already in the tree: proposing it again would duplicate an edge.
            tree.cell_f[c, C_B] = -np.inf


@numba.njit(cache=True, nogil=True)
def _split(tree, c):
    t_lo = tree.cell_i[c, C_TAU_LO]
    t_hi = tree.cell_i[c, C_TAU_HI]
    first = tree.meta_i[M_CELLS]
    t_mid = (t_lo + t_hi) // 2
    if tree.cell_i[c, C_ACTION] >= 0:
        _new_cell(tree, c, -1, False, t_lo, t_mid)
        _new_cell(tree, c, -1, False, t_mid + 1, t_hi)
    else:
        axis = tree.cell_i[c, C_DEPTH] % tree.draw.shape[0]
        for upper in (False, True):
            if t_hi > t_lo:
                _new_cell(tree, c, axis, upper, t_lo, t_mid)
                _new_cell(tree, c, axis, upper, t_mid + 1, t_hi)
            else:
                _new_cell(tree, c, axis, upper, t_lo, t_hi)
    tree.cell_i[c, C_FIRST_CHILD] = first
    tree.cell_i[c, C_NUM_CHILDREN] = tree.meta_i[M_CELLS] - first


@numba.njit(cache=True, nogil=True)
def propose(tree, params, node, rng):
    """Follow the largest B-values to a leaf cell without a point and sample (a, tau) in it,
    the action into ``tree.draw``; a leaf that already holds one is split on the way.

    Returns:
        (tau, cell), or (0, NO_CELL) when every point of the HOO is in the tree.
    """
    root = hoo_root(tree, params, node)
    refresh(tree, params, root)
    if tree.cell_f[root, C_B] == -np.inf:
        return 0, NO_CELL
    c = root
    while True:
        if tree.cell_i[c, C_NUM_CHILDREN] == 0:
            # HOO splits a leaf once it holds a point. Splitting when the next proposal
            # comes through it makes the same choices, with the same draws, and leaves out
            # the children of leaves that no proposal ever passes again: three quarters of
            # the cells, which every refresh and every re-rooting would walk.
            if tree.cell_i[c, C_HAS_X] == 0 or not _splittable(tree, c):
                break
            _split(tree, c)
        tree.cell_i[c, C_PULLS] += 1
        first = tree.cell_i[c, C_FIRST_CHILD]
        best = first
        best_b = tree.cell_f[first, C_B]
        ties = 1
        for j in range(1, tree.cell_i[c, C_NUM_CHILDREN]):
            b = tree.cell_f[first + j, C_B]
            if b > best_b:
                best, best_b, ties = first + j, b, 1
            elif b == best_b:
                ties += 1
                if randint(rng, ties) == 0:
                    best = first + j
        c = best
    tree.cell_i[c, C_PULLS] += 1
    tree.cell_i[c, C_HAS_X] = 1
    t_lo = tree.cell_i[c, C_TAU_LO]
    tau = t_lo + randint(rng, tree.cell_i[c, C_TAU_HI] - t_lo + 1)
    if tree.cell_i[c, C_ACTION] >= 0:
        tree.draw[0] = tree.cell_i[c, C_ACTION]
    else:
        dim = tree.draw.shape[0]
        for j in range(dim):
            lo = tree.cell_f[c, C_A_LO + j]
            tree.draw[j] = lo + uniform(rng) * (tree.cell_f[c, C_A_LO + dim + j] - lo)
    return tau, c
