"""The runtime around a planner: plants, episodes inline, and the asynchronous plant loop
with a planner worker process over shared memory."""

from .._plant import ModelSpec, Plant, StepResult
from ._async import Interrupted, Runtime, stop_on_signals
from ._controller import Controller
from ._defaults import PLANNERS, default_planner, planner_config, preempt_of
from ._edges import Drift, EdgeWatch, HoldCap, drift_of
from ._estimate import Estimator, Fit, adapted_names, estimator_for
from ._inline import PlannerFactory, run_episode_inline
from ._parallel import Member, RootParallel, merge, planner_seed
from ._progress import show_compiles
from ._protocol import (
    AnytimePlanner,
    DecisionLike,
    HoldLimited,
    PlannerSpec,
    planner_spec,
)
from ._results import EpisodeResult
from ._runtime_config import RuntimeConfig, auto_planners
from ._session import PlannerSession
from ._supervisor import WorkerLost

__all__ = [
    "PLANNERS",
    "AnytimePlanner",
    "Controller",
    "DecisionLike",
    "Drift",
    "EdgeWatch",
    "EpisodeResult",
    "Estimator",
    "Fit",
    "HoldCap",
    "HoldLimited",
    "Interrupted",
    "Member",
    "ModelSpec",
    "PlannerFactory",
    "PlannerSession",
    "PlannerSpec",
    "Plant",
    "RootParallel",
    "Runtime",
    "RuntimeConfig",
    "StepResult",
    "WorkerLost",
    "adapted_names",
    "auto_planners",
    "default_planner",
    "drift_of",
    "estimator_for",
    "merge",
    "planner_config",
    "planner_seed",
    "planner_spec",
    "preempt_of",
    "run_episode_inline",
    "show_compiles",
    "stop_on_signals",
]
