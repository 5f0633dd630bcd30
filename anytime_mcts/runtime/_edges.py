"""The edge rules both clocks share: what the model predicts for an edge, when the plant
has drifted from it far enough to cut it (:class:`Drift`), the watch that tells corrections
and drifts step by step (:class:`EdgeWatch`), and the cap on holds a drifting plant earns
(:class:`HoldCap`)."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from .._errors import ConfigError
from .._model import Model, hold, same_state
from ._protocol import AnytimePlanner, HoldLimited


def predict(model: Model, state: Any, action: Any, steps: int) -> Any:
    """The model's state after holding ``action`` for ``steps`` base steps (or at the
    termination it predicts)."""
    return hold(model, state, action, steps)[0]


@dataclass(frozen=True, slots=True)
class Drift:
    """When the plant has left the trajectory a decision was planned on far enough that the
    edge in force is cut and the planner decides again from the observed state.

    Attributes:
        threshold: Largest scaled distance that keeps the edge (dimensionless).
        scale: Per state dimension, the difference that counts as 1 (model state units,
            e.g. each dimension's range).

    The distance is ``max_i |observed_i - nominal_i| / scale_i``, where ``nominal`` is the
    model's state after the steps of the edge so far, stepped from the state the decision
    was planned from.
    """

    threshold: float
    scale: tuple[float, ...]

    def __post_init__(self) -> None:
        if not (math.isfinite(self.threshold) and self.threshold > 0.0):
            raise ConfigError(f"preempt threshold is {self.threshold!r}; allowed: a number > 0")
        if not self.scale or not all(math.isfinite(s) and s > 0.0 for s in self.scale):
            raise ConfigError(f"drift scale is {self.scale!r}; allowed: numbers > 0")

    def distance(self, observed: Any, nominal: Any) -> float:
        diff = np.abs(np.asarray(observed, np.float64) - np.asarray(nominal, np.float64))
        return float(np.max(diff / np.asarray(self.scale)))

    def exceeded(self, observed: Any, nominal: Any) -> bool:
        return self.distance(observed, nominal) > self.threshold


def drift_of(plant: Any, threshold: float | None) -> Drift | None:
    """The plant's drift rule at ``threshold`` (None when off or the plant has no scale;
    :func:`~._defaults.preempt_of` resolves ``RuntimeConfig.preempt`` to a threshold)."""
    if threshold is None:
        return None
    scale = plant.drift_scale
    if scale is None:
        return None
    return Drift(float(threshold), tuple(float(s) for s in scale))


class HoldCap:
    """The longest hold worth planning while the plant keeps leaving the planned holds.

    An edge cut for drift after ``j`` base steps lowers the cap to ``j``; every edge that
    runs to its end raises it by one step. A plant that never drifts never sets a cap, so
    the planner's own tau range stands. Planners without ``limit_tau`` are left alone.
    """

    def __init__(self, planner: AnytimePlanner) -> None:
        self.planner = planner if isinstance(planner, HoldLimited) else None
        self.cap: int | None = None

    def rebind(self, planner: AnytimePlanner) -> None:
        """A new planner (built on a refit model) keeps the cap in force."""
        self.planner = planner if isinstance(planner, HoldLimited) else None
        if self.planner is not None and self.cap is not None:
            self.planner.limit_tau(self.cap)

    def cut(self, steps_run: int) -> None:
        self._set(max(1, steps_run))

    def completed(self) -> None:
        if self.cap is not None:
            self._set(self.cap + 1)

    def _set(self, cap: int) -> None:
        self.cap = cap
        if self.planner is not None:
            self.planner.limit_tau(cap)


class EdgeWatch:
    """The edge in force as the planner sees it: the state predicted for the next step (for
    corrections) and the nominal trajectory the decision was planned on (for drift)."""

    def __init__(self, model: Model, tolerance: float, drift: Drift | None, at: Any = None) -> None:
        """``at``: the plant's state now, if an edge of unknown origin is already in force
        (a worker taking over); its steps are then checked for corrections, not drift."""
        self.model, self.tolerance, self.drift = model, tolerance, drift
        self.action: Any = None
        self.predicted: Any = at
        self.nominal: Any = None

    def start(self, state: Any, action: Any) -> None:
        """An edge holding ``action`` begins at ``state``."""
        self.action, self.predicted, self.nominal = action, state, state

    def step(self, observed: Any, action: Any = None) -> tuple[bool, bool]:
        """One more plant step of the edge, which applied ``action`` (default: the edge's):
        (corrected, drifted). ``drifted`` is only ever true together with ``corrected``."""
        action = self.action if action is None else action
        if self.predicted is None or action is None:  # no edge seen yet (a takeover)
            self.predicted = observed
            return False, False
        predicted, _, _ = self.model.step(self.predicted, action)
        if self.nominal is not None:
            self.nominal, _, _ = self.model.step(self.nominal, action)
        self.predicted = observed
        if same_state(observed, predicted, self.tolerance):
            return False, False
        drifted = (
            self.drift is not None
            and self.nominal is not None
            and self.drift.exceeded(observed, self.nominal)
        )
        return True, drifted


@dataclass(frozen=True, slots=True)
class Edge:
    """An edge as an observation tells it (the action the plant started, held ``tau``
    base steps): what ``edge_key`` and a group's ``follow`` read of a decision."""

    action: Any
    tau: int
