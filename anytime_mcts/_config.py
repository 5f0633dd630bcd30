"""What the search does, apart from the planner that does it; the paper's variants as presets."""

from __future__ import annotations

import dataclasses
import functools
import math
from dataclasses import dataclass
from typing import Any, Literal

from ._errors import ConfigError

Proposal = Literal["hoo", "uniform", "untried"]
Backup = Literal["auto", "mean", "max", "bellman"]


def integer(value: Any, low: Any) -> bool:
    """An int (not a bool) >= ``low`` (False when ``low`` is not a number itself)."""
    if isinstance(value, bool) or not isinstance(value, int):
        return False
    return isinstance(low, int | float) and not isinstance(low, bool) and value >= low


def number(value: Any, inf: bool = False) -> bool:
    """A real number (not a bool), finite unless ``inf``."""
    if isinstance(value, bool) or not isinstance(value, int | float):
        return False
    return not math.isnan(value) and (inf or math.isfinite(value))


def require(config: Any, ok: bool, what: str, allowed: str) -> None:
    """A config's check: a ConfigError naming the field, its value and what is allowed."""
    if not ok:
        raise ConfigError(f"{what} is {getattr(config, what)!r}; allowed: {allowed}")


@dataclass(frozen=True, slots=True)
class SSPConfig:
    """Parameters of one SSP-MCTS search (all variants of the paper are settings of this record).

    Time is counted in *base steps*: one call of the model's ``step``.

    Attributes:
        tau_min: Shortest hold of an action on a tree edge, in base steps (>= 1).
        tau_max: Longest hold of an action on a tree edge, in base steps (>= tau_min).
            ``tau_min == tau_max == 1`` gives conventional MCTS.
        proposal: How a node proposes a new (action, tau) edge when widening allows one:
            ``"hoo"`` queries the node's HOO tree (2-D over (a, tau) for a box action, one
            child per action with a 1-D HOO over tau below for discrete actions);
            ``"uniform"`` draws a and tau uniformly (progressive widening alone);
            ``"untried"`` takes the next action never tried at that node (UCT; discrete only).
        depth: Search horizon in base steps from the root, tree and rollout together.
        gamma: Discount per base step; an edge held for tau steps discounts its child by gamma**tau.
        ucb_c: Exploration constant C of UCB1 (paper eq. 1), on normalized values.
        widening_k: Progressive widening: a node visited N times may have proposed at most
            ceil(k * N**alpha) edges. ``math.inf`` proposes whenever something is left to try.
        widening_alpha: Exponent of progressive widening, in (0, 1].
        max_children: Child cap of a node. When widening asks for one more edge at the cap,
            the child with the lowest value is pruned with its subtree (its HOO cell keeps
            its statistics).
        hoo_c: Exploration constant of the HOO U-value (paper eq. 2), on normalized values.
        hoo_v1: HOO smoothness bias v1 > 0 (paper eq. 2), on normalized values.
        hoo_rho: HOO shrink factor 0 < rho < 1 (paper eq. 2).
        rollout_hold: A random rollout holds each uniformly drawn action for this many base steps.
        rollout_explore: Probability that a rollout draws uniform random actions instead of
            following the incumbent plan (the per-step actions of the best simulation so
            far, from the root). 1.0 gives the paper's uniform rollouts.
        open_loop: Re-simulate every simulation's path from the root state instead of
            storing one state per node. Costs up to twice the model steps, but a correction
            (the plant is not where the model said) keeps the tree and its statistics
            instead of rebuilding it, and a stochastic model is sampled anew each time.
        state_widening_k: State progressive widening (MCTS.jl's DPW ``k_state``), used only
            with a stochastic model (one with ``action_noise``) and without ``open_loop``: an
            edge visited N times leads to at most ceil(k * N**alpha) sampled next states,
            each with a subtree of its own, so the search values what it can still do after
            the noise has acted, and a long open-loop hold is charged for what it cannot.
        state_widening_alpha: Exponent of state widening, in (0, 1].
        max_tree_bytes: The most memory the tree's arrays may take (bytes). A full tree
            adds no node: simulations go on from the leaves it has (``Decision.tree_full``)
            until advancing the root frees room. Nodes and HOO cells share it as the
            search needs them. The default, 256 MiB, is about 800,000 nodes for
            Pendulum-v1. The arrays are reserved when the planner first resets (each for
            the whole budget, as address space) and take memory as rows are first
            written: a search never stops to grow them.
        backup: What an edge's value is, for UCB1, HOO, pruning and the decision:
            ``"mean"``: the mean return of the simulations through it (the paper's).
            ``"max"``: the best return through it. With a deterministic model every
            simulated return is achievable by repeating its actions, so the best one is a
            lower bound of the edge's value that exploration below does not drag down; the
            decision is then the best edge, of equal ones the longest hold.
            ``"bellman"``: the mean over samples of the edge's reward plus the best child
            value of the state the sample reached (MaxUCT: expectation over the noise,
            maximum over the choices still to come), for stochastic models.
            ``"auto"``: max for a deterministic model, bellman for a stochastic one (mean
            with ``open_loop``, whose nodes are not states).

    Values are normalized for UCB1 and HOO: a return G is mapped to
    (G - min) / (max - min) over every return backed up in the current tree, so ``ucb_c``,
    ``hoo_c`` and ``hoo_v1`` do not depend on the scale of the rewards.
    """

    tau_min: int = 1
    tau_max: int = 10
    proposal: Proposal = "hoo"
    depth: int = 50
    gamma: float = 0.99
    ucb_c: float = 0.5
    widening_k: float = 1.0
    widening_alpha: float = 0.5
    max_children: int = 10
    hoo_c: float = 0.5
    hoo_v1: float = 1.0
    hoo_rho: float = 0.5
    rollout_hold: int = 1
    rollout_explore: float = 0.5
    open_loop: bool = False
    state_widening_k: float = 1.0
    state_widening_alpha: float = 0.5
    backup: Backup = "auto"
    max_tree_bytes: int = 256 * 2**20

    def __post_init__(self) -> None:
        need = functools.partial(require, self)
        need(integer(self.tau_min, 1), "tau_min", "an integer >= 1")
        need(integer(self.depth, 1), "depth", "an integer >= 1")
        need(
            integer(self.tau_max, self.tau_min),
            "tau_max",
            f"an integer >= tau_min ({self.tau_min})",
        )
        need(self.tau_max <= self.depth, "tau_max", f"at most depth ({self.depth} base steps)")
        need(self.proposal in ("hoo", "uniform", "untried"), "proposal", "hoo, uniform, untried")
        need(number(self.gamma) and 0.0 < self.gamma <= 1.0, "gamma", "0 < gamma <= 1")
        need(number(self.ucb_c) and self.ucb_c >= 0.0, "ucb_c", "a finite number >= 0")
        need(
            number(self.widening_k, inf=True) and self.widening_k > 0.0,
            "widening_k",
            "> 0 (math.inf for no limit)",
        )
        need(
            number(self.widening_alpha) and 0.0 < self.widening_alpha <= 1.0,
            "widening_alpha",
            "0 < alpha <= 1",
        )
        need(integer(self.max_children, 1), "max_children", "an integer >= 1")
        need(number(self.hoo_c) and self.hoo_c >= 0.0, "hoo_c", "a finite number >= 0")
        need(number(self.hoo_v1) and self.hoo_v1 > 0.0, "hoo_v1", "a finite number > 0")
        need(number(self.hoo_rho) and 0.0 < self.hoo_rho < 1.0, "hoo_rho", "0 < rho < 1")
        need(integer(self.rollout_hold, 1), "rollout_hold", "an integer >= 1")
        need(
            number(self.rollout_explore) and 0.0 <= self.rollout_explore <= 1.0,
            "rollout_explore",
            "0 <= p <= 1",
        )
        need(self.open_loop in (True, False), "open_loop", "true or false")
        need(
            number(self.state_widening_k) and self.state_widening_k > 0.0,
            "state_widening_k",
            "a finite number > 0",
        )
        need(
            number(self.state_widening_alpha) and 0.0 < self.state_widening_alpha <= 1.0,
            "state_widening_alpha",
            "0 < alpha <= 1",
        )
        need(
            self.backup in ("auto", "mean", "max", "bellman"), "backup", "auto, mean, max, bellman"
        )
        need(
            integer(self.max_tree_bytes, 2**20),
            "max_tree_bytes",
            "an integer >= 1048576 (1 MiB)",
        )

    def replace(self, **changes: Any) -> SSPConfig:
        """A copy with some fields changed (validated again)."""
        return dataclasses.replace(self, **changes)


PRESETS: dict[str, SSPConfig] = {
    # SSP-MCTS: HOO over (a, tau); for discrete actions, actions x HOO over tau.
    "ssp": SSPConfig(),
    # PW+HOOT: HOO over a, every edge one base step.
    "pw_hoot": SSPConfig(tau_min=1, tau_max=1),
    # PW: uniformly random actions, every edge one base step.
    "pw": SSPConfig(tau_min=1, tau_max=1, proposal="uniform"),
    # UCT: discrete actions, every action tried at a node before any is repeated.
    "uct": SSPConfig(
        tau_min=1, tau_max=1, proposal="untried", widening_k=math.inf, max_children=1024
    ),
}


def preset(name: str, **overrides: Any) -> SSPConfig:
    """The named variant of the paper with some fields overridden.

    Raises:
        ConfigError: ``name`` is not one of ``PRESETS``.
    """
    try:
        base = PRESETS[name]
    except KeyError:
        raise ConfigError(
            f"unknown planner preset {name!r}; allowed: {', '.join(sorted(PRESETS))}"
        ) from None
    return base.replace(**overrides) if overrides else base
