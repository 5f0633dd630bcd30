"""anytime-mcts: SSP-MCTS, Monte Carlo Tree Search with scalable simulation periods.

The public API is what ``__all__`` lists; modules starting with ``_`` are internal.
"""

from ._config import PRESETS, SSPConfig, preset
from ._errors import (
    AnytimeMCTSError,
    ConfigError,
    ModelError,
    PlannerStateError,
    StateError,
    TelemetryError,
)
from ._model import (
    ActionNoise,
    CompiledModel,
    Holding,
    Model,
    RawFrames,
    Refittable,
    RollingOut,
    WithPolicy,
    check_parameters,
    refit,
)
from ._planner import Budget, Cell, Decision, Edge, SSPPlanner, simulation_limit
from ._plant import EpisodeCapped, FrameSkipping, ModelSpec, Plant, StepResult, WithPythonModel
from ._ps import PSConfig, PSDecision, PSPlanner
from ._rng import normals, uniforms
from ._spaces import ActionSpace, Box, Discrete

__all__ = [
    "PRESETS",
    "ActionNoise",
    "ActionSpace",
    "AnytimeMCTSError",
    "Box",
    "Budget",
    "Cell",
    "CompiledModel",
    "ConfigError",
    "Decision",
    "Discrete",
    "Edge",
    "EpisodeCapped",
    "FrameSkipping",
    "Holding",
    "Model",
    "ModelError",
    "ModelSpec",
    "PSConfig",
    "PSDecision",
    "PSPlanner",
    "PlannerStateError",
    "Plant",
    "RawFrames",
    "Refittable",
    "RollingOut",
    "SSPConfig",
    "SSPPlanner",
    "StateError",
    "StepResult",
    "TelemetryError",
    "WithPolicy",
    "WithPythonModel",
    "check_parameters",
    "normals",
    "preset",
    "refit",
    "simulation_limit",
    "uniforms",
]
