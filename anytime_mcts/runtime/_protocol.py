"""The calls a runtime worker makes on a planner: SSP-MCTS is one implementation."""

from __future__ import annotations

import dataclasses
import importlib
from dataclasses import dataclass, field
from typing import Any, Protocol, runtime_checkable

import numpy as np

from .._errors import ConfigError
from .._model import Model
from .._planner import Budget


@runtime_checkable
class DecisionLike(Protocol):
    """What a planner decides: hold ``action`` for ``tau`` base steps."""

    @property
    def action(self) -> Any: ...

    @property
    def tau(self) -> int: ...


def edge_key(decision: DecisionLike) -> tuple[Any, int]:
    """The edge a decision takes, as a comparable value: its action (a float, or a tuple of
    a vector's components) and its hold."""
    a = decision.action
    action = float(a) if np.ndim(a) == 0 else tuple(np.ravel(a).tolist())
    return action, int(decision.tau)


@runtime_checkable
class AnytimePlanner(Protocol):
    """An anytime planner the runtime can drive.

    The worker calls ``reset`` at the start of an episode, ``improve`` whenever it has time
    (a number of simulations in simulated-clock mode, a deadline budget in real-clock mode),
    ``decide`` when the plant needs the next (action, tau), ``advance`` right after, to move
    to the state predicted at the end of that edge, and ``correct`` when the plant's state
    differed from the prediction (the argument is the re-predicted root). ``can_decide`` is
    False while there is nothing to decide on (then the plant applies its miss policy).
    """

    def reset(self, state: Any) -> None: ...

    def improve(self, simulations: int | None = None, budget: Budget | None = None) -> int: ...

    def decide(self) -> DecisionLike: ...

    def advance(self, decision: Any, observed_state: Any = None) -> bool: ...

    def correct(self, state: Any) -> None: ...

    @property
    def can_decide(self) -> bool: ...


@runtime_checkable
class HoldLimited(Protocol):
    """A planner whose longest hold the runtime may lower while the plant drifts."""

    def limit_tau(self, cap: int | None) -> None: ...


@runtime_checkable
class PlanSharing(Protocol):
    """A planner that hands its incumbent plan to the others of a group of planners
    searching as one (``RuntimeConfig.planners``), and starts from theirs: rows of actions,
    one a base step from its root."""

    def incumbent_plan(self) -> np.ndarray: ...

    def seed_plan(self, plan: Any, skip: int = 0) -> None: ...


@dataclass(frozen=True, slots=True)
class PlannerSpec:
    """How to build a planner in a worker from plain data: ``module:function`` called as
    ``function(model, seed, **kwargs)``."""

    factory: str
    kwargs: dict[str, Any] = field(default_factory=dict)

    def build(self, model: Model, seed: int) -> AnytimePlanner:
        module_name, _, func_name = self.factory.partition(":")
        if not func_name:
            raise ConfigError(f"planner factory {self.factory!r} is not 'module:function'")
        func = getattr(importlib.import_module(module_name), func_name)
        planner: AnytimePlanner = func(model, seed, **self.kwargs)
        return planner

    def plan_steps(self) -> int:
        """Base steps of the incumbent plan a planner of this spec shares with the others
        of a group (see :class:`PlanSharing`): SSP-MCTS's depth; 0 for other planners,
        which share none."""
        if self.factory != SSP_FACTORY:
            return 0
        from .._config import SSPConfig

        return int(SSPConfig(**self.kwargs).depth)


SSP_FACTORY = "anytime_mcts.runtime._protocol:ssp_planner"


def ssp_planner(model: Model, seed: int, **config: Any) -> AnytimePlanner:
    """Factory of :class:`PlannerSpec` for SSP-MCTS; ``config`` are SSPConfig fields."""
    from .._config import SSPConfig
    from .._planner import SSPPlanner

    return SSPPlanner(model, SSPConfig(**config), seed=seed)


def planner_spec(config: Any) -> PlannerSpec:
    """The PlannerSpec of the project's planner configured by ``config``: an SSPConfig
    (SSP-MCTS and its variants) or a PSConfig (Predictive Sampling)."""
    from .._config import SSPConfig
    from .._ps import PSConfig

    fields = dataclasses.asdict(config)
    if isinstance(config, SSPConfig):
        return PlannerSpec(SSP_FACTORY, fields)
    if isinstance(config, PSConfig):
        return PlannerSpec("anytime_mcts._ps:ps_planner", fields)
    raise ConfigError(f"no planner for a {type(config).__name__}; allowed: SSPConfig, PSConfig")
