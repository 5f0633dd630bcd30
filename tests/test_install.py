"""The package as a user installs it: a wheel built from the sources, in a fresh
virtualenv, used from a folder that is not the clone."""

from __future__ import annotations

import os
import pathlib
import shutil
import subprocess
import sys

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]


@pytest.mark.slow
def test_the_wheel_installs_into_a_fresh_virtualenv_and_runs_from_another_folder(tmp_path):
    source = tmp_path / "source"  # a copy: building a wheel writes into its source tree
    shutil.copytree(
        ROOT,
        source,
        ignore=shutil.ignore_patterns(".venv", ".git", "out", "__pycache__", "*.egg-info", "build"),
    )
    venv = tmp_path / "venv"
    subprocess.run([sys.executable, "-m", "venv", str(venv)], check=True)
    pip = subprocess.run(
        [str(venv / "bin" / "python"), "-m", "pip", "install", "--quiet", str(source)],
        capture_output=True, text=True, timeout=1800,
    )  # fmt: skip
    assert pip.returncode == 0, pip.stderr[-4000:]
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "VIRTUAL_ENV")}
    env["ANYTIME_MCTS_CACHE_DIR"] = str(tmp_path / "cache")  # a machine that never compiled
    env["PATH"] = f"{venv / 'bin'}{os.pathsep}{env['PATH']}"
    where = subprocess.run(
        ["python", "-c", "import anytime_mcts, plants, clocks; "
         "print(anytime_mcts.__file__, plants.__file__, clocks.__file__)"],
        cwd=elsewhere, env=env, capture_output=True, text=True, check=True,
    ).stdout.split()  # fmt: skip
    assert all(path.startswith(str(venv)) for path in where), where
    argv = ["anytime-mcts", "run", "--plant", "Pendulum-v1", "--clock", "sim", "--episodes", "1",
            "--max-steps", "20"]  # fmt: skip
    first = subprocess.run(argv, cwd=elsewhere, env=env, capture_output=True, text=True,
                           timeout=600)  # fmt: skip
    assert first.returncode == 0, first.stderr
    assert (
        "anytime-mcts: compiling the search for Pendulum-v1, once per machine ..." in first.stderr
    )
    assert "steps=20" in first.stdout
    second = subprocess.run(argv, cwd=elsewhere, env=env, capture_output=True, text=True,
                            timeout=600)  # fmt: skip
    assert second.returncode == 0, second.stderr
    assert "compiling" not in second.stderr  # loaded from the cache the first call wrote
    assert second.stdout == first.stdout
