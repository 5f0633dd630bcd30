"""An asyncio loop that owns the plant: Pendulum-v1 stepped every 50 ms ± ``--jitter``
(``asyncio.sleep``), the controller asked for each action from the event loop, and a
second task that takes a moment of the loop's time now and then (a logger, a UI).

    .venv/bin/python scripts/examples/asyncio_loop.py [--episodes 2] [--jitter 0.2] [--steps N]

``act_env`` never waits on the real clock (the search is in the worker process), so it is
called from the event loop itself; a step that comes late by what the other task took is
one whose deadlines move later, not a miss.
"""

from __future__ import annotations

import argparse
import asyncio
import random
import sys
import time

import gymnasium as gym

import plants


async def busy(stop: asyncio.Event) -> None:
    """Another task of the loop: 5 ms of work every 120 ms."""
    while not stop.is_set():
        await asyncio.sleep(0.12)
        end = time.perf_counter() + 0.005
        while time.perf_counter() < end:
            pass


async def episode(ctl: plants.EnvController, seed: int, jitter: float, steps: int | None) -> dict:
    env = gym.make("Pendulum-v1")
    env.reset(seed=seed)
    rng = random.Random(seed)
    action = ctl.reset_env(env, seed=seed)
    total, k = 0.0, 0
    while True:
        _, reward, terminated, truncated, _ = env.step(action)
        total += float(reward)
        k += 1
        if terminated or truncated or k == steps:
            break
        ctl.observe_env(env)  # the state the next step starts from, known at once
        await asyncio.sleep(ctl.period * (1.0 + rng.uniform(-jitter, jitter)))
        action = ctl.act_env(env)
    env.close()
    return {"seed": seed, "return": total, **ctl.summary()}


async def main_async(episodes: int, seed: int, jitter: float, steps: int | None) -> None:
    stop = asyncio.Event()
    other = asyncio.create_task(busy(stop))
    with plants.EnvController("Pendulum-v1") as ctl:
        for k in range(episodes):
            r = await episode(ctl, seed + k, jitter, steps)
            print(
                f"episode {k + 1}/{episodes} seed={r['seed']} return={r['return']:.2f} "
                f"decisions={r['decisions']} misses={r['misses']} offers={r['offers']}",
                flush=True,
            )
    stop.set()
    await other


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--episodes", type=int, default=2)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--jitter", type=float, default=0.2, help="period jitter: ±20%% is 0.2")
    p.add_argument("--steps", type=int, help="cut each episode after this many steps")
    args = p.parse_args(argv)
    if not 0.0 <= args.jitter < 1.0:
        p.error(f"--jitter is {args.jitter}; allowed: a number from 0 to below 1")
    asyncio.run(main_async(args.episodes, args.seed, args.jitter, args.steps))
    return 0


if __name__ == "__main__":
    sys.exit(main())
