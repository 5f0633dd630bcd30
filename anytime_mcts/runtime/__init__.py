"""The runtime around a planner: plants, episodes inline, and the asynchronous plant loop
with a planner worker process over shared memory."""

from ._async import Interrupted, Runtime, RuntimeConfig, WorkerLost
from ._inline import EpisodeResult, PlannerFactory, ci95, run_episode_inline, ssp_factory
from ._plant import ModelSpec, Plant, StepResult
from ._protocol import AnytimePlanner, DecisionLike, PlannerSpec, ssp_spec
from ._session import PlannerSession

__all__ = [
    "AnytimePlanner",
    "DecisionLike",
    "EpisodeResult",
    "Interrupted",
    "ModelSpec",
    "PlannerFactory",
    "PlannerSession",
    "PlannerSpec",
    "Plant",
    "Runtime",
    "RuntimeConfig",
    "StepResult",
    "WorkerLost",
    "ci95",
    "run_episode_inline",
    "ssp_factory",
    "ssp_spec",
]
