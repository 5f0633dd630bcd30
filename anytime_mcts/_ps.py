"""Predictive Sampling (MuJoCo MPC's simple baseline) as an anytime planner.

A nominal plan of held actions (one knot every ``knot_steps`` base steps over the horizon)
is improved by iterations: ``samples`` candidates are drawn around the nominal (Gaussian
noise on every knot; the nominal itself is one of them), each is rolled out on the model,
and the best becomes the nominal. Deciding takes the nominal's first action for ``tau``
steps; advancing shifts the nominal by the steps executed.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from . import _kernels
from ._config import integer, number, require
from ._errors import ConfigError, ModelError, PlannerStateError
from ._model import CompiledModel, Model, model_name, step_params
from ._planner import simulation_limit
from ._spaces import Box, Discrete


@dataclass(frozen=True, slots=True)
class PSConfig:
    """Parameters of Predictive Sampling.

    Attributes:
        depth: Horizon of a rollout (base steps).
        gamma: Discount per base step.
        tau: Hold of every decision (base steps).
        knot_steps: Base steps between the plan's knots (each knot's action is held).
        samples: Candidates per iteration, the nominal included (>= 2).
        sigma: Standard deviation of the knot noise, as a fraction of the action range
            (box actions); for discrete actions, the probability that a knot is redrawn.
    """

    depth: int = 50
    gamma: float = 0.99
    tau: int = 1
    knot_steps: int = 2
    samples: int = 10
    sigma: float = 0.2

    def __post_init__(self) -> None:
        need = functools.partial(require, self)
        need(integer(self.depth, 1), "depth", "an integer >= 1")
        need(number(self.gamma) and 0.0 < self.gamma <= 1.0, "gamma", "0 < gamma <= 1")
        need(
            integer(self.tau, 1) and self.tau <= self.depth,
            "tau",
            f"an integer in [1, depth ({self.depth})]",
        )
        need(
            integer(self.knot_steps, 1) and self.knot_steps <= self.depth,
            "knot_steps",
            f"an integer in [1, depth ({self.depth})]",
        )
        need(integer(self.samples, 2), "samples", "an integer >= 2")
        need(number(self.sigma) and self.sigma > 0.0, "sigma", "a finite number > 0")


@dataclass(frozen=True, slots=True)
class PSDecision:
    """Hold ``action`` for ``tau`` base steps; ``value`` is the nominal plan's return."""

    action: float | int | np.ndarray
    tau: int
    value: float
    simulations: int


class PSPlanner:
    """Predictive Sampling over a model (the :class:`~anytime_mcts.runtime.AnytimePlanner`
    calls); one simulation is one candidate rollout."""

    def __init__(self, model: Model, config: PSConfig | None = None, seed: int = 0) -> None:
        self.model = model
        self.config = cfg = config if config is not None else PSConfig()
        space = model.action_space
        if not isinstance(space, Box | Discrete):
            raise ConfigError(f"action_space must be a Box or Discrete, got {space!r}")
        self._space = space
        # A vector action's plan is (knots, dim); a scalar or discrete one's (knots,).
        self._vector = space.dim > 1
        self._kernel = (
            _kernels.specialise(model.step_kernel) if isinstance(model, CompiledModel) else None
        )
        self._theta = step_params(model)
        self._entry: Any = None  # the copy's run_actions, compiled
        self._rng = np.random.default_rng(seed)
        self._knots = -(-cfg.depth // cfg.knot_steps)
        self._nominal = self._random_plan()
        self._value = -math.inf  # return of the nominal from the root (-inf: not measured)
        self._root: Any = None
        self._sims = 0

    # -- the anytime API -------------------------------------------------------------------

    def reset(self, state: Any) -> None:
        self._root = self._check(state)
        self._nominal = self._random_plan()
        self._value = -math.inf
        self._sims = 0

    def correct(self, state: Any) -> None:
        """Search from ``state``, keeping the nominal plan (measured again)."""
        self._require_root()
        self._root = self._check(state)
        self._value = -math.inf
        self._sims = 0

    def improve(self, simulations: int | None = None, budget: Any = None) -> int:
        self._require_root()
        limit = simulation_limit(simulations, budget)
        done = 0
        while done < limit:
            if budget is not None and budget.exhausted(done):
                break
            # The nominal first (when not measured), then noisy candidates around it.
            plan = self._nominal if self._value == -math.inf else self._perturb(self._nominal)
            value = self._evaluate(plan)
            if value > self._value or plan is self._nominal:
                self._nominal, self._value = plan, value
            done += 1
        self._sims += done
        return done

    @property
    def can_decide(self) -> bool:
        return self._root is not None and self._value > -math.inf

    def decide(self) -> PSDecision:
        if not self.can_decide:
            raise PlannerStateError("no plan measured yet: run improve() with a simulation")
        a = self._nominal[0]
        action: float | int | np.ndarray = (
            a.copy() if self._vector else int(a) if isinstance(self._space, Discrete) else float(a)
        )
        return PSDecision(action, self.config.tau, float(self._value), self._sims)

    def advance(self, decision: Any, observed_state: Any = None) -> bool:
        """Shift the nominal by ``decision.tau`` steps; the root moves to the model's state
        after the hold (or ``observed_state``). Returns True (a plan is always kept)."""
        root = self._require_root()
        tau = int(decision.tau)
        if observed_state is None:
            for _ in range(tau):
                root, _, _ = self.model.step(root, decision.action)
        self._root = self._check(root if observed_state is None else observed_state)
        steps = np.repeat(self._nominal, self.config.knot_steps, axis=0)[tau:]
        tail = np.repeat(steps[-1:], self._knots * self.config.knot_steps - len(steps), axis=0)
        self._nominal = np.concatenate([steps, tail])[:: self.config.knot_steps].copy()
        self._value = -math.inf
        self._sims = 0
        return True

    # -- internals -------------------------------------------------------------------------

    def _require_root(self) -> Any:
        if self._root is None:
            raise PlannerStateError("the planner has no root yet: call reset(state) first")
        return self._root

    def _check(self, state: Any) -> Any:
        if self._kernel is None:
            return state
        arr = np.asarray(state, dtype=np.float64)
        if not np.all(np.isfinite(arr)):
            raise ModelError(f"state has non-finite entries: {arr.tolist()}")
        return arr

    def _random_plan(self) -> np.ndarray:
        space = self._space
        if isinstance(space, Discrete):
            return self._rng.integers(space.n, size=self._knots).astype(np.float64)
        return np.full((self._knots, space.dim) if self._vector else self._knots, space.middle())

    def _perturb(self, plan: np.ndarray) -> np.ndarray:
        space, sigma = self._space, self.config.sigma
        if isinstance(space, Discrete):
            redraw = self._rng.random(self._knots) < sigma
            out = plan.copy()
            out[redraw] = self._rng.integers(space.n, size=int(redraw.sum()))
            return out
        lo, hi = (space.lows, space.highs) if self._vector else (space.low, space.high)
        noise = self._rng.normal(0.0, sigma * np.subtract(hi, lo), plan.shape)
        return np.clip(plan + noise, lo, hi)

    def _evaluate(self, plan: np.ndarray) -> float:
        cfg = self.config
        actions = np.repeat(plan, cfg.knot_steps, axis=0)[: cfg.depth]
        if self._kernel is not None:
            # The nominal model: Predictive Sampling compares candidates on one deterministic
            # rollout each (a model's action_noise is not applied).
            args = (self._root.copy(), actions, float(cfg.gamma), self._theta)
            if self._entry is None:
                what = f"the rollouts for {model_name(self.model)}"
                self._entry = _kernels.compiled_entry(self._kernel.run_actions, args, what)
            value, _, _ = self._entry(*args)
            return float(value)
        state, total, disc = self._root, 0.0, 1.0
        discrete = isinstance(self._space, Discrete)
        for a in list(actions) if self._vector else actions.tolist():
            state, r, done = self.model.step(state, int(a) if discrete else a)
            total += disc * r
            disc *= cfg.gamma
            if done:
                break
        return total


def ps_planner(model: Model, seed: int, **config: Any) -> PSPlanner:
    """Factory of a :class:`~anytime_mcts.runtime.PlannerSpec` for Predictive Sampling."""
    return PSPlanner(model, PSConfig(**config), seed=seed)
