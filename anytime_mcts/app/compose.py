"""How the application puts a plant and a planner together: the planner presets fitted to a
plant's defaults and the command line's overrides, plant options, the pre-emption rule."""

from __future__ import annotations

import argparse
import json
import math
from typing import Any

from .._config import PRESETS, SSPConfig, preset
from .._errors import ConfigError
from .._plant import Plant
from .._ps import PSConfig

PLANNERS = (*sorted(PRESETS), "ps")


def planner_config(
    plant: Plant, name: str, args: argparse.Namespace | None = None
) -> SSPConfig | PSConfig:
    """The planner ``name`` fitted to ``plant``: an SSP-MCTS preset with the plant's planning
    defaults and its tau range for the variants that choose tau, or Predictive Sampling
    (``ps``) over the plant's horizon; then any command-line overrides."""
    overrides: dict[str, Any] = {}
    if args is not None:
        for key in ("depth", "tau_min", "tau_max", "gamma", "ucb_c"):
            value = getattr(args, key, None)
            if value is not None:
                overrides[key] = value
    if name == "ps":
        ps: dict[str, Any] = {k: v for k, v in plant.planning.items() if k in ("depth", "gamma")}
        for key in ("depth", "gamma"):
            if key in overrides:
                ps[key] = overrides.pop(key)
        if "tau_max" in overrides:
            ps["tau"] = overrides.pop("tau_max")
        overrides.pop("tau_min", None)
        if overrides:
            raise ConfigError(f"ps takes --depth, --gamma, --tau-max; not {sorted(overrides)}")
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


def make_plant(
    env_id: str, options: list[str] | None = None, defaults: dict[str, Any] | None = None
) -> Plant:
    """The plant ``env_id`` with ``--plant-opt`` ``options`` over ``defaults``."""
    import plants

    return plants.make(env_id, **{**(defaults or {}), **_plant_options(options or [])})


def _plant_options(items: list[str]) -> dict[str, Any]:
    """``KEY=VALUE`` pairs; values are JSON (numbers, true/false, objects) or else strings."""
    out: dict[str, Any] = {}
    for item in items:
        key, sep, raw = item.partition("=")
        if not sep or not key:
            raise ConfigError(f"plant option {item!r} is not KEY=VALUE")
        try:
            out[key] = json.loads(raw)
        except json.JSONDecodeError:
            out[key] = raw
    return out


def preempt_threshold(plant: Plant, text: str) -> float | None:
    """``--preempt``: ``auto`` (the plant's default), ``off``, or a threshold > 0."""
    if text == "auto":
        return plant.preempt
    if text == "off":
        return None
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not (math.isfinite(value) and value > 0.0):
        raise ConfigError(f"--preempt is {text!r}; allowed: auto, off, or a number > 0")
    if plant.drift_scale is None:
        raise ConfigError(
            f"--preempt {text}: {plant.env_id} has no drift scale (its states have no "
            "distance); allowed: auto, off"
        )
    return value


def ssp_config(plant: Plant, name: str, args: argparse.Namespace | None = None) -> SSPConfig:
    """:func:`planner_config` for the commands that measure SSP-MCTS itself."""
    cfg = planner_config(plant, name, args)
    if not isinstance(cfg, SSPConfig):
        raise ConfigError(f"planner {name!r} is not SSP-MCTS; allowed: {', '.join(PRESETS)}")
    return cfg
