"""The runtime around an anytime planner: planning workers behind a loop the caller owns
(:class:`Controller`), the project's asyncio plant loop (:class:`Runtime`), one process
with the simulated clock (:func:`run_episode_inline`), and what they are configured with
and report.

What is here is the documented surface (docs/runtime.md); the modules whose names begin
with an underscore are the runtime's own.
"""

from ._async import Interrupted, Runtime, stop_on_signals
from ._channel import handoff_floor
from ._controller import Controller
from ._defaults import PLANNERS, default_planner, planner_config, preempt_of
from ._edges import Drift, drift_of
from ._estimate import Estimator, estimator_for
from ._inline import PlannerFactory, run_episode_inline
from ._progress import show_compiles
from ._protocol import AnytimePlanner, DecisionLike, HoldLimited, PlannerSpec, planner_spec
from ._results import EpisodeResult
from ._runtime_config import MAX_PLANNERS, MissPolicy, RuntimeConfig, auto_planners
from ._sched import die_with_parent
from ._supervisor import WorkerLost
from ._telemetry import StepRow, Telemetry

__all__ = [
    "MAX_PLANNERS",
    "PLANNERS",
    "AnytimePlanner",
    "Controller",
    "DecisionLike",
    "Drift",
    "EpisodeResult",
    "Estimator",
    "HoldLimited",
    "Interrupted",
    "MissPolicy",
    "PlannerFactory",
    "PlannerSpec",
    "Runtime",
    "RuntimeConfig",
    "StepRow",
    "Telemetry",
    "WorkerLost",
    "auto_planners",
    "default_planner",
    "die_with_parent",
    "drift_of",
    "estimator_for",
    "handoff_floor",
    "planner_config",
    "planner_spec",
    "preempt_of",
    "run_episode_inline",
    "show_compiles",
    "stop_on_signals",
]
