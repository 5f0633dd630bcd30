"""Known-answer tests of the search: bandits, a hold-for-tau MDP, widening, pruning, reuse."""

from __future__ import annotations

import dataclasses
import math

import numba
import numpy as np
import pytest
from conftest import BanditModel, HoldModel

import plants
from anytime_mcts import (
    ActionNoise,
    Box,
    ConfigError,
    ModelError,
    PlannerStateError,
    SSPConfig,
    SSPPlanner,
    preset,
)
from anytime_mcts import _tree as T


def test_uct_finds_the_best_arm():
    means = [0.80, 0.10, 0.85, 0.79, 0.30]
    planner = SSPPlanner(BanditModel(means), preset("uct", depth=1), seed=0)
    planner.reset(0)
    planner.improve(500)
    decision = planner.decide()
    assert decision.action == 2
    assert decision.tau == 1
    edges = planner.root_edges()
    assert sorted(e.action for e in edges) == [0, 1, 2, 3, 4]  # every action tried
    assert decision.visits == max(e.visits for e in edges)
    assert decision.value == pytest.approx(0.85)


@pytest.mark.parametrize("seed", range(5))
def test_ssp_finds_the_hold_that_reaches_the_goal(seed):
    planner = SSPPlanner(
        HoldModel(goal=5), preset("ssp", tau_max=8, depth=8, gamma=0.95), seed=seed
    )
    planner.reset(0)
    planner.improve(3000)
    decision = planner.decide()
    assert (decision.action, decision.tau) == (1, 5)
    assert 0.6 < decision.value <= 0.95**5 + 1e-12  # a mean: exploration below costs a little


def test_one_step_planners_cannot_hold():
    planner = SSPPlanner(HoldModel(goal=5), preset("uct", depth=8, gamma=0.95), seed=0)
    planner.reset(0)
    planner.improve(3000)
    assert planner.decide().tau == 1


def test_widening_cap_and_pruning(peak_model):
    cfg = SSPConfig(max_children=3, widening_k=2.0, widening_alpha=0.5, depth=10, tau_max=3)
    planner = SSPPlanner(peak_model, cfg, seed=1)
    planner.reset(np.zeros(1))
    planner.improve(400)
    tree = planner._tree
    n = tree.num_nodes
    ni = tree.node_i[:n]
    visits = np.maximum(ni[:, T.N_VISITS], 1)
    # Progressive widening bounds the proposals of every node.
    assert np.all(ni[:, T.N_PROPOSED] <= np.ceil(2.0 * visits**0.5))
    # The child cap holds, and the root pruned to keep it.
    assert ni[:, T.N_CHILDREN].max() <= 3
    root = tree.root
    assert ni[root, T.N_PROPOSED] > 3
    # The root widens whenever allowed: after the last simulation (root seen 399 times before).
    assert ni[root, T.N_PROPOSED] == math.ceil(2.0 * 399**0.5)
    pruned = np.flatnonzero((ni[:, T.N_PARENT] == root) & (ni[:, T.N_PRUNED] == 1))
    assert len(pruned) == ni[root, T.N_PROPOSED] - ni[root, T.N_CHILDREN]
    # A pruned edge's HOO cell is unlinked but keeps its pull and frozen value.
    for child in pruned:
        cell = ni[child, T.N_HOO_CELL]
        assert tree.cell_i[cell, T.C_EDGE] == T.NO_NODE
        assert tree.cell_i[cell, T.C_PULLS] >= 1
        assert tree.cell_f[cell, T.C_X_RAW] <= 0.0


def test_pruning_drops_the_lowest_valued_child():
    means = [0.9, 0.1, 0.5]
    cfg = preset("pw", max_children=2, widening_k=math.inf, depth=1)
    planner = SSPPlanner(BanditModel(means), cfg, seed=0)
    planner.reset(0)
    planner.improve(60)
    values = sorted(e.value for e in planner.root_edges())
    # With two slots the 0.1 arm never survives a proposal of a better one.
    assert values[-1] == pytest.approx(0.9)
    assert len(values) == 2


def test_terminal_edges_end_the_path():
    planner = SSPPlanner(BanditModel([1.0, 2.0]), preset("uct", depth=5), seed=0)
    planner.reset(0)
    planner.improve(50)
    assert all(e.terminal for e in planner.root_edges())
    tree = planner._tree
    assert tree.num_nodes == 3  # root and two terminal children, nothing below


def test_same_seed_same_search_and_other_seed_differs(peak_model):
    def run(seed):
        p = SSPPlanner(peak_model, SSPConfig(depth=15), seed=seed)
        p.reset(np.zeros(1))
        p.improve(700)
        return [(e.action, e.tau, e.visits) for e in p.root_edges()], p.decide()

    assert run(7) == run(7)
    assert run(7)[0] != run(8)[0]


def test_advance_keeps_the_subtree_and_rebuilds_on_mismatch(peak_model):
    planner = SSPPlanner(peak_model, SSPConfig(depth=20), seed=0)
    planner.reset(np.zeros(1))
    planner.improve(2000)
    d = planner.decide()
    predicted = planner.predicted_state(d)
    assert predicted[0] == d.tau  # PeakModel counts steps
    assert planner.advance(d, observed_state=predicted.copy())
    tree = planner._tree
    assert tree.node_i[tree.root, T.N_VISITS] == d.visits
    n = tree.num_nodes
    # The kept subtree is consistent: every child's parent lists it, every cell has an owner.
    for node in range(n):
        for k in tree.kids[node, : tree.node_i[node, T.N_CHILDREN]]:
            assert tree.node_i[k, T.N_PARENT] == node
    assert np.all(tree.cell_i[: tree.num_cells, T.C_OWNER] < n)
    planner.improve(100)
    d2 = planner.decide()
    assert not planner.advance(d2, observed_state=np.array([123.0]))
    assert planner._tree.num_nodes == 1
    np.testing.assert_array_equal(planner.root_state, [123.0])


def test_the_value_range_starts_again_from_the_kept_subtree():
    """The normalization's min-max range after an advance is the kept edges' values, not
    the old root's returns, which would compress the differences the new search sees."""
    model = plants.pendulum_model()
    planner = SSPPlanner(model, SSPConfig(depth=50, tau_max=10), seed=0)
    planner.reset(np.array([math.pi, 0.0]))  # hanging: the old root's returns span hundreds
    planner.improve(2000)
    tree = planner._tree
    old_lo, old_hi = tree.meta_f[T.MF_Q_MIN], tree.meta_f[T.MF_Q_MAX]
    planner.advance(planner.decide())
    n = tree.num_nodes
    visited = tree.node_i[1:n, T.N_VISITS] > 0
    values = tree.node_f[1:n, T.N_VALUE][visited]
    assert values.size > 0
    assert tree.meta_f[T.MF_Q_MIN] == values.min()
    assert tree.meta_f[T.MF_Q_MAX] == values.max()
    assert tree.meta_f[T.MF_Q_MAX] - tree.meta_f[T.MF_Q_MIN] < old_hi - old_lo


def _compact_by_scan(tree: T.Tree, root: int) -> dict[str, np.ndarray]:
    """The kept rows after compaction, by the obvious scan over every id (the reference for
    :func:`T.compact`, which walks only the kept subtree)."""
    ni, n, c = tree.node_i, tree.num_nodes, tree.num_cells
    node_map = np.full(n, -1)
    node_map[root] = 0
    for i in range(root + 1, n):
        p = ni[i, T.N_PARENT]
        if p >= root and node_map[p] >= 0 and ni[i, T.N_PRUNED] == 0:
            node_map[i] = node_map.max() + 1
    keep_n = np.flatnonzero(node_map >= 0)
    keep_c = np.flatnonzero(node_map[tree.cell_i[:c, T.C_OWNER]] >= 0)
    cell_map = np.full(c, -1)
    cell_map[keep_c] = np.arange(len(keep_c))

    def remap(ids, mapping):
        return np.where(ids >= 0, np.append(mapping, -1)[ids], ids)

    node_i = ni[keep_n].copy()
    for f in (T.N_PARENT, T.N_PRIMARY, T.N_NEXT_OUTCOME):
        node_i[:, f] = remap(node_i[:, f], node_map)
    for f in (T.N_HOO_ROOT, T.N_HOO_CELL):
        node_i[:, f] = remap(node_i[:, f], cell_map)
    node_i[0, [T.N_PARENT, T.N_HOO_CELL, T.N_PRIMARY, T.N_NEXT_OUTCOME, T.N_OUTCOMES]] = (
        T.NO_NODE, T.NO_CELL, 0, T.NO_NODE, 1,
    )  # fmt: skip
    kids = tree.kids[keep_n]
    live = np.arange(kids.shape[1])[None, :] < node_i[:, T.N_CHILDREN][:, None]
    kids = np.where(live, remap(kids, node_map), T.NO_NODE)
    cell_i = tree.cell_i[keep_c].copy()
    split = cell_i[:, T.C_NUM_CHILDREN] > 0
    cell_i[split, T.C_FIRST_CHILD] = cell_map[cell_i[split, T.C_FIRST_CHILD]]
    cell_i[:, T.C_EDGE] = remap(cell_i[:, T.C_EDGE], node_map)
    cell_i[:, T.C_OWNER] = node_map[cell_i[:, T.C_OWNER]]
    return {
        "node_i": node_i, "node_f": tree.node_f[keep_n].copy(), "kids": kids,
        "cell_i": cell_i, "cell_f": tree.cell_f[keep_c].copy(),
        "states": tree.states[keep_n].copy(),
    }  # fmt: skip


@pytest.mark.parametrize("bound", [1, 2, 2048, 2049, 300_000, 1 << 23])
def test_the_compaction_sorts_ids_as_numpy_does(bound):
    rng = np.random.default_rng(bound)
    for n in (0, 1, min(bound, 5), min(bound, 20_000)):
        ids = rng.choice(bound, n, replace=False).astype(np.int64)
        assert np.array_equal(T._sorted_ids(ids, bound), np.sort(ids))


@pytest.mark.parametrize("noise", [0.0, 0.5])
def test_compaction_keeps_exactly_the_live_subtree(noise):
    """Compaction walks only the kept subtree (its cost does not grow with what is dropped)
    and keeps what a scan of every id keeps: nodes, sampled outcomes, HOO cells, renumbered
    in the same order."""
    model = plants.pendulum_model()
    if noise:
        model = ActionNoise(model, noise)
    planner = SSPPlanner(model, SSPConfig(depth=30, tau_max=6, max_children=4), seed=3)
    planner.reset(np.array([2.0, 0.5]))
    for _ in range(3):
        planner.improve(3000)
        tree = planner._tree
        d = planner.decide()
        want = _compact_by_scan(tree, d.node)
        planner.advance(d)
        kn, kc = tree.num_nodes, tree.num_cells
        assert kn == len(want["node_i"]) > 1 and kc == len(want["cell_i"]) > 0
        for name, rows in want.items():
            got = getattr(tree, name)[: len(rows)]
            np.testing.assert_array_equal(got, rows, err_msg=name)


def test_the_tree_is_reserved_once_and_never_copied_to_grow(peak_model):
    """The arrays are made at the cap when the planner first resets: a search to the cap,
    an advance and a reset keep the same arrays (a copy to grow was the worker's longest
    stall), and tree_bytes counts the rows in use, not the reservation."""
    cfg = SSPConfig(depth=20, tau_max=4, max_tree_bytes=2**21)
    planner = SSPPlanner(peak_model, cfg, seed=0)
    planner.reset(np.zeros(1))
    tree = planner._tree
    arrays = [getattr(tree, name) for name in ("node_i", "node_f", "kids", "cell_i", "states")]
    assert tree.node_i.shape[0] == planner._max_nodes
    planner.improve(10)
    small = planner.decide().tree_bytes
    planner.improve(20_000)
    d = planner.decide()
    # Full: every node row used; cells are reserved for the most one simulation can add.
    assert d.tree_full and 0.8 * 2**21 < d.tree_bytes <= 2**21 and 0 < small < d.tree_bytes / 50
    planner.advance(d)
    planner.improve(100)
    planner.reset(np.ones(1))
    planner.improve(100)
    now = [getattr(tree, name) for name in ("node_i", "node_f", "kids", "cell_i", "states")]
    assert planner._tree is tree and all(a is b for a, b in zip(arrays, now, strict=True))


def test_plain_python_model_runs_the_same_search():
    class PyPeak:
        from anytime_mcts import Box

        action_space = Box(-1.0, 1.0)

        def step(self, s, a):
            return s + 1, -((a - 0.3) ** 2), False

    planner = SSPPlanner(PyPeak(), SSPConfig(depth=10, tau_max=4), seed=0)
    planner.reset(0)
    planner.improve(3000)
    d = planner.decide()
    assert isinstance(d.action, float)
    assert abs(d.action - 0.3) < 0.1
    assert planner.model_steps > 3000


def test_budget_stops_improve(peak_model):
    class Count:
        def exhausted(self, simulations):
            return simulations >= 128

    planner = SSPPlanner(peak_model, SSPConfig(), seed=0)
    planner.reset(np.zeros(1))
    assert planner.improve(budget=Count()) == 128
    assert planner.improve(10, budget=Count()) == 10


def test_misuse_errors_say_what_was_wrong(peak_model):
    planner = SSPPlanner(peak_model, SSPConfig(), seed=0)
    with pytest.raises(PlannerStateError, match="call reset"):
        planner.improve(1)
    with pytest.raises(ModelError, match=r"non-finite entries: \[nan\]"):
        planner.reset(np.array([np.nan]))
    with pytest.raises(ModelError, match=r"shape \(2,\); the model expects \(1,\)"):
        planner.reset(np.zeros(2))
    planner.reset(np.zeros(1))
    with pytest.raises(PlannerStateError, match="no edge to decide on"):
        planner.decide()
    with pytest.raises(ConfigError, match="needs discrete actions"):
        SSPPlanner(peak_model, preset("uct"))


@pytest.mark.parametrize(
    ("changes", "message"),
    [
        ({"tau_min": 0}, "tau_min is 0; allowed: an integer >= 1"),
        ({"tau_min": 5, "tau_max": 3}, r"tau_max is 3; allowed: an integer >= tau_min \(5\)"),
        ({"tau_max": 60}, r"tau_max is 60; allowed: at most depth \(50 base steps\)"),
        ({"gamma": 1.5}, "gamma is 1.5; allowed: 0 < gamma <= 1"),
        ({"hoo_rho": 1.0}, "hoo_rho is 1.0; allowed: 0 < rho < 1"),
        ({"proposal": "best"}, "proposal is 'best'"),
    ],
)
def test_config_validation(changes, message):
    with pytest.raises(ConfigError, match=message):
        SSPConfig(**changes)


def test_unknown_preset_lists_the_known_ones():
    with pytest.raises(ConfigError, match="allowed: pw, pw_hoot, ssp, uct"):
        preset("hoot")


def test_advance_after_a_reset_ignores_stale_child_slots(peak_model):
    planner = SSPPlanner(peak_model, SSPConfig(depth=10, max_children=4), seed=0)
    planner.reset(np.zeros(1))
    planner.improve(3000)  # a big tree whose child slots stay filled
    planner.reset(np.zeros(1))  # a small new tree over the same arrays
    planner.improve(5)
    d = planner.decide()
    assert planner.advance(d)
    planner.improve(50)
    assert planner.decide().visits > 0


class _Flaky:
    """A Python box model that misbehaves in the way ``mode`` says at its ``at``-th step."""

    def __init__(self, mode: str, at: int) -> None:
        self.action_space = Box(-1.0, 1.0)
        self.mode, self.at, self.calls = mode, at, 0

    def step(self, state, action):
        self.calls += 1
        bad = self.calls == self.at
        if bad and self.mode == "raise":
            raise ZeroDivisionError("the model broke once")
        if bad and self.mode == "mutate":
            state[0] += 1.0
        nxt = state + np.array([action])
        reward = -(float(action) ** 2)
        if bad and self.mode == "nan_reward":
            reward = math.nan
        if bad and self.mode == "nan_state":
            nxt = np.array([math.nan])
        if bad and self.mode == "wrong_shape":
            nxt = np.zeros(3)
        return nxt, reward, False


@pytest.mark.parametrize(
    ("mode", "message"),
    [
        ("raise", r"its step raised ZeroDivisionError: the model broke once"),
        ("mutate", r"its step changed the state it was given to \[1\.0\]"),
        ("nan_reward", r"its step returned reward nan"),
        ("nan_state", r"its step returned state \[nan\]"),
        ("wrong_shape", r"its step returned state \[0\.0, 0\.0, 0\.0\]"),
    ],
)
def test_a_model_that_breaks_its_contract_is_named_and_the_planner_recovers(mode, message):
    # The model's first step is the first expansion (depth 1: no rollout steps).
    model = _Flaky(mode, at=1)
    planner = SSPPlanner(model, preset("ssp", depth=1, tau_max=1), seed=0)
    planner.reset(np.zeros(1))
    with pytest.raises(ModelError, match=rf"the model failed: {message} from state \[0\.0\] "
                       r"with action -?\d"):  # fmt: skip
        planner.improve(10)
    assert not planner.can_decide  # the failed edge was taken out again
    assert planner.improve(50) == 50  # and the model works again
    assert abs(planner.decide().action) < 0.3


@numba.njit(cache=True)
def _nan_below(state, action, out):
    # Finite for x < 2, NaN past it: the rollouts that get there fail.
    out[0] = state[0] + action
    return (math.nan if out[0] > 2.0 else -abs(out[0])), False


class _NanModel:
    action_space = Box(0.5, 1.0)
    state_dim = 1
    step_kernel = staticmethod(_nan_below)

    def step(self, state, action):
        out = np.empty(1)
        r, done = _nan_below(np.asarray(state, np.float64), float(action), out)
        return out, r, done


def test_a_compiled_model_returning_nan_is_caught_before_the_backup():
    planner = SSPPlanner(_NanModel(), preset("ssp", depth=6, tau_max=2), seed=0)
    planner.reset(np.zeros(1))
    with pytest.raises(ModelError, match="non-finite reward or state"):
        planner.improve(100)
    edges = planner.root_edges()
    assert all(math.isfinite(e.value) for e in edges)  # no NaN reached a value


def test_advance_follows_the_decided_node_among_equal_edges():
    # PW draws actions at random: its two root edges (the cap for two actions and tau 1)
    # are often the same action.
    for seed in range(20):
        planner = SSPPlanner(HoldModel(3), preset("pw", depth=6), seed=seed)
        planner.reset(0)
        planner.improve(40)
        tree = planner._tree
        ni, nf = tree.node_i, tree.node_f
        kids = [int(c) for c in tree.kids[0, : ni[0, T.N_CHILDREN]]]
        same = [c for c in kids if nf[c, T.N_ACTION] == nf[kids[-1], T.N_ACTION]]
        if len(same) >= 2 and ni[same[0], T.N_STATE_VISITS] != ni[same[-1], T.N_STATE_VISITS]:
            break
    else:
        raise AssertionError("no seed gave two root edges with the same action")
    chosen = same[-1]  # not the first match a search by (action, tau) would find
    visits = int(ni[chosen, T.N_STATE_VISITS])
    d = dataclasses.replace(
        planner.decide(), action=int(nf[chosen, T.N_ACTION]), tau=1, node=chosen
    )
    planner.advance(d)
    assert int(planner._tree.node_i[0, T.N_STATE_VISITS]) == visits
    copy = planner.root_state
    assert copy == planner.root_state  # an int state; vectors are copies (below)


def test_state_accessors_return_copies(peak_model):
    planner = SSPPlanner(peak_model, preset("ssp", depth=5, tau_max=3), seed=0)
    planner.reset(np.zeros(1))
    planner.improve(50)
    d = planner.decide()
    predicted = planner.predicted_state(d)
    predicted[0] = 99.0
    assert planner.predicted_state(d)[0] != 99.0
    root = planner.root_state
    planner.advance(d)  # compaction moves rows
    assert root[0] == 0.0


def test_the_tree_stops_growing_at_its_memory_cap_and_keeps_searching(peak_model):
    cfg = preset("ssp", depth=20, tau_max=3, max_tree_bytes=2**20)
    planner = SSPPlanner(peak_model, cfg, seed=0)
    planner.reset(np.zeros(1))
    assert planner.improve(20_000) == 20_000
    d = planner.decide()
    assert d.tree_full and 0.8 * 2**20 < d.tree_bytes <= 2**20  # the accounting is tight
    assert d.tree_nodes < 20_000 and abs(d.action - 0.3) < 0.15
    planner.advance(d)  # compaction frees room: the next search grows again
    planner.improve(10)
    assert not planner.decide().tree_full or planner._tree.num_nodes < d.tree_nodes
    with pytest.raises(ConfigError, match=r"max_tree_bytes is 1000; allowed: an integer >= "):
        preset("ssp", max_tree_bytes=1000)


def test_python_states_count_against_the_memory_cap():
    """A plain-Python model whose states are 8 KB arrays (an emulator's, a MuJoCo
    state's): the budget holds their memory too, so a 1 MiB tree stops near 120 nodes
    instead of holding 1 GiB of states for the pointers it counted."""

    class BigState:
        action_space = Box(-1.0, 1.0)

        def step(self, s, a):
            return s + a, -((a - 0.3) ** 2), False

    planner = SSPPlanner(
        BigState(), preset("ssp", depth=5, tau_max=3, max_tree_bytes=2**20), seed=0
    )
    planner.reset(np.zeros(1024))
    planner.improve(2000)
    d = planner.decide()
    states = sum(s.nbytes for s in planner._tree.states if s is not None)
    assert d.tree_full and 100 < d.tree_nodes < 130, d.tree_nodes
    assert states < 2**20 and d.tree_bytes <= 2**20


def test_a_new_tree_is_kernel_zero_pages_and_touches_no_memory(peak_model):
    """A planner's tree is reserved at its cap (256 MiB here) and takes memory only as its
    rows are used. Its arrays are anonymous mmaps of their own: from the C allocator's heap
    (``np.zeros`` once freed trees had raised its mmap threshold) they were cleared at once,
    134 ms at an episode's start against a first decision due in 36 ms."""
    import mmap

    import psutil

    me = psutil.Process()
    cfg = SSPConfig(depth=20, tau_max=4)
    warm = SSPPlanner(peak_model, cfg.replace(max_tree_bytes=2**20), seed=0)
    warm.reset(np.zeros(1))
    warm.improve(100)  # compiled, so that compiling is not counted
    before = me.memory_info().rss
    planner = SSPPlanner(peak_model, cfg, seed=1)
    planner.reset(np.zeros(1))
    planner.improve(100)
    tree = planner._tree
    assert planner._max_nodes > 300_000
    assert me.memory_info().rss - before < 16 * 2**20
    for name in ("node_i", "node_f", "kids", "cell_i", "cell_f", "states", "node_map"):
        owner = getattr(tree, name)
        while isinstance(owner, np.ndarray | memoryview):
            owner = owner.base if isinstance(owner, np.ndarray) else owner.obj
        assert isinstance(owner, mmap.mmap), name


@pytest.mark.parametrize("python_model", [False, True])
def test_a_dropped_planner_is_freed_at_once_not_by_the_cycle_collector(peak_model, python_model):
    """A planner whose last reference goes frees its tree then: a reference cycle (a driver
    holding the planner) left it to the cycle collector, which freed it mid-episode in a
    real-clock worker (a 94-183 ms stall)."""
    import gc
    import weakref

    class PyPeak:
        action_space = Box(-1.0, 1.0)

        def step(self, s, a):
            return s + 1, -((a - 0.3) ** 2), False

    model = PyPeak() if python_model else peak_model
    planner = SSPPlanner(model, SSPConfig(depth=5, tau_max=3), seed=0)
    planner.reset(np.zeros(1))
    planner.improve(50)
    planner.advance(planner.decide())
    gone = weakref.ref(planner)
    gc.disable()
    try:
        del planner
        assert gone() is None
    finally:
        gc.enable()


class _Reach:
    """A point in the plane pushed by a vector action: x <- x + 0.2 a, reward -|x - goal|
    a step. ``action_noise`` (the planner's own) adds N(0, std^2) to each component."""

    action_space = Box((-1.0, -1.0), (1.0, 1.0))
    goal = np.array([0.7, -0.4])

    def __init__(self, action_noise: float = 0.0) -> None:
        self.action_noise = action_noise
        self.seen: list[np.ndarray] = []

    def step(self, s, a):
        assert isinstance(a, np.ndarray) and a.shape == (2,), a
        self.seen.append(a)
        x = s + 0.2 * a
        return x, -float(np.linalg.norm(x - self.goal)), False


@pytest.mark.parametrize("noise", [0.0, 0.3])
def test_a_vector_action_is_searched_decided_and_followed(noise):
    """Two components, exact and noisy: the decision heads for the goal (the direction
    (0.7, -0.4) from the origin), every action the model saw is a float64 pair (inside
    the box without noise), and advancing follows the decided edge's vector."""
    model = _Reach(noise)
    planner = SSPPlanner(model, SSPConfig(depth=8, tau_min=1, tau_max=3), seed=1)
    planner.reset(np.zeros(2))
    planner.improve(3000)
    d = planner.decide()
    assert isinstance(d.action, np.ndarray) and d.action.shape == (2,)
    assert d.action[0] > 0.3 and d.action[1] < -0.1, d.action
    if noise == 0.0:
        seen = np.array(model.seen)
        assert np.all(seen >= -1.0) and np.all(seen <= 1.0)
        assert len(np.unique(seen, axis=0)) > 100  # sampled, not a grid
    edges = planner.root_edges()
    assert all(isinstance(e.action, np.ndarray) and e.action.shape == (2,) for e in edges)
    cells = planner.hoo_cells()
    assert np.array_equal(cells[0].a_lo, [-1.0, -1.0]) and np.array_equal(cells[0].a_hi, [1, 1])
    predicted = planner.predicted_state(d)
    d.action[:] = 9.0  # the caller's copy: the tree's edge is unchanged
    assert planner.predicted_state(planner.decide()).tolist() == predicted.tolist()
    assert planner.advance(planner.decide())
    planner.improve(500)
    assert planner.decide().action.shape == (2,)
    with pytest.raises(PlannerStateError, match="no root edge"):
        planner.advance(dataclasses.replace(planner.decide(), action=np.array([5.0, 5.0]), node=-1))


def test_vector_actions_with_a_step_kernel_and_a_bad_box_are_one_line(peak_model):
    class VectorKernel(type(peak_model)):
        action_space = Box((-1.0, -1.0), (1.0, 1.0))

    with pytest.raises(ConfigError, match=r"^a step_kernel takes a scalar action; the model"):
        SSPPlanner(VectorKernel(), SSPConfig())
    for low, high in [
        ((0.0, 1.0), (1.0,)),
        ((1.0, 0.0), (0.0, 1.0)),
        ((), ()),
        ([0, np.nan], [1, 1]),
    ]:
        with pytest.raises(ConfigError, match=r"^Box needs finite low < high"):
            Box(low, high)
    with pytest.raises(ModelError, match=r"is not 2 numbers in the box \[\[-1.0, -1.0\]"):
        Box((-1.0, -1.0), (1.0, 1.0)).check([0.0, 2.0])


def test_predictive_sampling_plans_vector_actions():
    from anytime_mcts import PSConfig, PSPlanner

    model = _Reach()
    planner = PSPlanner(model, PSConfig(depth=8, knot_steps=2, samples=8, tau=2), seed=0)
    planner.reset(np.zeros(2))
    planner.improve(400)
    d = planner.decide()
    assert isinstance(d.action, np.ndarray) and d.action.shape == (2,)
    assert d.action[0] > 0.3 and d.action[1] < -0.1, d.action
    seen = np.array(model.seen)
    assert np.all(seen >= -1.0) and np.all(seen <= 1.0)
    assert planner.advance(d)
    planner.improve(50)
    assert planner.decide().action.shape == (2,)
