"""``scripts/demo``: one Pendulum-v1 episode planned by SSP-MCTS with the simulated clock."""

from __future__ import annotations

import argparse
import math
from typing import Any

from rich.console import Console


def run_demo(args: argparse.Namespace) -> int:
    import plants

    from .cli import planner_config
    from .runtime import run_episode_inline, ssp_factory

    console = Console(highlight=False)
    plant = plants.make("Pendulum-v1")
    cfg = planner_config(plant, "ssp")
    model = plant.model_spec.build()
    console.print(
        f"[bold]anytime-mcts demo[/]: Pendulum-v1, SSP-MCTS (tau in [{cfg.tau_min}, "
        f"{cfg.tau_max}] steps, depth {cfg.depth} steps), simulated clock, "
        f"{args.sims_per_step} simulations per step, seed {args.seed}"
    )
    total = 0.0

    def on_step(step: int, action: Any, reward: float) -> None:
        nonlocal total
        total += reward
        if step % 20 == 0:
            theta = math.remainder(float(plant.state()[0]), 2 * math.pi)
            console.print(
                f"step {step:3d}  angle {math.degrees(theta):7.1f} deg  torque {action:+.2f}  "
                f"return so far {total:9.2f}"
            )

    result = run_episode_inline(
        plant,
        model,
        ssp_factory(cfg),
        sims_per_step=args.sims_per_step,
        seed=args.seed,
        on_step=on_step,
    )
    plant.close()
    taus = ", ".join(f"{t}:{n}" for t, n in sorted(result.tau_hist.items()))
    console.print(f"decisions {result.decisions}, chosen tau (steps:count) {taus}")
    console.print(f"[bold]return {result.ret:.2f}[/] over {result.steps} steps")
    return 0
