"""Your loop, our planner: a plain ``while`` loop that steps gymnasium's Pendulum-v1 itself
at 20 Hz with ``time.sleep`` and asks the controller for each action.

    .venv/bin/python scripts/examples/own_loop.py [--episodes 3] [--seed 0] [--json]
        [--jitter 0.2] [--planners 1] [--params '{"m": 1.3}'] [--steps N]

The planner works in a worker process while this loop sleeps; ``act_env`` returns at once
with the action for the step just begun (the newest decision whose edge starts now, the
action in force, or the miss policy when the worker was late). ``--jitter 0.2`` draws each
step's period uniformly within ±20% of 50 ms, as a loop on a busy machine would run;
``--params`` makes the environment differ from the model (the controller learns it).
"""

from __future__ import annotations

import argparse
import json
import random
import sys
import time

import gymnasium as gym

import plants
from anytime_mcts.runtime import RuntimeConfig


def episode(
    ctl: plants.EnvController, env: gym.Env, seed: int, jitter: float, steps: int | None
) -> dict:
    """One episode of the user's loop (cut after ``steps`` base steps, if given)."""
    rng = random.Random(seed)
    env.reset(seed=seed)
    action = ctl.reset_env(env, seed=seed)  # waits for the first decision (one period)
    total, next_step, k = 0.0, time.monotonic(), 0
    while True:
        _, reward, terminated, truncated, _ = env.step(action)
        total += float(reward)
        k += 1
        if terminated or truncated or k == steps:
            break
        ctl.observe_env(env)  # the state the next step starts from: the worker corrects now
        next_step += ctl.period * (1.0 + rng.uniform(-jitter, jitter))
        time.sleep(max(0.0, next_step - time.monotonic()))  # the loop's own timer
        action = ctl.act_env(env)  # returns at once: the search runs in the worker
    return {"seed": seed, "return": total, **ctl.summary()}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--episodes", type=int, default=3)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--jitter", type=float, default=0.0, help="period jitter, e.g. 0.2: ±20%%")
    p.add_argument("--planners", default="1", help="planning workers (N or auto)")
    p.add_argument("--params", default="{}", help="the environment's parameters (JSON)")
    p.add_argument("--steps", type=int, help="cut each episode after this many steps")
    p.add_argument("--json", action="store_true", help="one JSON object at the end")
    args = p.parse_args(argv)
    if not 0.0 <= args.jitter < 1.0:
        p.error(f"--jitter is {args.jitter}; allowed: a number from 0 to below 1")
    params = json.loads(args.params)
    planners = args.planners if args.planners == "auto" else int(args.planners)
    env = gym.make("Pendulum-v1")
    for name, value in params.items():  # the environment, not the model, is changed
        setattr(env.unwrapped, name, value)
    results = []
    with plants.EnvController("Pendulum-v1", config=RuntimeConfig(planners=planners)) as ctl:
        for k in range(args.episodes):
            r = episode(ctl, env, args.seed + k, args.jitter, args.steps)
            results.append(r)
            if not args.json:
                print(
                    f"episode {k + 1}/{args.episodes} seed={r['seed']} "
                    f"return={r['return']:.2f} decisions={r['decisions']} "
                    f"misses={r['misses']} offers={r['offers']} repeats={r['repeats']}",
                    flush=True,
                )
    env.close()
    if args.json:
        print(json.dumps({"episodes": results}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
