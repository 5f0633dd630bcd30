"""How the application puts a plant and a planner together: the planner presets fitted to a
plant's defaults and the command line's overrides, plant options, the pre-emption rule."""

from __future__ import annotations

import argparse
import json
import math
from typing import Any, Literal

from .._config import PRESETS, SSPConfig
from .._errors import ConfigError
from .._plant import Plant
from .._ps import PSConfig
from ..runtime import PLANNERS
from ..runtime import planner_config as runtime_planner_config

__all__ = ["PLANNERS", "make_plant", "planner_config", "preempt_threshold", "ssp_config"]


def planner_config(
    plant: Plant, name: str, args: argparse.Namespace | None = None
) -> SSPConfig | PSConfig:
    """:func:`~anytime_mcts.runtime.planner_config` with the command line's overrides."""
    overrides: dict[str, Any] = {}
    if args is not None:
        for key in ("depth", "tau_min", "tau_max", "gamma", "ucb_c"):
            value = getattr(args, key, None)
            if value is not None:
                overrides[key] = value
    return runtime_planner_config(plant, name, **overrides)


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


def preempt_threshold(plant: Plant, text: str) -> float | Literal["auto"] | None:
    """``--preempt`` as ``RuntimeConfig.preempt`` takes it: ``auto`` (the plant's own
    threshold), ``off`` (None), or a threshold > 0."""
    if text == "auto":
        return "auto"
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
