"""The paper's evaluation as a command: return curves, tau distributions and the Atari
table, and the model-error panel.

A sweep is a list of cells (environment, planner, budget, episode seed); each cell is one
episode with the simulated clock (the panel's real-clock rows aside), so results do not
depend on the machine. Finished cells are appended to the CSV as they come in, so an
interrupted sweep resumes where it stopped.

The modules: :mod:`.presets` (what a sweep runs), :mod:`.cells` (one cell), :mod:`.store`
(the CSV), :mod:`.executors` (a local pool or Ray, and :func:`sweep`), :mod:`.report` (plots
and tables).
"""

from .cells import cell_config, run_cell
from .executors import project_wheel, ray_runtime_env, run_local, run_ray, sweep
from .presets import (
    ROBUST_PLANNERS,
    ROBUST_PLANTS,
    ROBUST_PRESETS,
    SWEEP_PRESETS,
    Preset,
    RobustPlanner,
    RobustPlant,
    RobustPreset,
    SweepCell,
    robustness_cells,
    sweep_preset,
)
from .report import paired, paper_table1, report, robustness_report, robustness_table
from .store import COLUMNS, ROBUST_COLUMNS, ResultsFile, comparable, provenance

__all__ = [
    "COLUMNS",
    "ROBUST_COLUMNS",
    "ROBUST_PLANNERS",
    "ROBUST_PLANTS",
    "ROBUST_PRESETS",
    "SWEEP_PRESETS",
    "Preset",
    "ResultsFile",
    "RobustPlanner",
    "RobustPlant",
    "RobustPreset",
    "SweepCell",
    "cell_config",
    "comparable",
    "paired",
    "paper_table1",
    "project_wheel",
    "provenance",
    "ray_runtime_env",
    "report",
    "robustness_cells",
    "robustness_report",
    "robustness_table",
    "run_cell",
    "run_local",
    "run_ray",
    "sweep",
    "sweep_preset",
]
