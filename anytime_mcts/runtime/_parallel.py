"""Root parallelisation: N searches from the same root, one decision.

Each planner searches its own tree with its own random stream (:func:`planner_seed`) from
the same root and gets the same budget. At a decision :func:`merge` takes one of their
candidates by a rule that depends on the model:

- deterministic (``backup`` "max"): the best backed-up value wins (its best return is
  achievable), ties going to the longer hold, then the more visited, then the lower index,
  as one tree's own rule ranks its edges;
- stochastic: a value is a mean over few sampled outcomes, so the luckiest sample must not
  win. Candidates that propose the same edge (action and hold) pool their evidence: the
  edge's value is the visits-weighted mean of their values, and its visits are their sum.
  The edge of the best pooled value wins (ties: more visits, then the lower index).

Every planner then follows the decision: one whose own candidate is that edge advances on
it, as a single planner does; the others are reset at the root the model predicts at the
end of that edge, and start from the winner's incumbent plan from there on
(:func:`plan_after`, :func:`seed`), so that every tree begins with the best plan found.

:class:`RootParallel` is such a group behind the planner calls
(:class:`~.AnytimePlanner`), so the simulated clock's :class:`~.PlannerSession` drives N
planners as it drives one. With ``RuntimeConfig.planners`` > 1 each planner is a worker
process of its own, the plant merges their candidates (the same rule) and every worker is
told which decision the plant started: :class:`Member` is one planner of such a group, and
follows that decision as :class:`RootParallel` would have, so that a simulated-clock run
with N workers is the inline run with N planners.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from .._errors import ConfigError
from .._model import Model, action_noise, draws_noise
from ._edges import predict
from ._protocol import AnytimePlanner, DecisionLike, HoldLimited, PlanSharing, edge_key

SEED_STRIDE = 1_000_003  # planner i of an episode seeded s searches with s + i * stride


def planner_seed(seed: int, index: int) -> int:
    """The random stream of planner ``index`` of a group seeded ``seed`` (planner 0 has the
    group's own seed, so one planner is the planner of today)."""
    return seed + index * SEED_STRIDE


def merge(candidates: Sequence[DecisionLike], deterministic: bool) -> int:
    """The index of the candidate that is the decision (see the module for the rule)."""
    if not candidates:
        raise ConfigError("merge needs at least one candidate decision")
    if deterministic:

        def rank(i: int) -> tuple[float, int, int, int]:
            d = candidates[i]
            best = float(getattr(d, "best", math.nan))
            value = best if math.isfinite(best) else float(getattr(d, "value", -math.inf))
            return value, int(d.tau), int(getattr(d, "visits", 0)), -i

        return max(range(len(candidates)), key=rank)
    pooled: dict[tuple[Any, int], list[float]] = {}  # key -> [visits-weighted sum, visits]
    first: dict[tuple[Any, int], int] = {}
    for i, d in enumerate(candidates):
        k = edge_key(d)
        visits = max(int(getattr(d, "visits", 1)), 1)
        entry = pooled.setdefault(k, [0.0, 0.0])
        entry[0] += visits * float(getattr(d, "value", 0.0))
        entry[1] += visits
        first.setdefault(k, i)
    best = max(pooled, key=lambda k: (pooled[k][0] / pooled[k][1], pooled[k][1], -first[k]))
    return first[best]


def is_deterministic(model: Model) -> bool:
    """A model without actuator noise that draws none of its own."""
    return action_noise(model) == 0.0 and not draws_noise(model)


class RootParallel:
    """``planners`` searching from the same root as one planner (see the module).

    Simulated clock: ``improve(n)`` gives each planner ``n`` simulations and returns their
    sum. A deadline (``budget``) is the real clock's, where each worker is its own process;
    here it is refused."""

    def __init__(self, planners: Sequence[AnytimePlanner], model: Model) -> None:
        if not planners:
            raise ConfigError("RootParallel needs at least one planner")
        self.planners = list(planners)
        self.model = model
        self.deterministic = is_deterministic(model)
        self.winner = 0  # the index of the planner whose candidate the last decision was
        self._candidates: list[DecisionLike] = []
        self._root: Any = None

    def reset(self, state: Any) -> None:
        self._root = state
        for p in self.planners:
            p.reset(state)

    def correct(self, state: Any) -> None:
        self._root = state
        for p in self.planners:
            p.correct(state)

    def improve(self, simulations: int | None = None, budget: Any = None) -> int:
        if budget is not None or simulations is None:
            raise ConfigError(
                "a group of planners in one process runs a number of simulations each "
                "(the simulated clock); on the real clock each planner is a worker"
            )
        return sum(p.improve(simulations) for p in self.planners)

    @property
    def can_decide(self) -> bool:
        return all(p.can_decide for p in self.planners)

    def decide(self) -> DecisionLike:
        self._candidates = [p.decide() for p in self.planners]
        self.winner = merge(self._candidates, self.deterministic)
        return self._candidates[self.winner]

    def advance(self, decision: Any, observed_state: Any = None) -> bool:
        """Every planner follows ``decision``: advances on its own candidate if that is the
        same edge, else is reset at the root predicted at the edge's end. True when the
        winner kept its subtree."""
        if not self._candidates:
            self._candidates = [p.decide() for p in self.planners]
        chosen = edge_key(decision)
        root = predict(self.model, self._root, decision.action, int(decision.tau))
        winner = self._candidates[self.winner]
        # The winner's plan from the end of the edge, for the planners that re-root there.
        plan = None
        if edge_key(winner) == chosen:
            plan = plan_after(self.planners[self.winner], winner)
        kept = False
        for i, (p, own) in enumerate(zip(self.planners, self._candidates, strict=True)):
            if edge_key(own) == chosen:
                k = bool(p.advance(own, observed_state))
                kept = kept or (i == self.winner and k)
            else:
                p.reset(root if observed_state is None else observed_state)
                seed(p, plan)
        self._root = root if observed_state is None else observed_state
        self._candidates = []
        return kept

    def limit_tau(self, cap: int | None) -> None:
        for p in self.planners:
            if isinstance(p, HoldLimited):
                p.limit_tau(cap)


class Member:
    """One planner of a group whose other planners are other workers' (see the module).

    It decides and advances on its own candidate as a planner alone; :meth:`follow` then
    tells it the decision the plant started."""

    def __init__(self, planner: AnytimePlanner, model: Model) -> None:
        self.planner = planner
        self.model = model
        self._root: Any = None
        self._decided: tuple[Any, tuple[Any, int]] | None = None  # (root, own edge)
        self.shared: Any = None  # the plan after the newest decision (see plan_after)

    def reset(self, state: Any) -> None:
        self._root = state
        self.planner.reset(state)

    def correct(self, state: Any) -> None:
        self._root = state
        self.planner.correct(state)

    def improve(self, simulations: int | None = None, budget: Any = None) -> int:
        return self.planner.improve(simulations, budget=budget)

    @property
    def can_decide(self) -> bool:
        return self.planner.can_decide

    def decide(self) -> DecisionLike:
        d = self.planner.decide()
        self.shared = plan_after(self.planner, d)
        return d

    def advance(self, decision: Any, observed_state: Any = None) -> bool:
        self._decided = self._root, edge_key(decision)
        kept = bool(self.planner.advance(decision, observed_state))
        if observed_state is None:
            observed_state = predict(self.model, self._root, decision.action, int(decision.tau))
        self._root = observed_state
        return kept

    def follow(self, decision: DecisionLike, plan: Any = None) -> bool:
        """The plant started ``decision`` where this planner had advanced on its own
        candidate: True when that was the same edge (nothing changes), else the planner is
        reset at the root the model predicts at the end of ``decision``, and starts from
        ``plan`` (the winner's incumbent plan from there on, if it handed one over)."""
        if self._decided is None:
            raise ConfigError("follow comes after a decision and its advance")
        root, own = self._decided
        self._decided = None
        if edge_key(decision) == own:
            return True
        self.reset(predict(self.model, root, decision.action, int(decision.tau)))
        seed(self.planner, plan)
        return False

    def limit_tau(self, cap: int | None) -> None:
        if isinstance(self.planner, HoldLimited):
            self.planner.limit_tau(cap)


def plan_after(planner: AnytimePlanner, decision: DecisionLike) -> Any:
    """What a planner that just took ``decision`` (and has not advanced yet) hands the
    others of its group: its incumbent plan from the end of the decision's edge on, when
    that plan begins with the edge (rows of actions, one a base step); None when it does
    not, or the planner shares no plan."""
    if not isinstance(planner, PlanSharing):
        return None
    plan, tau = planner.incumbent_plan(), int(decision.tau)
    if len(plan) <= tau or not np.array_equal(
        plan[:tau], np.broadcast_to(np.asarray(decision.action, np.float64), plan[:tau].shape)
    ):
        return None
    return plan[tau:]


def seed(planner: AnytimePlanner, plan: Any) -> None:
    """``planner``, reset at the end of another's decision, starts from ``plan``: the
    winner's plan from there on (:func:`plan_after`)."""
    if plan is not None and len(plan) and isinstance(planner, PlanSharing):
        planner.seed_plan(plan)


def grouped(
    make_planner: Callable[[Model, int], AnytimePlanner], planners: int
) -> Callable[[Model, int], AnytimePlanner]:
    """A factory of ``planners`` planners from ``make_planner`` searching as one (itself
    for one planner)."""
    if isinstance(planners, bool) or not isinstance(planners, int) or planners < 1:
        raise ConfigError(f"planners is {planners!r}; allowed: an integer >= 1")
    if planners == 1:
        return make_planner
    return functools.partial(_group, make_planner, planners)


def _group(
    make_planner: Callable[[Model, int], AnytimePlanner], planners: int, model: Model, seed: int
) -> RootParallel:
    return RootParallel(
        [make_planner(model, planner_seed(seed, i)) for i in range(planners)], model
    )
