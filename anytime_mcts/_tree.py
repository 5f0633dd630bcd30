"""The search tree as a struct of arrays indexed by node id, and the HOO cells of every node.

Node ``i`` is reached from its parent by the edge (action, tau) stored on ``i`` itself.
With a stochastic model one edge may lead to several sampled states (state progressive
widening): the first, the *primary*, sits in the parent's child list and holds the edge's
visits and values; the others are chained from it by ``N_NEXT_OUTCOME`` and hold only their
own state, reward and subtree.
Children always have larger ids than their parents, and HOO cells larger ids than their
parent cells: the allocator only bumps, and :func:`compact` renumbers when the root moves.
"""

from __future__ import annotations

import math
import mmap
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, NamedTuple, cast

import numba
import numpy as np
from numba.core import types
from numba.experimental import structref

if TYPE_CHECKING:
    from ._config import SSPConfig

NO_NODE = -1
NO_CELL = -1

# Node integer fields (node_i[:, F]).
N_PARENT = 0  # parent node id, NO_NODE for the root
N_VISITS = 1  # simulations through the incoming edge (count; on a primary, all outcomes')
N_PROPOSED = 2  # edges ever proposed from this node, pruned ones included (count)
N_CHILDREN = 3  # live children in kids[node, :N_CHILDREN] (count)
N_HOO_ROOT = 4  # root cell of this node's HOO tree, NO_CELL until first queried
N_HOO_CELL = 5  # cell of the parent's HOO that proposed this node's edge, or NO_CELL
N_TAU = 6  # hold of the incoming edge (base steps)
N_TIME = 7  # base steps from the tree's origin to this node's state (steps)
N_TERMINAL = 8  # 1 when the model reported termination on the incoming edge
N_PRUNED = 9  # 1 when pruned away from its parent
N_STEPPED = 10  # base steps the incoming edge really ran (< tau when it hit a terminal)
N_STATE_VISITS = 11  # simulations through this node's state (count; N_VISITS counts the edge)
N_PRIMARY = 12  # the node holding the incoming edge's statistics (itself, or the first outcome)
N_NEXT_OUTCOME = 13  # next sampled outcome of the same edge (state widening), or NO_NODE
N_OUTCOMES = 14  # on a primary: outcomes sampled for its edge, itself included (count)
NODE_INT_FIELDS = 15

# Node float fields (node_f[:, F]). The row ends with the incoming edge's action: one
# field for a scalar box action or an action index, ``action_dim`` for a vector action.
N_REWARD = 0  # discounted reward collected on the incoming edge (reward units)
N_VALUE_SUM = 1  # sum of returns backed up through the incoming edge, edge reward included
N_VALUE = 2  # the edge's value estimate: mean return, or best return with backup "max"
N_ACTION = 3  # first component of the incoming edge's action (box value, or action index)
NODE_FLOAT_FIELDS = 3  # fields before the action's components

# HOO cell integer fields (cell_i[:, F]).
C_FIRST_CHILD = 0  # first child cell; children are contiguous
C_NUM_CHILDREN = 1  # 0 for a leaf, 2 or 4 after a split, n_actions under a discrete root
C_DEPTH = 2  # h_i of paper eq. 2 (levels below the HOO root)
C_PULLS = 3  # n_i: proposals made from this cell or below (count)
C_EDGE = 4  # search node proposed from this cell while it lives, else NO_NODE
C_TAU_LO = 5  # smallest tau of the cell (base steps, inclusive)
C_TAU_HI = 6  # largest tau of the cell (base steps, inclusive)
C_ACTION = 7  # action index of a discrete cell, -1 for box cells
C_OWNER = 8  # search node whose HOO tree holds this cell
C_HAS_X = 9  # 1 once an edge was proposed from this very cell
CELL_INT_FIELDS = 10

# HOO cell float fields (cell_f[:, F]). The row ends with a box cell's bounds: the lowest
# action's ``action_dim`` components from C_A_LO, then the highest action's.
C_X_RAW = 0  # frozen mean return of the cell's pruned edge (reward units)
C_R = 1  # R-hat of paper eq. 4, normalized, as of the last refresh
C_B = 2  # B-value of paper eq. 3, as of the last refresh
C_A_LO = 3  # box cells: the lowest action's first component (its highest: C_A_LO + dim)
CELL_FLOAT_FIELDS = 3  # fields before the bounds

# Tree-wide counters (meta_i) and value range (meta_f).
M_NODES = 0  # nodes allocated
M_CELLS = 1  # cells allocated
M_ROOT = 2  # root node id
M_STEPS = 3  # model steps taken by simulations (count, never reset)
M_PLAN_LEN = 4  # base steps of ``plan`` that hold actions (0: no incumbent plan yet)
M_NO_ROOM = 5  # simulations that found the tree full and added no node (count, never reset)
META_INT_FIELDS = 6
MF_Q_MIN = 0  # smallest return backed up (reward units)
MF_Q_MAX = 1  # largest return backed up (reward units)
MF_PLAN_VALUE = 2  # return of the incumbent plan from the root (-inf: not yet measured)
META_FLOAT_FIELDS = 3

# The search's configuration as the kernels read it (``params``): one record with named
# fields, made by :func:`pack_params`. Adding a parameter touches this list and that
# function.
PARAMS = np.dtype(
    [
        ("ucb_c", np.float64),  # UCB1's C (paper eq. 1)
        ("widen_k", np.float64),  # progressive widening: ceil(k N**alpha) edges per node
        ("widen_alpha", np.float64),
        ("hoo_c", np.float64),  # HOO's exploration constant, v1 and rho (paper eqs. 2-3)
        ("hoo_v1", np.float64),
        ("hoo_rho", np.float64),
        ("gamma", np.float64),  # discount per base step
        ("explore", np.float64),  # probability that a rollout draws uniform actions
        ("action_noise", np.float64),  # std of the noise on every box action (0: none)
        ("state_k", np.float64),  # state widening: at most ceil(k N**alpha) outcomes per edge
        ("state_alpha", np.float64),  # (state_k 0: one outcome per edge, a deterministic model)
        ("backup", np.float64),  # BACKUP_MEAN, BACKUP_MAX or BACKUP_BELLMAN
        ("tau_min", np.int64),  # the hold range (base steps)
        ("tau_max", np.int64),
        ("depth", np.int64),  # horizon (base steps)
        ("max_children", np.int64),  # live children per node
        ("proposal", np.int64),  # PROPOSAL_HOO, PROPOSAL_UNIFORM or PROPOSAL_UNTRIED
        ("n_actions", np.int64),  # 0 for a box action
        ("hold", np.int64),  # base steps a random rollout action is held
        ("open_loop", np.int64),  # 1: states are re-simulated from the root every simulation
        ("node_bytes", np.int64),  # bytes of one node row (row_bytes), for the byte budget
        ("cell_bytes", np.int64),  # bytes of one cell row
        ("max_bytes", np.int64),  # the budget: rows in use never take more
    ]
)

BACKUP_MEAN = 0.0
BACKUP_MAX = 1.0
BACKUP_BELLMAN = 2.0

PROPOSAL_HOO = 0
PROPOSAL_UNIFORM = 1
PROPOSAL_UNTRIED = 2


_PROPOSALS = {"hoo": PROPOSAL_HOO, "uniform": PROPOSAL_UNIFORM, "untried": PROPOSAL_UNTRIED}


def pack_params(config: SSPConfig, n_actions: int, child_cap: int) -> np.void:
    """The configuration as the kernels read it: a record of :data:`PARAMS` (a view of a
    one-element array, so writes to its fields stay; the noise, state widening, backup
    and byte budget fields are the planner's to set)."""
    params = np.zeros(1, PARAMS)
    fields = {
        "ucb_c": config.ucb_c,
        "widen_k": config.widening_k,
        "widen_alpha": config.widening_alpha,
        "hoo_c": config.hoo_c,
        "hoo_v1": config.hoo_v1,
        "hoo_rho": config.hoo_rho,
        "gamma": config.gamma,
        "explore": config.rollout_explore,
        "tau_min": config.tau_min,
        "tau_max": config.tau_max,
        "depth": config.depth,
        "max_children": child_cap,
        "proposal": _PROPOSALS[config.proposal],
        "n_actions": n_actions,
        "hold": config.rollout_hold,
        "open_loop": int(config.open_loop),
    }
    for name, value in fields.items():
        params[name] = value
    return params[0]


class Arrays(NamedTuple):
    """The arrays of one search tree, by name. The kernels take the same arrays as one
    :class:`ArraysRef` (``tree``), whose fields are these: adding an array touches this
    class, :func:`_new_ref` and :func:`new_tree`."""

    node_i: np.ndarray  # (node capacity, NODE_INT_FIELDS) int32
    node_f: np.ndarray  # (node capacity, NODE_FLOAT_FIELDS + action_dim) float64
    kids: np.ndarray  # (node capacity, child cap) int32 node ids
    cell_i: np.ndarray  # (cell capacity, CELL_INT_FIELDS) int32
    cell_f: np.ndarray  # (cell capacity, CELL_FLOAT_FIELDS + 2 action_dim) float64
    meta_i: np.ndarray  # (META_INT_FIELDS,) int64
    meta_f: np.ndarray  # (META_FLOAT_FIELDS,) float64
    scratch: np.ndarray  # (cell capacity,) int64 work space of the HOO refresh
    node_map: np.ndarray  # (node capacity,) int64 work space of the compaction
    cell_map: np.ndarray  # (cell capacity,) int64 work space of the compaction
    path: np.ndarray  # (depth + 2,) int64 node ids of the current simulation
    plan: np.ndarray  # (depth * action_dim,) float64 incumbent action per base step from
    # the root (step t's components at [t * action_dim, (t + 1) * action_dim))
    trace: np.ndarray  # (depth * action_dim,) float64 this simulation's actions, the same way
    box: np.ndarray  # (2, action_dim) float64 the actions' bounds (0 .. n - 1 for discrete)
    draw: np.ndarray  # (action_dim,) float64 the action of the edge being proposed
    path_r: np.ndarray  # (depth + 2,) float64 this simulation's reward on each path edge
    path_n: np.ndarray  # (depth + 2,) int64 this simulation's base steps on each path edge


@structref.register
class _ArraysRefType(types.StructRef):
    def preprocess_fields(self, fields: Any) -> tuple[Any, ...]:
        return tuple((name, types.unliteral(typ)) for name, typ in fields)


class ArraysRef(structref.StructRefProxy):
    """The same arrays as :class:`Arrays`, in one record that the kernels take by reference
    (a named tuple would be passed as its ~120 array fields to every kernel call: 17% of
    the simulation rate). Made by :func:`new_tree`; Python code reads ``Tree.arrays``."""


structref.define_proxy(ArraysRef, _ArraysRefType, list(Arrays._fields))


@numba.njit(cache=True)
def _new_ref(
    node_i, node_f, kids, cell_i, cell_f, meta_i, meta_f, scratch, node_map, cell_map, path,
    plan, trace, box, draw, path_r, path_n,
):  # fmt: skip
    """An :class:`ArraysRef` of the arrays, made in compiled code that numba caches
    (``ArraysRef(*arrays)`` compiles its constructor anew in every process: 2.3 s)."""
    return ArraysRef(
        node_i, node_f, kids, cell_i, cell_f, meta_i, meta_f, scratch, node_map, cell_map, path,
        plan, trace, box, draw, path_r, path_n,
    )  # fmt: skip


@dataclass(slots=True)
class Tree:
    """One search tree: its arrays (``arrays``, which also read as the tree's own
    attributes: ``tree.node_i``), the same arrays as the kernels take them (``ref``) and its
    states, a 2-D float64 array for compiled models and a list of opaque states for
    plain-Python ones."""

    arrays: Arrays
    ref: ArraysRef
    states: Any
    mapped_nodes: int = 0  # rows of node_map written since the tree was made
    mapped_cells: int = 0  # rows of cell_map written since the tree was made
    state_bytes: int = 0  # a Python state's own memory (as the root's), counted per row

    def __getattr__(self, name: str) -> np.ndarray:
        if name == "arrays":  # not set yet
            raise AttributeError(name)
        return cast(np.ndarray, getattr(self.arrays, name))

    @property
    def root(self) -> int:
        return int(self.meta_i[M_ROOT])

    @property
    def num_nodes(self) -> int:
        return int(self.meta_i[M_NODES])

    @property
    def num_cells(self) -> int:
        return int(self.meta_i[M_CELLS])


def _zeros(shape: tuple[int, ...], dtype: Any) -> np.ndarray:
    """A zero array on pages of its own from the kernel (an anonymous ``mmap``): nothing is
    written when it is made, a page is mapped when first written, and all of it goes back
    to the system when the array is freed. ``np.zeros`` would do the same only while the
    C allocator hands such sizes to ``mmap``; once a freed tree has raised its threshold it
    serves them from its heap and clears them there, all at once (134 ms for a 256 MiB tree
    at an episode's start, against a first decision due in 36)."""
    count = math.prod(shape)
    pages = mmap.mmap(-1, max(count * np.dtype(dtype).itemsize, 1))
    return np.frombuffer(pages, dtype, count).reshape(shape)


def new_tree(
    node_cap: int,
    cell_cap: int,
    child_cap: int,
    depth: int,
    state_dim: int | None,
    box: Any,
    state_bytes: int = 0,
) -> Tree:
    """An empty tree of fixed capacity; ``state_dim`` None keeps states in a Python list.
    ``box`` holds the actions' lowest and highest components (one each for a scalar action
    or an action index, whose box is 0 .. n - 1); their number is the tree's action_dim.

    The arrays are zero pages from the kernel (:func:`_zeros`), mapped when a row is first
    written, so a tree reserved at its cap takes memory only as it grows, and it never
    copies itself to grow (a copy of a 100k-node tree took tens of milliseconds between two
    deadlines)."""
    states: Any = (
        [None] * node_cap if state_dim is None else _zeros((node_cap, state_dim), np.float64)
    )
    bounds = np.array(box, np.float64).reshape(2, -1)
    dim = bounds.shape[1]
    arrays = Arrays(
        node_i=_zeros((node_cap, NODE_INT_FIELDS), np.int32),
        node_f=_zeros((node_cap, NODE_FLOAT_FIELDS + dim), np.float64),
        kids=_zeros((node_cap, child_cap), np.int32),  # read only below N_CHILDREN
        cell_i=_zeros((cell_cap, CELL_INT_FIELDS), np.int32),
        cell_f=_zeros((cell_cap, CELL_FLOAT_FIELDS + 2 * dim), np.float64),
        meta_i=np.zeros(META_INT_FIELDS, np.int64),
        meta_f=np.array([np.inf, -np.inf, -np.inf]),
        scratch=_zeros((cell_cap,), np.int64),
        node_map=_zeros((node_cap,), np.int64),
        cell_map=_zeros((cell_cap,), np.int64),
        path=np.zeros(depth + 2, np.int64),
        plan=np.zeros(depth * dim),
        trace=np.zeros(depth * dim),
        box=bounds,
        draw=np.zeros(dim),
        path_r=np.zeros(depth + 2),
        path_n=np.zeros(depth + 2, np.int64),
    )
    tree = Tree(arrays, _new_ref(*arrays), states, state_bytes=state_bytes)
    return tree


def map_rows_in_use(tree: Tree) -> None:
    """Write the compaction's maps up to the rows in use, once each. Their pages are then
    mapped during the search, a few at each call, instead of all at once by the scattered
    writes of the next compaction (there, a first touch of 2 MB of map took about 4 ms)."""
    n, c = tree.num_nodes, tree.num_cells
    if n > tree.mapped_nodes:
        tree.node_map[tree.mapped_nodes : n] = 0
        tree.mapped_nodes = n
    if c > tree.mapped_cells:
        tree.cell_map[tree.mapped_cells : c] = 0
        tree.mapped_cells = c


def set_root(tree: Tree, state: Any, keep_plan: bool = False) -> None:
    """Empty the tree and make ``state`` its only node.

    ``keep_plan`` keeps the incumbent plan for the rollouts (its return is measured anew),
    for a root that is the same moment of the episode seen from a corrected state.
    """
    tree.meta_i[M_NODES] = 0
    tree.meta_i[M_CELLS] = 0
    tree.meta_i[M_ROOT] = 0
    tree.meta_f[:] = (np.inf, -np.inf, -np.inf)
    if not keep_plan:
        tree.meta_i[M_PLAN_LEN] = 0
    init_node(tree.ref, 0, NO_NODE, 0, 0)
    tree.node_f[0, N_ACTION:] = 0.0
    tree.meta_i[M_NODES] = 1
    tree.states[0] = state


@numba.njit(cache=True, nogil=True)
def init_node(tree, node, parent, tau, time):
    """A new node's fields, all but its action's (the caller's to write)."""
    tree.node_i[node, :] = 0
    tree.node_i[node, N_PARENT] = parent
    tree.node_i[node, N_HOO_ROOT] = NO_CELL
    tree.node_i[node, N_HOO_CELL] = NO_CELL
    tree.node_i[node, N_TAU] = tau
    tree.node_i[node, N_TIME] = time
    tree.node_i[node, N_STEPPED] = tau
    tree.node_i[node, N_PRIMARY] = node
    tree.node_i[node, N_NEXT_OUTCOME] = NO_NODE
    tree.node_i[node, N_OUTCOMES] = 1
    tree.node_f[node, N_REWARD] = 0.0
    tree.node_f[node, N_VALUE_SUM] = 0.0
    tree.node_f[node, N_VALUE] = 0.0


@numba.njit(cache=True, nogil=True)
def hoo_cells(tree, root, out, size):
    """Append the cells of the HOO tree under ``root`` to ``out[size:]``, parents before
    children (breadth first); returns the new size."""
    cell_i = tree.cell_i  # a local: see _move
    k = size
    out[size] = root
    size += 1
    while k < size:
        c = out[k]
        k += 1
        first = cell_i[c, C_FIRST_CHILD]
        for j in range(cell_i[c, C_NUM_CHILDREN]):
            out[size] = first + j
            size += 1
    return size


@numba.njit(cache=True, nogil=True)
def _sorted_ids(ids, bound):
    """``ids`` (non-negative, below ``bound``) in increasing order: a least-significant-digit
    radix sort, 11 bits a pass, so that its cost is that of the ids (16k cells: 0.05 ms,
    against 0.7 ms for ``np.sort``), whatever the bound."""
    n = ids.shape[0]
    src, dst = ids.copy(), np.empty(n, np.int64)
    shift = 0
    while shift == 0 or (bound - 1) >> shift > 0:
        start = np.zeros(2049, np.int64)
        for x in src:
            start[((x >> shift) & 2047) + 1] += 1
        for b in range(2048):
            start[b + 1] += start[b]
        for x in src:
            b = (x >> shift) & 2047
            dst[start[b]] = x
            start[b] += 1
        src, dst = dst, src
        shift += 11
    return src


@numba.njit(cache=True, nogil=True)
def _kept(tree, root, num_nodes, num_cells):
    """The old ids of ``root``'s live subtree and of its HOO cells, each in increasing order,
    with the old-to-new maps (``node_map``, ``cell_map``, the tree's own work space: a new
    array's first touch of each page would cost more than the walk) filled for the kept ids
    only. The walk visits only what is kept (live children, their sampled outcomes, each
    kept node's HOO tree)."""
    node_i, kids = tree.node_i, tree.kids  # locals: see _move
    order = tree.node_map  # the walk's queue first, the map once the ids are sorted
    order[0] = root
    size, k = 1, 0
    while k < size:
        node = order[k]
        k += 1
        for j in range(node_i[node, N_CHILDREN]):
            outcome = kids[node, j]
            while outcome != NO_NODE:
                order[size] = outcome
                size += 1
                outcome = node_i[outcome, N_NEXT_OUTCOME]
    nodes = _sorted_ids(order[:size], num_nodes)
    cells = tree.cell_map
    n_cells = 0
    for node in nodes:
        if node_i[node, N_HOO_ROOT] != NO_CELL:
            n_cells = hoo_cells(tree, node_i[node, N_HOO_ROOT], cells, n_cells)
    cells = _sorted_ids(cells[:n_cells], num_cells)
    # Only kept ids are ever looked up (a kept node's parent, primary, outcomes, children,
    # cells and its cells' edges are kept too; the new root's parent fields are reset), so
    # the maps are not filled: a fill would cost as much as the dropped tree.
    tree.node_map[nodes] = np.arange(size)
    tree.cell_map[cells] = np.arange(n_cells)
    return nodes, cells


@numba.njit(cache=True, nogil=True)
def _move(tree, states, move_states, nodes, cells):
    """Move the kept rows to the front with their ids renumbered (new ids never exceed old
    ones, so the rows move in place in increasing order); ``states`` too if
    ``move_states`` (a 2-D array; the planner's Python driver keeps a list)."""
    # Locals, not tree.X: a store through an array could alias the record's fields for
    # the compiler, which would then reload every array's pointer and strides after it.
    node_i, node_f, kids = tree.node_i, tree.node_f, tree.kids
    cell_i, cell_f = tree.cell_i, tree.cell_f
    node_map, cell_map = tree.node_map, tree.cell_map
    for new in range(nodes.shape[0]):
        old = nodes[new]
        for f in range(node_i.shape[1]):
            node_i[new, f] = node_i[old, f]
        for f in range(node_f.shape[1]):
            node_f[new, f] = node_f[old, f]
        for f in (N_PARENT, N_PRIMARY, N_NEXT_OUTCOME):
            if node_i[new, f] >= 0:
                node_i[new, f] = node_map[node_i[new, f]]
        for f in (N_HOO_ROOT, N_HOO_CELL):
            if node_i[new, f] >= 0:
                node_i[new, f] = cell_map[node_i[new, f]]
        live = node_i[new, N_CHILDREN]
        for j in range(kids.shape[1]):
            # Slots past a node's live children hold stale ids (pruned, or from a reset).
            kids[new, j] = node_map[kids[old, j]] if j < live else NO_NODE
        if move_states:
            for f in range(states.shape[1]):
                states[new, f] = states[old, f]
    for new in range(cells.shape[0]):
        old = cells[new]
        for f in range(cell_i.shape[1]):
            cell_i[new, f] = cell_i[old, f]
        for f in range(cell_f.shape[1]):
            cell_f[new, f] = cell_f[old, f]
        if cell_i[new, C_FIRST_CHILD] >= 0 and cell_i[new, C_NUM_CHILDREN] > 0:
            cell_i[new, C_FIRST_CHILD] = cell_map[cell_i[new, C_FIRST_CHILD]]
        if cell_i[new, C_EDGE] >= 0:
            cell_i[new, C_EDGE] = node_map[cell_i[new, C_EDGE]]
        cell_i[new, C_OWNER] = node_map[cell_i[new, C_OWNER]]


def compact(tree: Tree, new_root: int) -> None:
    """Keep only ``new_root`` (renumbered 0) and its live subtree, in place.

    Kept rows move to the front of the same arrays, so the capacity stays for the next
    search, and the cost is that of the kept part: the worker does this between two
    deadlines, however big the discarded tree was.
    """
    n, c = tree.num_nodes, tree.num_cells
    # The incumbent plan starts at the new root's time; its return is measured anew.
    shift = int(tree.node_i[new_root, N_TIME] - tree.node_i[tree.root, N_TIME])
    left = max(int(tree.meta_i[M_PLAN_LEN]) - shift, 0)
    dim = tree.draw.shape[0]
    tree.plan[: left * dim] = tree.plan[shift * dim : (shift + left) * dim]
    tree.meta_i[M_PLAN_LEN] = left
    tree.meta_f[MF_PLAN_VALUE] = -np.inf
    nodes, cells = _kept(tree.ref, new_root, n, c)
    listed = isinstance(tree.states, list)
    states = np.zeros((1, 1)) if listed else tree.states
    _move(tree.ref, states, not listed, nodes, cells)
    kn, kc = len(nodes), len(cells)
    ni = tree.node_i
    ni[0, N_PARENT] = NO_NODE
    ni[0, N_HOO_CELL] = NO_CELL
    ni[0, N_PRIMARY] = 0
    ni[0, N_NEXT_OUTCOME] = NO_NODE
    ni[0, N_OUTCOMES] = 1
    if listed:
        kept = [tree.states[i] for i in nodes.tolist()]
        tree.states[:kn] = kept
        tree.states[kn:n] = [None] * (n - kn)  # let go of the dropped states
    tree.meta_i[M_NODES], tree.meta_i[M_CELLS], tree.meta_i[M_ROOT] = kn, kc, 0
    # The value range of the normalization starts again from the kept edges' values: the
    # old root's returns (a swing-up's -500 once the pendulum is up) would compress every
    # difference the new root's search sees.
    values = tree.node_f[1:kn, N_VALUE][tree.node_i[1:kn, N_VISITS] > 0]
    if values.size:
        tree.meta_f[MF_Q_MIN], tree.meta_f[MF_Q_MAX] = values.min(), values.max()
    else:
        tree.meta_f[MF_Q_MIN], tree.meta_f[MF_Q_MAX] = np.inf, -np.inf


def row_bytes(
    child_cap: int, state_dim: int | None, action_dim: int = 1, state_bytes: int = 0
) -> tuple[int, int]:
    """Bytes of one node row and of one cell row, work space included: a node's int32
    fields and children, float64 fields and action, state (a pointer and the object's
    ``state_bytes`` when states are a Python list) and compaction map; a cell's int32 and
    float64 fields, bounds, HOO refresh scratch and map."""
    node_f = NODE_FLOAT_FIELDS + action_dim
    node = 4 * (NODE_INT_FIELDS + child_cap) + 8 * (node_f + (state_dim or 1) + 1) + state_bytes
    cell = 4 * CELL_INT_FIELDS + 8 * (CELL_FLOAT_FIELDS + 2 * action_dim + 2)
    return node, cell


def tree_bytes(tree: Tree) -> int:
    """Bytes of the rows in use: what the tree holds of the memory reserved for it."""
    state_dim = None if isinstance(tree.states, list) else tree.states.shape[1]
    node, cell = row_bytes(tree.kids.shape[1], state_dim, tree.draw.shape[0], tree.state_bytes)
    return tree.num_nodes * node + tree.num_cells * cell
