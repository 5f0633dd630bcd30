"""Known-answer and invariant tests of the HOO trees (paper eqs. 2-4)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from anytime_mcts import Discrete, SSPConfig, SSPPlanner
from anytime_mcts import _tree as T
from anytime_mcts._hoo import hoo_root, propose, refresh
from anytime_mcts._rng import new_rng
from anytime_mcts._tree import pack_params


def _run_hoo(f, n_pulls, *, tau=(1, 1), n_actions=0, a=(0.0, 1.0), seed=0):
    """Drive one HOO tree alone: every proposal becomes an edge whose value is f(a, tau)."""
    cfg = SSPConfig(tau_min=tau[0], tau_max=tau[1], depth=max(tau[1], 1), hoo_c=0.5, hoo_v1=1.0)
    box = ((a[0],), (a[1],))
    tree = T.new_tree(n_pulls + 2, 8 * n_pulls + 64, n_pulls + 1, cfg.depth, 1, box)
    T.set_root(tree, np.zeros(1))
    params = pack_params(cfg, n_actions, n_pulls)
    rng = new_rng(seed)
    values = []
    for _ in range(n_pulls):
        t, cell = propose(tree.ref, params, 0, rng)
        assert cell != T.NO_CELL
        action = float(tree.draw[0])
        child = int(tree.meta_i[T.M_NODES])
        tree.meta_i[T.M_NODES] += 1
        T.init_node(tree.ref, child, 0, t, t)
        tree.node_f[child, T.N_ACTION] = action
        v = f(action, t)
        values.append(v)
        tree.node_i[child, T.N_VISITS] = 1
        tree.node_f[child, T.N_VALUE_SUM] = tree.node_f[child, T.N_VALUE] = v
        tree.cell_i[cell, T.C_EDGE] = child
        tree.meta_f[T.MF_Q_MIN], tree.meta_f[T.MF_Q_MAX] = min(values), max(values)
    root = hoo_root(tree.ref, params, 0)
    refresh(tree.ref, params, root)
    return tree, int(root)


def _most_pulled_leafward(tree, root, depth):
    """Follow the most pulled child ``depth`` levels down from the root cell."""
    c = root
    for _ in range(depth):
        n = tree.cell_i[c, T.C_NUM_CHILDREN]
        if n == 0:
            break
        first = tree.cell_i[c, T.C_FIRST_CHILD]
        c = max(range(first, first + n), key=lambda j: tree.cell_i[j, T.C_PULLS])
    return c


def test_hoo_1d_concentrates_on_the_maximum():
    tree, root = _run_hoo(lambda a, t: -abs(a - 0.71), 400)
    c = _most_pulled_leafward(tree, root, 5)
    lo, hi = tree.cell_f[c, T.C_A_LO], tree.cell_f[c, T.C_A_LO + 1]
    assert tree.cell_i[c, T.C_DEPTH] == 5
    assert lo <= 0.71 <= hi, (lo, hi)


def test_hoo_2d_splits_four_ways_and_finds_the_peak():
    f = lambda a, t: -((a - 0.2) ** 2) - 0.02 * (t - 7) ** 2  # noqa: E731
    tree, root = _run_hoo(f, 600, tau=(1, 10))
    assert tree.cell_i[root, T.C_NUM_CHILDREN] == 4
    c = _most_pulled_leafward(tree, root, 3)
    assert tree.cell_f[c, T.C_A_LO] <= 0.2 <= tree.cell_f[c, T.C_A_LO + 1]
    assert tree.cell_i[c, T.C_TAU_LO] <= 7 <= tree.cell_i[c, T.C_TAU_HI]


def test_a_cell_is_split_when_a_proposal_passes_it_again():
    """A leaf holds a point after one proposal and is split by the next that comes through
    it: a split cell has at least two pulls, and leaves no proposal passed again have no
    children in the tree (an eager split made four for every point)."""
    tree, _ = _run_hoo(lambda a, t: -abs(a - 0.3), 200, tau=(1, 8))
    n = tree.num_cells
    split = tree.cell_i[:n, T.C_NUM_CHILDREN] > 0
    assert split.sum() > 10
    assert tree.cell_i[:n, T.C_PULLS][split].min() >= 2
    assert np.all(tree.cell_i[:n, T.C_HAS_X][split] == 1)
    leaves_with_point = ~split & (tree.cell_i[:n, T.C_HAS_X] == 1)
    assert leaves_with_point.sum() > 0
    # One proposal alone: the root cell holds its point and is not split yet.
    one, one_root = _run_hoo(lambda a, t: 0.0, 1, tau=(1, 8))
    assert one.num_cells == 1 and one.cell_i[one_root, T.C_NUM_CHILDREN] == 0


def test_tau_is_not_split_below_one_step():
    tree, _ = _run_hoo(lambda a, t: -abs(a - 0.5), 300, tau=(1, 4))
    n = tree.num_cells
    widths = tree.cell_i[:n, T.C_TAU_HI] - tree.cell_i[:n, T.C_TAU_LO]
    assert widths.min() == 0
    for c in range(n):
        k = tree.cell_i[c, T.C_NUM_CHILDREN]
        if k:
            expected = 4 if widths[c] > 0 else 2
            assert k == expected, (c, widths[c], k)


def test_hoo_invariants_r_hat_b_value_and_pulls(peak_model):
    planner = SSPPlanner(peak_model, SSPConfig(depth=20, tau_max=5), seed=3)
    planner.reset(np.zeros(1))
    planner.improve(3000)
    tree = planner._tree
    params = planner._params
    root_cell = int(tree.node_i[tree.root, T.N_HOO_ROOT])
    refresh(tree.ref, params, root_cell)
    ci, cf = tree.cell_i, tree.cell_f
    n_total = ci[root_cell, T.C_PULLS]
    cells = [c.pulls for c in planner.hoo_cells()]
    assert n_total == tree.node_i[tree.root, T.N_PROPOSED] == cells[0]
    checked = 0
    for c in range(tree.num_cells):
        if ci[c, T.C_OWNER] != tree.root or ci[c, T.C_PULLS] == 0:
            continue
        first, k = ci[c, T.C_FIRST_CHILD], ci[c, T.C_NUM_CHILDREN]
        kids = range(first, first + k)
        assert ci[c, T.C_PULLS] == ci[c, T.C_HAS_X] + sum(ci[j, T.C_PULLS] for j in kids)
        edge = ci[c, T.C_EDGE]
        raw = tree.node_f[edge, T.N_VALUE] if edge != T.NO_NODE else cf[c, T.C_X_RAW]
        lo, hi = tree.meta_f[T.MF_Q_MIN], tree.meta_f[T.MF_Q_MAX]
        x = (raw - lo) / (hi - lo)
        r_hat = (x * ci[c, T.C_HAS_X] + sum(ci[j, T.C_PULLS] * cf[j, T.C_R] for j in kids)) / ci[
            c, T.C_PULLS
        ]
        assert cf[c, T.C_R] == pytest.approx(r_hat, rel=1e-12, abs=1e-12)
        u = (
            r_hat
            + 0.5 * math.sqrt(2 * math.log(n_total) / ci[c, T.C_PULLS])
            + 0.5 ** ci[c, T.C_DEPTH]
        )
        if k:
            assert cf[c, T.C_B] == pytest.approx(min(u, max(cf[j, T.C_B] for j in kids)))
        checked += 1
    assert checked > 20


def test_discrete_actions_times_tau_partition():
    class Three:
        action_space = Discrete(3)

        def step(self, s, a):
            return s + 1, float(a == 2), False

    planner = SSPPlanner(Three(), SSPConfig(tau_min=1, tau_max=6, depth=12), seed=0)
    planner.reset(0)
    planner.improve(800)
    cells = planner.hoo_cells()
    root, tops = cells[0], cells[1:4]
    assert (root.tau_lo, root.tau_hi) == (1, 6)
    assert [c.a_lo for c in tops] == [0, 1, 2]
    assert all((c.tau_lo, c.tau_hi, c.depth) == (1, 6, 1) for c in tops)
    for action in range(3):
        leaves = sorted(
            (c.tau_lo, c.tau_hi) for c in cells if c.is_leaf and c.a_lo == action and c.depth >= 1
        )
        covered = [t for lo, hi in leaves for t in range(lo, hi + 1)]
        assert covered == list(range(1, 7)), (action, leaves)
    assert all(isinstance(e.action, int) and 1 <= e.tau <= 6 for e in planner.root_edges())


def _run_hoo_box(f, n_pulls, low, high, seed=0):
    """One HOO tree over a vector box (tau fixed at 1); every proposal's value is f(a)."""
    cfg = SSPConfig(tau_min=1, tau_max=1, depth=1, hoo_c=0.5, hoo_v1=1.0)
    tree = T.new_tree(n_pulls + 2, 8 * n_pulls + 64, n_pulls + 1, 1, 1, (low, high))
    T.set_root(tree, np.zeros(1))
    params = pack_params(cfg, 0, n_pulls)
    rng, values, actions = new_rng(seed), [], []
    for _ in range(n_pulls):
        t, cell = propose(tree.ref, params, 0, rng)
        a = tree.draw.copy()
        child = int(tree.meta_i[T.M_NODES])
        tree.meta_i[T.M_NODES] += 1
        T.init_node(tree.ref, child, 0, t, t)
        tree.node_f[child, T.N_ACTION :] = a
        v = f(a)
        values.append(v)
        actions.append(a)
        tree.node_i[child, T.N_VISITS] = 1
        tree.node_f[child, T.N_VALUE_SUM] = tree.node_f[child, T.N_VALUE] = v
        tree.cell_i[cell, T.C_EDGE] = child
        tree.meta_f[T.MF_Q_MIN], tree.meta_f[T.MF_Q_MAX] = min(values), max(values)
    return tree, np.array(actions)


def test_a_vector_box_is_halved_one_component_at_a_time_and_the_peak_is_found():
    """Three components: a cell at depth h is half its parent along component (h-1) mod 3,
    every proposal lies in the box, and the proposals crowd around the peak (their median
    distance to it 0.8, against 1.44 for uniform draws)."""
    low, high = (-1.0, 0.0, 2.0), (1.0, 4.0, 3.0)
    peak = np.array([0.4, 3.1, 2.2])
    tree, actions = _run_hoo_box(lambda a: -float(np.sum((a - peak) ** 2)), 600, low, high)
    assert np.all(actions >= low) and np.all(actions <= high)
    n, dim = tree.num_cells, 3
    lo = tree.cell_f[:n, T.C_A_LO : T.C_A_LO + dim]
    hi = tree.cell_f[:n, T.C_A_LO + dim : T.C_A_LO + 2 * dim]
    assert np.array_equal(lo[0], low) and np.array_equal(hi[0], high)
    checked = 0
    for c in range(n):
        first, k = tree.cell_i[c, T.C_FIRST_CHILD], tree.cell_i[c, T.C_NUM_CHILDREN]
        if k == 0:
            continue
        axis = tree.cell_i[c, T.C_DEPTH] % dim
        for j in range(first, first + k):
            widths = hi[j] - lo[j]
            assert widths[axis] == pytest.approx(0.5 * (hi[c] - lo[c])[axis])
            others = np.arange(dim) != axis
            assert np.array_equal(widths[others], (hi[c] - lo[c])[others])
            checked += 1
    assert checked > 50
    uniform = np.random.default_rng(0).uniform(low, high, (10_000, dim))
    spread = np.median(np.linalg.norm(uniform - peak, axis=1))  # 1.44
    assert np.median(np.linalg.norm(actions[-300:] - peak, axis=1)) < 0.65 * spread
