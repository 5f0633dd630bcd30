"""The fast classic-control models against gymnasium's own step, and the core's imports."""

from __future__ import annotations

import ast
import pathlib
import subprocess
import sys

import gymnasium as gym
import numpy as np
import pytest

from plants import mountain_car_model, pendulum_model
from plants.classic import pendulum_model_python

ROOT = pathlib.Path(__file__).resolve().parents[1]


@pytest.mark.parametrize(
    ("env_id", "make_model"),
    [("Pendulum-v1", pendulum_model), ("MountainCarContinuous-v0", mountain_car_model)],
)
def test_model_matches_gymnasium_bit_for_bit(env_id, make_model):
    env = gym.make(env_id)
    model = make_model()
    raw = env.unwrapped
    rng = np.random.default_rng(0)
    low, high = env.action_space.low[0], env.action_space.high[0]
    episode = 0
    env.reset(seed=episode)
    state = np.array(raw.state, dtype=np.float64)
    compared = 0
    for i in range(10_000):
        # Mostly inside the space, sometimes outside (both clip), always float32 like the plant.
        a = (
            np.float32(rng.uniform(1.5 * low, 1.5 * high))
            if i % 5 == 0
            else np.float32(rng.uniform(low, high))
        )
        _, reward, terminated, truncated, _ = env.step(np.array([a], dtype=np.float32))
        predicted, model_reward, model_done = model.step(state, float(a))
        observed = np.array(raw.state, dtype=np.float64)
        assert predicted.tobytes() == observed.tobytes(), (i, predicted, observed)
        assert model_reward == reward, (i, model_reward, reward)
        assert model_done == terminated
        compared += 1
        state = observed
        if terminated or truncated:
            episode += 1
            env.reset(seed=episode)
            state = np.array(raw.state, dtype=np.float64)
    assert compared == 10_000
    assert episode >= 10


def test_plain_python_pendulum_agrees_with_the_exact_model():
    exact, plain = pendulum_model(), pendulum_model_python()
    rng = np.random.default_rng(1)
    s = (float(rng.uniform(-np.pi, np.pi)), 0.0)
    for _ in range(2000):
        u = float(np.float32(rng.uniform(-2.5, 2.5)))
        s2, r2, _ = plain.step(s, u)
        e2, er, _ = exact.step(np.array(s), u)
        np.testing.assert_allclose(s2, e2, rtol=0, atol=1e-7)
        assert r2 == pytest.approx(er, abs=1e-7)
        s = (float(e2[0]), float(e2[1]))


def test_mountain_car_state_stays_float32_values():
    model = mountain_car_model()
    s = np.array([-0.5, 0.0])
    for _ in range(50):
        s, _, _ = model.step(s, 1.0)
        assert np.array_equal(s.astype(np.float32).astype(np.float64), s)


CORE = [p for p in (ROOT / "anytime_mcts").glob("_*.py")]
FORBIDDEN = {
    "gymnasium", "ale_py", "multiprocessing", "time", "plants", "asyncio", "threading", "clocks",
}  # fmt: skip
# Modules of the package the core must not reach (relative imports), nor anytime_mcts.X.
OUTER = {"runtime", "app"}


@pytest.mark.parametrize("path", CORE, ids=lambda p: p.name)
def test_core_modules_import_nothing_forbidden(path):
    tree = ast.parse(path.read_text())
    names, outer = set(), set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names |= {a.name.split(".")[0] for a in node.names}
            outer |= {a.name.split(".")[1] for a in node.names if a.name.count(".") >= 1}
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            names.add(node.module.split(".")[0])
            if node.module.startswith("anytime_mcts."):
                outer.add(node.module.split(".")[1])
        elif isinstance(node, ast.ImportFrom) and node.level == 1:
            outer |= {node.module.split(".")[0]} if node.module else {a.name for a in node.names}
    assert not names & FORBIDDEN, f"{path.name} imports {names & FORBIDDEN}"
    assert not outer & OUTER, f"{path.name} imports the package's {outer & OUTER}"


@pytest.mark.parametrize(
    "path", sorted((ROOT / "anytime_mcts" / "runtime").glob("*.py")), ids=lambda p: p.name
)
def test_the_runtime_imports_neither_the_app_nor_the_plants(path):
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom):
            module = node.module or ""
            assert not (node.level == 2 and module.split(".")[0] == "app"), path.name
            assert not (node.level == 0 and module.split(".")[0] == "plants"), path.name
        elif isinstance(node, ast.Import):
            assert not any(a.name.split(".")[0] == "plants" for a in node.names), path.name


def test_importing_the_planner_loads_no_gymnasium():
    code = (
        "import sys, anytime_mcts, anytime_mcts.runtime;"
        "bad = [m for m in ('gymnasium', 'ale_py', 'plants', 'anytime_mcts.app', 'mujoco')"
        " if m in sys.modules];"
        "print(bad); sys.exit(1 if bad else 0)"
    )
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stdout + proc.stderr


def test_importing_the_plants_loads_no_mujoco():
    """`import mujoco` starts a child process (glfw's version probe): a signal that reached
    the run during it printed the child's BrokenPipeError under the run's one-line message.
    Only a MuJoCo plant or model imports it."""
    code = (
        "import sys, plants, anytime_mcts.app.cli;"
        "plants.make('Pendulum-v1').model_spec.build();"
        "print('mujoco' in sys.modules); sys.exit('mujoco' in sys.modules)"
    )
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stdout + proc.stderr
