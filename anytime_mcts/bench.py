"""Benchmarks of the planner; they print figures, they do not assert."""

from __future__ import annotations

import statistics
from typing import Any

from clocks import RealClock

from ._config import SSPConfig
from ._model import Model
from ._planner import SSPPlanner
from .runtime import Plant, ci95, run_episode_inline, ssp_factory


def bench_planner(
    plant: Plant,
    config: SSPConfig,
    *,
    seconds: float,
    sims_per_decision: int | None = None,
    seed: int = 0,
    driver: str = "compiled",
) -> dict[str, Any]:
    """Simulations and model steps per second of one planner on one core.

    The planner searches from the plant's start state, deciding and advancing every
    ``sims_per_decision`` simulations (as in an episode; default 2000, 20 for Atari), for
    ``seconds`` of wall time. ``warmup_s`` is the first call (compilation when the model is
    compiled). ``driver`` "python" plans with the plant's plain-Python model where it has
    one, else with its model's Python ``step`` alone.

    For emulated plants (a model with ``raw_frames``), every planner segment is followed by
    a segment of bare ``ale.act`` frames of the same length, and ``frames_ratio`` is the
    median ratio of the planner's frame rate to the bare rate over those pairs.
    """
    frame_skip = int(getattr(plant, "frame_skip", 1))
    if sims_per_decision is None:
        sims_per_decision = 20 if frame_skip > 1 else 2000
    clock = RealClock()
    model: Model = plant.model_spec.build()
    if driver == "python":
        spec = getattr(plant, "python_model_spec", None)
        model = spec.build() if spec is not None else _PythonOnly(model)
    planner = SSPPlanner(model, config, seed=seed)
    planner.reset(plant.reset(seed))
    t0 = clock.now()
    planner.improve(1)
    warmup = clock.now() - t0
    raw_frames = getattr(model, "raw_frames", None)
    rates, step_rates, raw_rates, ratios = [], [], [], []
    sims_total, steps_total, busy = 0, 0, 0.0
    start = clock.now()
    while busy < seconds:
        s0, t0 = planner.model_steps, clock.now()
        n = planner.improve(sims_per_decision)
        dt = clock.now() - t0
        steps = planner.model_steps - s0
        busy += dt
        rates.append(n / dt)
        step_rates.append(steps / dt)
        sims_total += n
        steps_total += steps
        if raw_frames is not None:
            t0 = clock.now()
            raw_frames(steps * frame_skip, seed=len(rates))
            raw_rates.append(steps * frame_skip / (clock.now() - t0))
            ratios.append(step_rates[-1] * frame_skip / raw_rates[-1])
        planner.advance(planner.decide())
        if planner.root_terminal:  # the episode would end here: start over
            planner.reset(plant.reset(seed))
    out: dict[str, Any] = {
        "sims_per_s": statistics.median(rates),
        "model_steps_per_s": statistics.median(step_rates),
        "sims_per_s_mean": sims_total / busy,
        "segments": len(rates),
        "simulations": sims_total,
        "model_steps": steps_total,
        "seconds": clock.now() - start,
        "warmup_s": warmup,
        "sims_per_decision": sims_per_decision,
        "driver": driver,
    }
    if raw_frames is not None:
        out["frames_per_s"] = statistics.median(step_rates) * frame_skip
        out["raw_frames_per_s"] = statistics.median(raw_rates)
        out["frames_ratio"] = statistics.median(ratios)
    return out


def bench_quality(
    plant_ids: list[str],
    planners: list[str],
    *,
    sims_per_step: int,
    episodes: int,
    seed: int = 0,
    max_steps: int | None = None,
) -> list[dict[str, Any]]:
    """Mean return (95% CI) and goal rate of each planner on each plant, simulated clock."""
    import plants

    from .cli import planner_config

    rows = []
    for env_id in plant_ids:
        plant = plants.make(env_id)
        model = plant.model_spec.build()
        for name in planners:
            cfg = planner_config(plant, name)
            results = [
                run_episode_inline(
                    plant,
                    model,
                    ssp_factory(cfg),
                    sims_per_step=sims_per_step,
                    seed=seed + k,
                    max_steps=max_steps,
                )
                for k in range(episodes)
            ]
            returns = [r.ret for r in results]
            rows.append(
                {
                    "plant": env_id,
                    "planner": name,
                    "sims_per_step": sims_per_step,
                    "episodes": episodes,
                    "mean_return": statistics.fmean(returns),
                    "ci95": ci95(returns),
                    "terminated_rate": statistics.fmean(r.terminated for r in results),
                    "mean_steps": statistics.fmean(r.steps for r in results),
                }
            )
        plant.close()
    return rows


class _PythonOnly:
    """A model seen through its Python ``step`` alone."""

    def __init__(self, model: Model) -> None:
        self.action_space = model.action_space
        self.step = model.step
