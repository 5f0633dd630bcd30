"""One cell of a sweep: one episode, in this process."""

from __future__ import annotations

import dataclasses
import json
from typing import Any

from clocks import RealClock

from ..._plant import EpisodeCapped
from ...runtime import planner_spec, run_episode_inline
from ..compose import planner_config
from .presets import SweepCell


def cell_config(plant: Any, cell: SweepCell) -> Any:
    """The planner configuration of ``cell`` on ``plant``."""

    cfg = planner_config(plant, cell.preset or cell.planner)
    overrides = dict(cell.overrides)
    tau = overrides.pop("tau", None)
    if tau is not None and cell.preset != "ps":
        tau = plant.tau_range[1] if tau == "max" else int(tau)
        overrides.update(tau_min=tau, tau_max=tau)
    return dataclasses.replace(cfg, **overrides) if overrides else cfg


def run_cell(cell: SweepCell, progress: Any = None) -> dict[str, Any]:
    """Run one cell in this process; ``progress.put((key, steps))`` reports as it goes."""
    import plants

    from ...runtime import estimator_for

    learning = dict(cell.overrides)
    adapt = "auto" if learning.pop("adapt", False) else "off"
    options = dict(cell.plant_options)
    if learning.pop("oracle", False):  # the model with the plant's own parameters
        options["model_params"] = options["params"]
    plant = plants.make(cell.env, **options)
    cell = dataclasses.replace(cell, overrides=learning)
    cfg = cell_config(plant, cell)
    total = cell.max_steps or (plant.max_steps if isinstance(plant, EpisodeCapped) else 1000)

    def on_step(step: int, action: Any, reward: float) -> None:
        if progress is not None and step % 20 == 0:
            progress.put((cell.key, step, total))

    clock = RealClock()
    t0 = clock.now()
    if cell.clock == "real":
        from ...runtime import Runtime, RuntimeConfig

        rcfg = RuntimeConfig(
            clock="real", max_steps=cell.max_steps, standby=False,
            adapt=adapt, planners=cell.planners,
        )  # fmt: skip
        with Runtime(plant, planner_spec(cfg), rcfg) as runtime:
            (ep,) = runtime.run(1, cell.seed)
    else:
        model = plant.model_spec.build()
        ep = run_episode_inline(
            plant,
            model,
            planner_spec(cfg).build,
            sims_per_step=cell.budget,
            seed=cell.seed,
            max_steps=cell.max_steps,
            on_step=on_step,
            estimator=estimator_for(plant, model, adapt),
            planners=cell.planners,
        )
    seconds = clock.now() - t0
    plant.close()
    if progress is not None:
        progress.put((cell.key, -1, total))
    row = {
        "experiment": cell.experiment,
        "env": cell.label or cell.env,
        "planner": cell.planner,
        "budget": cell.budget,
        "seed": cell.seed,
        "return": ep.total_return,
        "steps": ep.steps,
        "decisions": ep.decisions,
        "terminated": int(ep.terminated),
        "corrections": ep.corrections,
        "misses": ep.misses,
        "tau_hist": json.dumps({str(k): v for k, v in sorted(ep.tau_hist.items())}),
        "seconds": round(seconds, 3),
        "seconds_per_step": round(seconds / max(ep.steps, 1), 5),
        "planners": cell.planners,
    }
    if cell.experiment == "robustness":
        row.update(clock=cell.clock, preemptions=ep.preemptions)
    return row


# -- results on disk -----------------------------------------------------------------------
