"""The runtime around a planner: plants, episodes and (later) the asynchronous plant loop."""

from ._inline import EpisodeResult, ci95, run_episode_inline
from ._plant import ModelSpec, Plant, StepResult

__all__ = ["EpisodeResult", "ModelSpec", "Plant", "StepResult", "ci95", "run_episode_inline"]
