"""The runtime around a planner: plants, episodes and (later) the asynchronous plant loop."""

from ._inline import EpisodeResult, PlannerFactory, ci95, run_episode_inline, ssp_factory
from ._plant import ModelSpec, Plant, StepResult

__all__ = [
    "EpisodeResult",
    "ModelSpec",
    "PlannerFactory",
    "Plant",
    "StepResult",
    "ci95",
    "run_episode_inline",
    "ssp_factory",
]
