"""What a plant's registration fills in when a caller leaves a planning default out: the
one source of the defaults that ``anytime-mcts run``, :class:`~.Runtime`,
:class:`~.Controller` and ``plants.EnvController`` apply alike."""

from __future__ import annotations

from typing import Any

from .._config import PRESETS, SSPConfig, preset
from .._errors import ConfigError
from .._plant import Plant
from .._ps import PSConfig
from ._protocol import PlannerSpec, planner_spec

PLANNERS = (*sorted(PRESETS), "ps")


def planner_config(plant: Plant, name: str = "ssp", **overrides: Any) -> SSPConfig | PSConfig:
    """The planner ``name`` fitted to ``plant``: an SSP-MCTS preset (``ssp``, ``pw_hoot``,
    ``pw``, ``uct``...) with the plant's planning settings and, for the variants that choose
    tau, its tau range; or Predictive Sampling (``ps``) over the plant's horizon. Then
    ``overrides`` (``depth``, ``tau_min``, ``tau_max``, ``gamma``, ``ucb_c``; ``ps`` takes
    ``depth``, ``gamma`` and ``tau_max`` as its hold)."""
    if name not in PLANNERS:
        raise ConfigError(f"planner is {name!r}; allowed: {', '.join(PLANNERS)}")
    if name == "ps":
        ps: dict[str, Any] = {k: v for k, v in plant.planning.items() if k in ("depth", "gamma")}
        for key in ("depth", "gamma"):
            if key in overrides:
                ps[key] = overrides.pop(key)
        if "tau_max" in overrides:
            ps["tau"] = overrides.pop("tau_max")
        overrides.pop("tau_min", None)
        if overrides:
            raise ConfigError(f"ps takes depth, gamma, tau_max; not {sorted(overrides)}")
        return PSConfig(**ps)
    base = preset(name)
    fields = dict(plant.planning)
    if base.tau_max > 1:
        fields["tau_min"], fields["tau_max"] = plant.tau_range
    fields.update(overrides)
    if base.tau_max == 1:
        fields.pop("tau_min", None)
        fields.pop("tau_max", None)
    return base.replace(**fields)


def default_planner(plant: Plant) -> PlannerSpec:
    """The planner a caller gets without naming one: SSP-MCTS fitted to ``plant``
    (:func:`planner_config`), as ``anytime-mcts run`` builds it with no planner flags."""
    return planner_spec(planner_config(plant))


def preempt_of(plant: Plant, preempt: float | str | None) -> float | None:
    """The drift threshold in force: ``"auto"`` is the plant's own (``plant.preempt``, None
    for a plant that has none), None never cuts an edge, a number is itself. A number for
    a plant whose states have no distance (``drift_scale`` None) is a ConfigError."""
    if preempt == "auto":
        return plant.preempt
    if preempt is not None and plant.drift_scale is None:
        raise ConfigError(
            f"preempt is {preempt!r}: {plant.env_id} has no drift scale (its states have no "
            "distance); allowed: auto, None"
        )
    return None if preempt is None else float(preempt)


def first_periods(plant: Plant, first_wait: float | str, period: float) -> float:
    """How many periods the plant waits for an episode's first decision (it does not move
    meanwhile): ``"auto"`` the plant's longest hold (``plant.tau_range[1]`` base steps),
    a number that many plant seconds; never less than one period. Without it an episode
    began on the search of one period, which on an expensive plant is one or two
    simulations (Walker2d-v5's 8 ms: seeds 0, 7 and 8 fell within 9 steps, docs/runtime.md)."""
    if first_wait == "auto":
        return float(max(1, int(plant.tau_range[1])))
    return max(1.0, float(first_wait) / period)
