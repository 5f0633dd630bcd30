"""scripts/demo's runs: the terminal view without a terminal, and the MuJoCo GIF."""

from __future__ import annotations

import json
import re
import subprocess
import sys

import pytest
from contracts import deadlines_met

import plants


@pytest.mark.slow
def test_the_demo_runs_without_a_terminal(tmp_path):
    proc = subprocess.run(
        [sys.executable, "-m", "anytime_mcts.app.cli", "demo", "--out", str(tmp_path)],
        capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    assert "return -" in proc.stdout.splitlines()[-1]
    from PIL import Image

    with Image.open(tmp_path / "pendulum.gif") as gif:
        assert gif.n_frames > 10
    lines = (tmp_path / "telemetry.jsonl").read_text().splitlines()
    assert sum('"lateness_ms"' in line for line in lines) == 200  # rows
    summary = json.loads(lines[-1])["summary"]
    assert deadlines_met(summary, plants.make("Pendulum-v1").control_period), summary
    # The documented push lands after step 120. The runtime cuts the edge in force at once,
    # or, when that edge ends with the push anyway, decides from the pushed state.
    assert "step 121  push at step 121: +4 rad/s" in proc.stdout
    cut = re.search(r"edge cut, re-decided at step 12[2-4]", proc.stdout)
    redecided = re.search(r"re-decided from the pushed state at step 12[2-4]", proc.stdout)
    assert cut or redecided, proc.stdout
    assert summary["corrections"] >= 1 and (summary["preemptions"] >= 1 or not cut)


@pytest.mark.slow
def test_the_mujoco_demo_plans_in_real_time_and_renders_a_gif(tmp_path):
    proc = subprocess.run(
        [sys.executable, "-m", "anytime_mcts.app.cli", "demo", "--plant", "InvertedPendulum-v5",
         "--max-steps", "60", "--out", str(tmp_path)],
        capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.splitlines()[-1] == "return 60.00 over 60 steps"  # +1 a step, upright
    from PIL import Image

    with Image.open(tmp_path / "InvertedPendulum-v5.gif") as gif:  # Mesa's EGL renders here
        assert gif.n_frames == 60 and gif.size == (240, 180)
    summary = json.loads((tmp_path / "telemetry.jsonl").read_text().splitlines()[-1])["summary"]
    assert deadlines_met(summary, plants.make("InvertedPendulum-v5").control_period), summary
    bad = subprocess.run(
        [sys.executable, "-m", "anytime_mcts.app.cli", "demo", "--plant", "CartPole-v1"],
        capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert bad.returncode == 2 and bad.stderr.strip() == (
        "anytime-mcts: error: demo --plant is 'CartPole-v1'; allowed: Pendulum-v1 or a MuJoCo id "
        "(InvertedPendulum-v5, InvertedDoublePendulum-v5, Reacher-v5, HalfCheetah-v5, ...)"
    )
