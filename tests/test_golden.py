"""Golden searches: root edges after a fixed number of simulations from a fixed seed, as
written by ``python tests/test_golden.py --write``. A change that alters what the search
does fails here; rewrite the file only for a change that is meant to (and say so)."""

from __future__ import annotations

import json
import pathlib
import sys
from typing import Any

import numpy as np
import pytest
from conftest import BanditModel, DeadZoneModel, PeakModel

import plants
from anytime_mcts import ActionNoise, SSPPlanner, preset

GOLDEN = pathlib.Path(__file__).parent / "golden" / "searches.json"

CASES: dict[str, Any] = {
    "ssp_peak": (PeakModel, {"depth": 5, "tau_max": 3}, np.zeros(1), 500),
    "ssp_pendulum_down": (plants.pendulum_model, {"depth": 50}, np.array([np.pi, 0.0]), 1000),
    "pw_hoot_pendulum": (
        plants.pendulum_model, {"depth": 30, "tau_max": 1, "tau_min": 1}, np.array([1.0, 0.0]),
        500,
    ),
    "uct_bandit": (lambda: BanditModel([0.8, 0.1, 0.85]), "uct", 0, 200),
    "ssp_stochastic": (
        lambda: ActionNoise(DeadZoneModel(), 0.5), {"depth": 3, "tau_max": 3, "gamma": 1.0},
        np.zeros(1), 1000,
    ),
}  # fmt: skip


def search(name: str) -> list[dict[str, Any]]:
    make, config, state, sims = CASES[name]
    cfg = preset(config, depth=1) if isinstance(config, str) else preset("ssp", **config)
    planner = SSPPlanner(make(), cfg, seed=7)
    planner.reset(state)
    planner.improve(sims)
    return [
        {"action": e.action, "tau": e.tau, "visits": e.visits, "value": e.value}
        for e in planner.root_edges()
    ]


@pytest.mark.parametrize("name", sorted(CASES))
def test_search_matches_its_golden_file(name):
    expected = json.loads(GOLDEN.read_text())[name]
    got = search(name)
    assert [(e["action"], e["tau"], e["visits"]) for e in got] == [
        (e["action"], e["tau"], e["visits"]) for e in expected
    ]
    np.testing.assert_allclose([e["value"] for e in got], [e["value"] for e in expected], 1e-9)


if __name__ == "__main__" and sys.argv[1:] == ["--write"]:
    GOLDEN.write_text(json.dumps({n: search(n) for n in sorted(CASES)}, indent=1) + "\n")
