"""The anytime planner: reset to a state, improve by simulations, decide, advance."""

from __future__ import annotations

import math
import sys
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np

from . import _tree as T
from ._config import SSPConfig
from ._drivers import (
    CompiledDriver,
    PythonDriver,
    index_action,
    scalar_action,
    vector_action,
)
from ._errors import ConfigError, ModelError, PlannerStateError
from ._model import (
    CompiledModel,
    Model,
    action_noise,
    draws_noise,
    model_name,
    same_state,
    step_params,
)
from ._rng import new_rng
from ._search import (
    mean_return,
)
from ._spaces import Box, Discrete


class Budget(Protocol):
    """Says when an :meth:`SSPPlanner.improve` call must stop (a deadline, a count, ...)."""

    def exhausted(self, simulations: int) -> bool:
        """True when no more simulations may start; ``simulations`` ran so far in this call."""
        ...


@dataclass(frozen=True, slots=True)
class Edge:
    """One edge (a, tau) out of the root, as the search sees it now."""

    action: float | int | np.ndarray  # box value (a float64 array for a vector), or index
    tau: int  # hold (base steps)
    visits: int  # simulations through the edge
    value: float  # mean discounted return through the edge (reward units)
    reward: float  # discounted reward collected on the edge itself (reward units)
    terminal: bool  # the model terminated on this edge


@dataclass(frozen=True, slots=True)
class Cell:
    """One cell of the root's HOO tree (for plots and tests)."""

    a_lo: Any  # box cells: lowest action (float, or a float64 array for a vector action);
    a_hi: Any  # its highest; discrete cells: the action index twice
    tau_lo: int  # tau range, base steps inclusive
    tau_hi: int
    depth: int  # h_i
    pulls: int  # n_i
    r_hat: float  # normalized R-hat as of the last HOO query (eq. 4)
    b_value: float  # B-value as of the last HOO query (eq. 3)
    is_leaf: bool


@dataclass(frozen=True, slots=True)
class Decision:
    """What to do now: hold ``action`` for ``tau`` base steps.

    Attributes:
        action: Box value (a float, or a float64 array for a vector action) or action
            index (int).
        tau: Hold (base steps).
        value: Mean discounted return of the edge (reward units).
        visits: Simulations through the chosen edge.
        best: The edge's backed-up value (reward units): its best return with ``backup``
            "max", what the decision rule ranks edges by; its mean return otherwise.
        root_visits: Simulations through the root, reused ones included.
        simulations: Simulations run since the last reset or advance.
        children: Live edges at the root.
        tree_nodes: Nodes in the tree.
        node: The edge's node in the tree as it was decided (``advance`` follows it, so
            two edges with the same action and tau are told apart).
        tree_bytes: Memory held by the tree's rows in use (the arrays are reserved at
            ``SSPConfig.max_tree_bytes`` and take memory as rows are first used).
        tree_full: The tree reached ``SSPConfig.max_tree_bytes`` during this search and
            stopped adding nodes.
    """

    action: float | int | np.ndarray
    tau: int
    value: float
    visits: int
    root_visits: int
    simulations: int
    children: int
    tree_nodes: int
    node: int = -1
    tree_bytes: int = 0
    tree_full: bool = False
    best: float = float("nan")


class SSPPlanner:
    """SSP-MCTS over a model; owns the tree and the random stream.

    Args:
        model: A :class:`Model`; a :class:`CompiledModel` runs whole simulations compiled.
        config: What the search does (see :class:`SSPConfig` and :func:`preset`).
        seed: Seed of the planner's random stream.
    """

    def __init__(self, model: Model, config: SSPConfig | None = None, seed: int = 0) -> None:
        self.model = model
        self.config = config = config if config is not None else SSPConfig()
        space = model.action_space
        if isinstance(space, Box):
            n_actions, box = 0, (tuple(space.lows), tuple(space.highs))
            if config.proposal == "untried":
                raise ConfigError(
                    "proposal 'untried' (UCT) needs discrete actions; the model has a Box "
                    f"[{space.low}, {space.high}]: use 'hoo' or 'uniform'"
                )
            child_cap = config.max_children
        elif isinstance(space, Discrete):
            n_actions, box = space.n, ((0.0,), (float(space.n - 1),))
            pairs = space.n * (config.tau_max - config.tau_min + 1)
            child_cap = min(config.max_children, pairs)
        else:
            raise ConfigError(f"action_space must be a Box or Discrete, got {space!r}")
        self._space = space
        self._box: Any = box
        vector = space.dim > 1
        if vector and isinstance(model, CompiledModel):
            raise ConfigError(
                f"a step_kernel takes a scalar action; the model has vector actions {space}: "
                "drop the step_kernel (its Python step is planned), or use one component"
            )
        self._params = T.pack_params(config, n_actions, child_cap)
        params = self._params
        self._noise = action_noise(model)
        params["action_noise"] = self._noise
        self._draws = draws_noise(model)
        self._stochastic = self._noise > 0.0 or self._draws
        if self._stochastic and not config.open_loop:
            params["state_k"] = config.state_widening_k
            params["state_alpha"] = config.state_widening_alpha
        backup = config.backup
        if backup == "auto":
            backup = "max" if not self._stochastic else "mean" if config.open_loop else "bellman"
        params["backup"] = {
            "mean": T.BACKUP_MEAN,
            "max": T.BACKUP_MAX,
            "bellman": T.BACKUP_BELLMAN,
        }[backup]
        self._state_dim: int | None = None
        if isinstance(model, CompiledModel):
            self._state_dim = int(model.state_dim)
        # Nodes and cells share the byte budget as the search needs them (has_room): each
        # array is reserved for the whole budget, and only the rows written take memory.
        # Node and cell ids are int32: the caps keep them there whatever the budget says.
        self._child_cap, self._action_dim = child_cap, space.dim
        self._size_rows(0)
        self._no_room_at_root = 0  # the tree's M_NO_ROOM when the root was last set
        self._rng = new_rng(seed)
        self._tree: T.Tree | None = None
        self._sims_since_root = 0
        self._driver: CompiledDriver | PythonDriver
        # A plain function, not a bound method: the driver must not hold the planner, or the
        # planner and its tree would wait for the cycle collector to be freed (mid-episode,
        # tens of milliseconds of unmapping and collecting in a real-clock worker).
        action_out = (
            index_action
            if isinstance(space, Discrete)
            else vector_action
            if vector
            else scalar_action
        )
        self._action_out = action_out
        if isinstance(model, CompiledModel):
            self._driver = CompiledDriver(
                model.step_kernel, step_params(model), params, self._rng,
                int(model.state_dim), action_out, model_name(model),
            )  # fmt: skip
        else:
            self._driver = PythonDriver(
                model, config, params, self._rng, self._noise, self._draws,
                isinstance(space, Discrete), action_out,
            )  # fmt: skip
        # Simulations per driver call: compiled ones are microseconds, Python ones may be
        # milliseconds (an emulator), and a budget is checked between calls.
        self._chunk = 64 if isinstance(self._driver, CompiledDriver) else 1

    # -- the anytime API -------------------------------------------------------------------

    def reset(self, state: Any) -> None:
        """Forget the tree and search from ``state``."""
        state = self._check_state(state)
        if self._tree is None:
            state_bytes = 0 if self._state_dim is not None else _object_bytes(state)
            self._size_rows(state_bytes)
            self._tree = T.new_tree(
                self._max_nodes,
                self._max_cells,
                int(self._params["max_children"]),
                self.config.depth,
                self._state_dim,
                self._box,
                state_bytes,
            )
        T.set_root(self._tree, state)
        self._new_root()

    def correct(self, state: Any) -> None:
        """The plant is not where the tree predicted: search from ``state`` (a rebuild that
        keeps the incumbent plan of the rollouts, since the root is the same moment)."""
        tree = self._require_tree()
        state = self._check_state(state)
        if self.config.open_loop:  # the statistics stay; states are re-simulated anyway
            tree.states[tree.root] = state
            return
        T.set_root(tree, state, keep_plan=True)
        self._new_root()

    def improve(self, simulations: int | None = None, budget: Budget | None = None) -> int:
        """Run up to ``simulations`` simulations, stopping early when ``budget`` is exhausted.

        Returns:
            The number of simulations run.
        """
        tree = self._require_tree()
        limit = simulation_limit(simulations, budget)
        done = 0
        while done < limit:
            if budget is not None and budget.exhausted(done):
                break
            n = int(min(self._chunk, limit - done))
            self._driver.simulate(tree, n)
            done += n
        T.map_rows_in_use(tree)
        self._sims_since_root += done
        return done

    def limit_tau(self, cap: int | None) -> None:
        """Propose no edge longer than ``cap`` base steps from now on (None: the config's
        ``tau_max``), clipped to [tau_min, tau_max]. The runtime lowers it while the plant
        keeps drifting off the planned holds (see ``runtime._edges.HoldCap``)."""
        cfg = self.config
        cap = cfg.tau_max if cap is None else min(max(int(cap), cfg.tau_min), cfg.tau_max)
        self._params["tau_max"] = cap

    @property
    def tau_limit(self) -> int:
        """The longest hold proposed now (base steps)."""
        return int(self._params["tau_max"])

    def decide(self) -> Decision:
        """The root edge to take: with ``backup`` "max" the best one (ties: the longest
        hold, then the most visited); otherwise the most visited (ties: the larger value)."""
        tree = self._require_tree()
        child = self._best_child(tree)
        ni, nf = tree.node_i, tree.node_f
        return Decision(
            action=self._action_out(nf[child, T.N_ACTION :]),
            tau=int(ni[child, T.N_TAU]),
            value=float(mean_return(tree.ref, child)),
            visits=int(ni[child, T.N_VISITS]),
            root_visits=int(ni[tree.root, T.N_STATE_VISITS]),
            simulations=self._sims_since_root,
            children=int(ni[tree.root, T.N_CHILDREN]),
            tree_nodes=tree.num_nodes,
            node=child,
            tree_bytes=T.tree_bytes(tree),
            tree_full=int(tree.meta_i[T.M_NO_ROOM]) > self._no_room_at_root,
            best=float(nf[child, T.N_VALUE]),
        )

    def advance(self, decision: Decision, observed_state: Any = None) -> bool:
        """Move the root to the child of ``decision``'s edge.

        The subtree is kept when ``observed_state`` is None or equals the predicted state;
        otherwise the tree is rebuilt from ``observed_state``.

        Returns:
            True when the subtree was kept.
        """
        tree = self._require_tree()
        child = self._find_child(tree, decision)
        predicted = tree.states[child]
        if observed_state is not None:
            observed_state = self._check_state(observed_state)
            if not same_state(predicted, observed_state):
                if not self.config.open_loop:
                    self.reset(observed_state)
                    return False
                tree.states[child] = observed_state
        T.compact(tree, child)
        self._new_root()
        return True

    def predicted_state(self, decision: Decision) -> Any:
        """The model's state at the end of ``decision``'s edge (a copy)."""
        tree = self._require_tree()
        return _copy(tree.states[self._find_child(tree, decision)])

    def incumbent_plan(self) -> np.ndarray:
        """The incumbent plan: the actions of the best simulation from the root, one row a
        base step (shape (steps, action dim); no rows before its first simulation). A copy."""
        tree = self._require_tree()
        dim = self._action_dim
        return tree.plan[: int(tree.meta_i[T.M_PLAN_LEN]) * dim].reshape(-1, dim).copy()

    def seed_plan(self, plan: Any, skip: int = 0) -> None:
        """Make ``plan[skip:]`` (rows of actions a base step, as :meth:`incumbent_plan`
        gives them; a planner of the same model) the incumbent plan from the root: the
        rollouts follow it and a box node's first edge holds its action, until a
        simulation beats its return (measured anew). Several planners searching as one
        hand each other the winner's plan this way (``runtime._parallel.RootParallel``)."""
        tree = self._require_tree()
        dim = self._action_dim
        rows = np.asarray(plan, np.float64).reshape(-1, dim)[max(int(skip), 0) :]
        rows = rows[: tree.plan.shape[0] // dim]
        if not np.all(np.isfinite(rows)):
            raise ModelError(f"a seed plan has non-finite actions: {rows.tolist()}")
        tree.plan[: rows.size] = rows.ravel()
        tree.meta_i[T.M_PLAN_LEN] = len(rows)
        tree.meta_f[T.MF_PLAN_VALUE] = -np.inf

    @property
    def model_steps(self) -> int:
        """Model steps taken by all simulations since the planner was made."""
        return 0 if self._tree is None else int(self._tree.meta_i[T.M_STEPS])

    @property
    def can_decide(self) -> bool:
        """True when the root has an edge to decide on."""
        tree = self._require_tree()
        return bool(tree.node_i[tree.root, T.N_CHILDREN] > 0)

    @property
    def root_terminal(self) -> bool:
        """True when the model terminated on the way to the root: nothing left to decide."""
        tree = self._require_tree()
        return bool(tree.node_i[tree.root, T.N_TERMINAL])

    @property
    def root_state(self) -> Any:
        """The state searched from (a copy)."""
        tree = self._require_tree()
        return _copy(tree.states[tree.root])

    def root_edges(self) -> list[Edge]:
        """The live edges out of the root, in the order they were added."""
        tree = self._require_tree()
        ni, nf = tree.node_i, tree.node_f
        root = tree.root
        kids = sorted(tree.kids[root, : ni[root, T.N_CHILDREN]])
        return [
            Edge(
                action=self._action_out(nf[c, T.N_ACTION :]),
                tau=int(ni[c, T.N_TAU]),
                visits=int(ni[c, T.N_VISITS]),
                value=float(mean_return(tree.ref, c)),
                reward=float(nf[c, T.N_REWARD]),
                terminal=bool(ni[c, T.N_TERMINAL]),
            )
            for c in kids
        ]

    def hoo_cells(self) -> list[Cell]:
        """Every cell of the root's HOO tree, root cell first (empty before its first query)."""
        tree = self._require_tree()
        root_cell = int(tree.node_i[tree.root, T.N_HOO_ROOT])
        if root_cell == T.NO_CELL:
            return []
        ci, cf = tree.cell_i, tree.cell_f
        dim = tree.draw.shape[0]
        out, todo = [], [root_cell]
        while todo:
            c = todo.pop(0)
            first, n = int(ci[c, T.C_FIRST_CHILD]), int(ci[c, T.C_NUM_CHILDREN])
            todo.extend(range(first, first + n))
            discrete = ci[c, T.C_ACTION] >= 0
            lo, hi = cf[c, T.C_A_LO : T.C_A_LO + dim], cf[c, T.C_A_LO + dim : T.C_A_LO + 2 * dim]
            out.append(
                Cell(
                    a_lo=int(ci[c, T.C_ACTION]) if discrete else self._action_out(lo),
                    a_hi=int(ci[c, T.C_ACTION]) if discrete else self._action_out(hi),
                    tau_lo=int(ci[c, T.C_TAU_LO]),
                    tau_hi=int(ci[c, T.C_TAU_HI]),
                    depth=int(ci[c, T.C_DEPTH]),
                    pulls=int(ci[c, T.C_PULLS]),
                    r_hat=float(cf[c, T.C_R]),
                    b_value=float(cf[c, T.C_B]),
                    is_leaf=n == 0,
                )
            )
        return out

    # -- internals -------------------------------------------------------------------------

    def _size_rows(self, state_bytes: int) -> None:
        """The tree's capacities and the kernels' byte budget, with ``state_bytes`` the
        memory of each Python state (the first root's: a model's states are alike)."""
        per_node, per_cell = T.row_bytes(
            self._child_cap, self._state_dim, self._action_dim, state_bytes
        )
        budget = self.config.max_tree_bytes
        self._max_nodes = min(max(budget // per_node, 64), 2**31 - 1)
        self._max_cells = min(max(budget // per_cell, 64), 2**31 - 1)
        params = self._params
        params["node_bytes"], params["cell_bytes"], params["max_bytes"] = per_node, per_cell, budget

    def _new_root(self) -> None:
        """Counters of the search from the current root start again."""
        self._sims_since_root = 0
        self._no_room_at_root = int(self._require_tree().meta_i[T.M_NO_ROOM])

    def _require_tree(self) -> T.Tree:
        if self._tree is None:
            raise PlannerStateError("the planner has no root yet: call reset(state) first")
        return self._tree

    def _check_state(self, state: Any) -> Any:
        if self._state_dim is None:
            if (
                isinstance(state, np.ndarray)
                and state.dtype.kind == "f"
                and not np.all(np.isfinite(state))
            ):
                raise ModelError(f"state has non-finite entries: {state!r}")
            return state
        arr = np.asarray(state, dtype=np.float64)
        if arr.shape != (self._state_dim,):
            raise ModelError(f"state has shape {arr.shape}; the model expects ({self._state_dim},)")
        if not np.all(np.isfinite(arr)):
            raise ModelError(f"state has non-finite entries: {arr.tolist()}")
        return arr

    def _best_child(self, tree: T.Tree) -> int:
        ni, nf = tree.node_i, tree.node_f
        root = tree.root
        n = int(ni[root, T.N_CHILDREN])
        if n == 0:
            raise PlannerStateError(
                "the root has no edge to decide on: run improve() with at least one "
                "simulation after reset (a terminal root has none)"
            )
        kids = tree.kids[root, :n]
        if self._params["backup"] == T.BACKUP_MAX:
            # A deterministic model's best return is achievable: the best edge, and of equal
            # ones the longest hold (more time to think about the next decision).
            return int(
                max(kids, key=lambda c: (nf[c, T.N_VALUE], ni[c, T.N_TAU], ni[c, T.N_VISITS]))
            )
        return int(max(kids, key=lambda c: (ni[c, T.N_VISITS], mean_return(tree.ref, c))))

    def _find_child(self, tree: T.Tree, decision: Decision) -> int:
        ni, nf = tree.node_i, tree.node_f
        root = tree.root
        kids = tree.kids[root, : ni[root, T.N_CHILDREN]]
        node = getattr(decision, "node", -1)
        action = np.atleast_1d(np.asarray(decision.action, np.float64))

        def same(c: int) -> bool:
            return bool(
                ni[c, T.N_TAU] == decision.tau and np.array_equal(nf[c, T.N_ACTION :], action)
            )

        if node in kids and same(node):
            return int(node)
        for c in kids:
            if same(int(c)):
                return int(c)
        raise PlannerStateError(
            f"no root edge (action={decision.action!r}, tau={decision.tau}) to advance along"
        )


def _object_bytes(state: Any) -> int:
    """Memory a Python state holds of its own: an array's buffer and header, bytes, or the
    object's shallow size (its parts are the model's to share)."""
    size = sys.getsizeof(state)
    if isinstance(state, np.ndarray) and not state.flags.owndata:
        size += state.nbytes  # a view: its buffer is kept alive by the state
    return size


def _copy(state: Any) -> Any:
    """A state the tree cannot move or overwrite later (float vectors are rows of its
    arrays; other states are the model's own objects)."""
    return state.copy() if isinstance(state, np.ndarray) else state


def simulation_limit(simulations: Any, budget: Any) -> float:
    """The most simulations an ``improve(simulations, budget)`` call may run (inf: only the
    budget stops it), or a ConfigError naming what was given: the check that every planner
    of the project makes, for planners of your own."""
    if simulations is None:
        if budget is None:
            raise ConfigError("improve needs a number of simulations, a budget, or both")
        return math.inf
    if isinstance(simulations, bool) or not isinstance(simulations, int | np.integer):
        raise ConfigError(f"simulations is {simulations!r}; allowed: an integer >= 0, or None")
    if simulations < 0:
        raise ConfigError(f"simulations is {simulations}; allowed: an integer >= 0")
    return int(simulations)
