"""What the runtime needs of a plant (the real environment) and of its planning model."""

from __future__ import annotations

import importlib
from dataclasses import dataclass, field
from typing import Any, Protocol, runtime_checkable

from ._errors import ConfigError
from ._model import ActionNoise, Model, refit
from ._spaces import ActionSpace


@dataclass(frozen=True, slots=True)
class StepResult:
    """What one base step of a plant reported."""

    reward: float
    terminated: bool
    truncated: bool


@dataclass(frozen=True, slots=True)
class ModelSpec:
    """How to build a planning model anywhere, from plain data: ``module:function`` and
    keyword arguments that are themselves plain data (numbers, strings, tuples, dicts).
    ``action_noise`` > 0 makes the built model stochastic (see :class:`ActionNoise`);
    ``parameters`` refit the built model (:func:`~._model.refit`: physical parameters by
    name, as a plant's ``params`` names them)."""

    factory: str
    kwargs: dict[str, Any] = field(default_factory=dict)
    action_noise: float = 0.0
    parameters: dict[str, float] = field(default_factory=dict)

    def build(self) -> Model:
        module_name, _, func_name = self.factory.partition(":")
        if not func_name:
            raise ConfigError(
                f"model factory {self.factory!r} is not of the form 'module:function'"
            )
        func = getattr(importlib.import_module(module_name), func_name)
        model: Model = refit(func(**self.kwargs), self.parameters)
        return ActionNoise(model, self.action_noise) if self.action_noise else model


class Plant(Protocol):
    """A real environment advanced by the runtime, one base step at a time."""

    @property
    def env_id(self) -> str: ...

    @property
    def action_space(self) -> ActionSpace: ...

    @property
    def control_period(self) -> float:
        """Seconds of plant time per base step."""
        ...

    @property
    def tau_range(self) -> tuple[int, int]:
        """Default (tau_min, tau_max) in base steps."""
        ...

    @property
    def planning(self) -> dict[str, Any]:
        """SSPConfig fields suited to this plant (depth, gamma, ...)."""
        ...

    @property
    def model_spec(self) -> ModelSpec:
        """Builds the planning model, in this process or another."""
        ...

    @property
    def drift_scale(self) -> tuple[float, ...] | None:
        """Per state dimension, the difference that counts as 1 when the runtime measures
        drift from a decision's trajectory; None for states without a distance."""
        ...

    @property
    def preempt(self) -> float | None:
        """The default drift threshold at which the runtime cuts an edge (None: never)."""
        ...

    @property
    def exact(self) -> bool:
        """True when the plant is deterministic and its model reproduces it bit for bit."""
        ...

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


# Optional capabilities of a plant, declared: the benchmarks and sweeps use them where a
# plant has them (``isinstance(plant, FrameSkipping)``), and a plant of your own needs none.


@runtime_checkable
class FrameSkipping(Protocol):
    """A plant whose base step is several emulator frames or physics steps."""

    @property
    def frame_skip(self) -> int:
        """Frames (ALE) or physics steps (MuJoCo) per base step."""
        ...


@runtime_checkable
class EpisodeCapped(Protocol):
    """A plant whose episodes end after a known number of base steps."""

    @property
    def max_steps(self) -> int:
        """The episode cap (base steps)."""
        ...


@runtime_checkable
class WithPythonModel(Protocol):
    """A plant that also has a plain-Python model beside its compiled one (so that the
    benchmarks can compare the planner's two drivers on one plant)."""

    @property
    def python_model_spec(self) -> ModelSpec | None:
        """Builds the plain-Python model; None where there is none."""
        ...
