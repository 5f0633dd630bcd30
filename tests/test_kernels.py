"""A compiled model's kernels are compiled once per machine: the next process loads them
from the disk cache (numba's, beside the model's copy of ``_stepped``), and a changed
source is compiled anew, never loaded stale."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import numba
import pytest

from anytime_mcts import ConfigError, PSPlanner, SSPPlanner, _kernels
from plants.classic import pendulum_model

# One process: plan a few simulations, print what numba did for the model's kernels.
_PLAN = """
import json, sys
sys.path.insert(0, {folder!r})
import numpy as np
from anytime_mcts import {planner}, {planner_config}, _kernels
{setup}
planner = {planner}(model, {planner_config}({config}), seed=0)
planner.reset(np.array({state!r}))
planner.improve(64)
copy = _kernels.specialise(model.step_kernel)
kernel = copy.{kernel}
print(json.dumps({{
    "file": copy.__file__,
    "hits": sum(kernel.stats.cache_hits.values()),
    "misses": sum(kernel.stats.cache_misses.values()),
    "action": float(np.ravel(planner.decide().action)[0]),
}}))
"""


def _plan(cache: Path, folder: Path, planner: str, setup: str, kernel: str, state: list[float],
          config: str = "") -> tuple[dict, str]:  # fmt: skip
    code = _PLAN.format(folder=str(folder), planner=planner, setup=setup, kernel=kernel,
                        state=state, config=config,
                        planner_config=planner.replace("Planner", "Config"))  # fmt: skip
    env = {**os.environ, "ANYTIME_MCTS_CACHE_DIR": str(cache)}
    # Show the compile lines as the command line does.
    code = "from anytime_mcts.runtime import show_compiles; show_compiles()\n" + code
    out = subprocess.run(
        [sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=300
    )
    assert out.returncode == 0, out.stderr
    return json.loads(out.stdout.strip().splitlines()[-1]), out.stderr


@pytest.mark.slow
def test_the_second_process_on_pendulum_loads_the_search_instead_of_compiling(tmp_path):
    cache = tmp_path / "cache"
    setup = "from plants.classic import pendulum_model\nmodel = pendulum_model()"
    first, said = _plan(cache, tmp_path, "SSPPlanner", setup, "simulate", [3.0, 0.0], "depth=50")
    assert first["misses"] == 1 and first["hits"] == 0  # a new cache: compiled once
    assert "anytime-mcts: compiling the search for Pendulum-v1, once per machine ..." in said
    assert "anytime-mcts: compiled the search for Pendulum-v1: " in said
    second, said = _plan(cache, tmp_path, "SSPPlanner", setup, "simulate", [3.0, 0.0], "depth=50")
    assert second["hits"] == 1 and second["misses"] == 0
    assert second["file"] == first["file"]
    assert "compil" not in said  # nothing to announce
    assert second["action"] == first["action"]  # the same search


_USER_MODEL = """
import numba
import numpy as np
from anytime_mcts import Box

GAIN = {gain}

@numba.njit
def _gain(a):
    return GAIN * a

@numba.njit
def user_step(state, action, out):
    out[0] = state[0] + _gain(action)
    return -abs(out[0] - 1.0), False

class UserModel:
    action_space = Box(-1.0, 1.0)
    state_dim = 1
    step_kernel = staticmethod(user_step)

    def step(self, state, action):
        out = np.empty(1)
        r, done = user_step(np.asarray(state, np.float64), float(action), out)
        return out, float(r), bool(done)
"""


@pytest.mark.slow
def test_a_users_own_step_kernel_is_cached_and_a_changed_source_is_compiled_anew(tmp_path):
    # Predictive Sampling's rollouts: the same mechanism as the search, a smaller kernel.
    cache = tmp_path / "cache"
    source = tmp_path / "user_model.py"
    source.write_text(textwrap.dedent(_USER_MODEL.format(gain=1.0)))
    setup = "from user_model import UserModel\nmodel = UserModel()"
    args = (cache, tmp_path, "PSPlanner", setup, "run_actions", [0.0])
    first, said = _plan(*args, config="depth=4")
    assert first["misses"] == 1 and first["hits"] == 0
    assert "compiling the rollouts for UserModel, once per machine" in said
    second, _ = _plan(*args, config="depth=4")
    assert second["hits"] == 1 and second["misses"] == 0
    # Another gain in the model's file: another copy, compiled (a stale load would plan
    # on the old gain).
    source.write_text(textwrap.dedent(_USER_MODEL.format(gain=0.5)))
    third, _ = _plan(*args, config="depth=4")
    assert third["misses"] == 1 and third["hits"] == 0
    assert third["file"] != first["file"]


def test_a_copy_names_everything_its_code_depends_on(tmp_path, monkeypatch):
    monkeypatch.setenv("ANYTIME_MCTS_CACHE_DIR", str(tmp_path))

    def make(k: float):
        @numba.njit
        def step(state, action, out):
            out[0] = state[0] + k * action
            return 0.0, False

        return step

    one, other, same = make(1.0), make(2.0), make(1.0)
    # The same code closing over another value is another copy; over the same value, the same.
    assert _kernels._copy_for(one) != _kernels._copy_for(other)
    assert _kernels._copy_for(one) == _kernels._copy_for(same)
    assert _kernels.specialise(one) is _kernels.specialise(one)  # loaded once per process


def test_the_template_is_not_a_module_to_import():
    with pytest.raises(ConfigError, match=r"^anytime_mcts\._stepped is the template"):
        import anytime_mcts._stepped  # noqa: F401


def test_a_jitted_step_set_on_a_class_is_a_method_and_the_error_says_so(peak_model):
    class Bound:  # without staticmethod: the dispatcher binds as a method
        action_space = peak_model.action_space
        state_dim = 1
        step_kernel = type(peak_model).step_kernel
        step = peak_model.step

    with pytest.raises(ConfigError, match=r"binds as a method; use staticmethod\(\)$"):
        SSPPlanner(Bound(), seed=0)


def test_a_step_kernel_that_is_not_compiled_is_one_line():
    class Loose:
        action_space = pendulum_model().action_space
        state_dim = 2

        @staticmethod
        def step_kernel(state, action, out):  # not @numba.njit
            return 0.0, False

        def step(self, state, action):
            return state, 0.0, False

    with pytest.raises(ConfigError, match=r"^a step_kernel must be an @numba\.njit function"):
        SSPPlanner(Loose(), seed=0)
    with pytest.raises(ConfigError, match=r"^a step_kernel must be an @numba\.njit function"):
        PSPlanner(Loose(), seed=0)


def test_an_unwritable_cache_falls_back_to_a_folder_of_the_process(tmp_path, monkeypatch):
    blocked = tmp_path / "file"
    blocked.write_text("")  # a file where the folder should be: mkdir fails
    monkeypatch.setenv("ANYTIME_MCTS_CACHE_DIR", str(blocked))
    folder = _kernels.cache_dir()
    assert folder.is_dir() and not str(folder).startswith(str(blocked))
