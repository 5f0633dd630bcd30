"""What the runtime needs of a plant (the real environment) and of its planning model."""

from __future__ import annotations

import importlib
from dataclasses import dataclass, field
from typing import Any, Protocol

from .._errors import ConfigError
from .._model import Model
from .._spaces import ActionSpace


@dataclass(frozen=True, slots=True)
class StepResult:
    """What one base step of a plant reported."""

    reward: float
    terminated: bool
    truncated: bool


@dataclass(frozen=True, slots=True)
class ModelSpec:
    """How to build a planning model anywhere, from plain data: ``module:function`` and
    keyword arguments that are themselves plain data (numbers, strings, tuples, dicts)."""

    factory: str
    kwargs: dict[str, Any] = field(default_factory=dict)

    def build(self) -> Model:
        module_name, _, func_name = self.factory.partition(":")
        if not func_name:
            raise ConfigError(
                f"model factory {self.factory!r} is not of the form 'module:function'"
            )
        func = getattr(importlib.import_module(module_name), func_name)
        model: Model = func(**self.kwargs)
        return model


class Plant(Protocol):
    """A real environment advanced by the runtime, one base step at a time."""

    env_id: str
    action_space: ActionSpace
    control_period: float  # seconds of plant time per base step
    tau_range: tuple[int, int]  # default (tau_min, tau_max) in base steps
    planning: dict[str, Any]  # SSPConfig fields suited to this plant (depth, gamma, ...)
    model_spec: ModelSpec  # builds the planning model, in this process or another

    def reset(self, seed: int) -> Any:
        """Start an episode; returns the true state as a model state."""
        ...

    def step(self, action: Any) -> StepResult:
        """Apply ``action`` for one base step."""
        ...

    def state(self) -> Any:
        """The true state now, as a model state (a copy the plant will not change)."""
        ...

    def close(self) -> None: ...
