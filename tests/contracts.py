"""Rules every plant and every planning model obey, stated once (dm_env style mixins),
and the helpers the test files share (the command in a process of its own, the shared
memory in /dev/shm, the deadline rule).

A plant's test subclasses both and sets ``env_id`` and ``options``; the rules run against
the real environment and the real model.
"""

from __future__ import annotations

import json
import multiprocessing
import pathlib
import pickle
import subprocess
import sys
from typing import Any, ClassVar

import numpy as np
import pytest

import plants
from anytime_mcts import Box, Discrete, ModelError
from anytime_mcts.runtime._channel import REPLY_DECISION, Observation, Reply
from anytime_mcts.runtime._runtime_config import MARGIN_MOST


def _same(a: Any, b: Any) -> bool:
    if isinstance(a, np.ndarray):
        return a.tobytes() == np.asarray(b).tobytes()
    return bool(a == b)


def _build_and_describe(spec_bytes: bytes) -> str:
    spec = pickle.loads(spec_bytes)
    return repr(spec.build().action_space)


def cli(*args: str, **kw: Any) -> subprocess.Popen[str]:
    """The ``anytime-mcts`` command with ``args`` in a process of its own, its output piped."""
    return subprocess.Popen(
        [sys.executable, "-m", "anytime_mcts.app.cli", *args],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, **kw,
    )  # fmt: skip


def cli_returns(*args: str) -> list[float]:
    """``anytime-mcts run *args --json`` to its end: the episodes' returns."""
    proc = cli("run", *args, "--json")
    out, err = proc.communicate(timeout=600)
    assert proc.returncode == 0, err
    return [e["return"] for e in json.loads(out)["episodes"]]


_REPLY = {
    "episode": 1, "worker": 1, "for_step": 0, "kind": REPLY_DECISION, "decision_id": 1,
    "start_step": 0, "tau": 1, "action": 0.0, "sims": 0, "time": 0.0, "corrections": 0,
    "preemptions": 0, "stall_ms": 0.0,
}  # fmt: skip
_OBSERVATION = {
    "episode": 1, "step": 0, "applied_action": 0.0, "done": False, "edge_id": 0,
    "edge_end": 0, "time": 0.0,
}  # fmt: skip


def reply(**fields: Any) -> Reply:
    """A worker's reply as a test writes one: ``fields`` by name, the rest a decision of
    episode 1 by worker 1 with zeros."""
    return Reply(**{**_REPLY, **fields})


def observation(**fields: Any) -> Observation:
    """A plant's observation as a test writes one: ``fields`` by name (``state`` at
    least), the rest step 0 of episode 1 with zeros."""
    return Observation(**{**_OBSERVATION, **fields})


def shm_names() -> set[str]:
    """The shared-memory segments and semaphores of Python's multiprocessing in /dev/shm."""
    return {
        p.name for p in pathlib.Path("/dev/shm").iterdir() if p.name.startswith(("psm_", "sem.mp-"))
    }


def deadlines_met(episode: Any, period_s: float) -> bool:
    """A real-clock episode (an ``Episode`` or a summary dict) met every deadline, or
    missed only in an episode whose worker stalled for longer than half a period: the most
    margin the runtime learns (``MARGIN_MOST``), so a deadline that falls in such
    a stall is late whatever the margin. A worker's own search never stalls that long: such
    a stall is the host taking the vCPU away (``host_steal_ms`` in bench runtime), which no
    rule of the runtime can cover. Seen beside a nice-19 burner: 152 ms against Pong's
    83 ms period, 104 ms against Reacher's 20 ms; in CI, 14.1 ms against Reacher's 20 ms
    with the margin at its 10 ms cap (one miss in 50 steps)."""
    fields = episode if isinstance(episode, dict) else {
        "misses": episode.misses, "worst_stall_ms": episode.worst_stall_ms
    }  # fmt: skip
    most = 1e3 * MARGIN_MOST * period_s
    return fields["misses"] == 0 or (fields.get("worst_stall_ms") or 0.0) > most


def _random_actions(space: Box | Discrete, n: int, seed: int) -> list[Any]:
    rng = np.random.default_rng(seed)
    if isinstance(space, Box) and space.dim > 1:  # vector actions: float64 rows
        return list(rng.uniform(space.lows, space.highs, (n, space.dim)).astype(np.float32) * 1.0)
    if isinstance(space, Box):
        return [float(np.float32(rng.uniform(space.low, space.high))) for _ in range(n)]
    return [int(a) for a in rng.integers(space.n, size=n)]


class PlantContract:
    env_id: ClassVar[str]
    options: ClassVar[dict[str, Any]] = {}
    distinct_starts: ClassVar[bool] = True  # different seeds give different start states
    episode_steps: ClassVar[int] = 400  # enough base steps to end an episode (with options)

    @pytest.fixture
    def plant(self):
        p = plants.make(self.env_id, **self.options)
        yield p
        p.close()

    def test_same_seed_same_start(self, plant):
        a = plant.reset(11)
        b = plant.reset(11)
        assert _same(a, b)
        if self.distinct_starts:
            assert not _same(a, plant.reset(12))

    def test_state_is_a_snapshot(self, plant):
        before = plant.reset(0)
        copy = pickle.loads(pickle.dumps(before))
        plant.step(_random_actions(plant.action_space, 1, 0)[0])
        assert _same(before, copy)

    def test_actions_outside_the_space_are_rejected(self, plant):
        plant.reset(0)
        space = plant.action_space
        if isinstance(space, Box) and space.dim > 1:
            inside = space.middle()
            bad = [float("nan"), inside[:-1], np.append(inside, 0.0), [np.nan] * space.dim]
            bad += [np.where(np.arange(space.dim) == 0, space.highs + 1.0, inside)]
            bad += [np.where(np.arange(space.dim) == space.dim - 1, space.lows - 1.0, inside)]
        elif isinstance(space, Box):
            bad = [float("nan"), space.high + 1.0, space.low - 1.0]
        else:
            bad = [float("nan"), space.n, -1, 0.5]
        for action in bad:
            with pytest.raises(
                ModelError, match=r"outside the box|not one of the integers|numbers in the box"
            ):
                plant.step(action)

    def test_step_after_the_end_is_an_error(self, plant):
        plant.reset(0)
        for a in _random_actions(plant.action_space, self.episode_steps, 1):
            result = plant.step(a)
            if result.terminated or result.truncated:
                break
        else:
            pytest.fail(f"{self.env_id} did not end within {self.episode_steps} steps")
        with pytest.raises(ModelError, match="step after the episode ended"):
            plant.step(a)

    def test_timing_and_tau_defaults(self, plant):
        assert plant.control_period > 0.0
        lo, hi = plant.tau_range
        assert 1 <= lo <= hi

    def test_model_builds_in_a_fresh_process_from_plain_data(self, plant):
        ctx = multiprocessing.get_context("spawn")
        with ctx.Pool(1) as pool:
            described = pool.apply(_build_and_describe, (pickle.dumps(plant.model_spec),))
        assert described == repr(plant.action_space)


class ModelContract:
    env_id: ClassVar[str]
    options: ClassVar[dict[str, Any]] = {}
    steps: ClassVar[int] = 300

    @pytest.fixture
    def plant_and_model(self):
        p = plants.make(self.env_id, **self.options)
        yield p, p.model_spec.build()
        p.close()

    def bad_states(self) -> list[Any]:
        return [np.zeros(17), np.array([np.nan] * 2), "not a state"]

    def test_model_reproduces_the_deterministic_plant(self, plant_and_model):
        plant, model = plant_and_model
        assert plant.exact
        state = plant.reset(5)
        for i, a in enumerate(_random_actions(plant.action_space, self.steps, 2)):
            predicted, reward, done = model.step(state, a)
            result = plant.step(a)
            state = plant.state()
            assert _same(predicted, state), f"state differs after step {i}"
            assert reward == result.reward, (i, reward, result.reward)
            assert done == result.terminated
            if result.terminated or result.truncated:
                state = plant.reset(6 + i)

    def test_step_leaves_its_input_alone(self, plant_and_model):
        plant, model = plant_and_model
        state = plant.reset(0)
        copy = pickle.loads(pickle.dumps(state))
        model.step(state, _random_actions(plant.action_space, 1, 3)[0])
        assert _same(state, copy)

    def test_bad_states_are_rejected(self, plant_and_model):
        plant, model = plant_and_model
        action = _random_actions(plant.action_space, 1, 4)[0]
        for bad in self.bad_states():
            with pytest.raises(ModelError):
                model.step(bad, action)


class PlannerContract:
    """Rules every anytime planner of the project obeys (the AnytimePlanner calls).

    A planner's test subclasses this and defines ``make(model, seed)``. The model is
    ``PeakModel`` (conftest): reward -(a - 0.3)**2 every step, so a = 0.3 is best.
    """

    def make(self, model: Any, seed: int) -> Any:
        raise NotImplementedError

    def _planner(self, seed: int = 0) -> Any:
        from conftest import PeakModel

        return self.make(PeakModel(), seed)

    def test_calls_before_reset_are_errors(self):
        from anytime_mcts import PlannerStateError

        planner = self._planner()
        with pytest.raises(PlannerStateError, match="reset"):
            planner.improve(10)

    def test_simulation_counts_are_checked_and_honoured(self):
        from anytime_mcts import ConfigError

        planner = self._planner()
        planner.reset(np.zeros(1))
        assert planner.improve(0) == 0
        assert not planner.can_decide
        assert planner.improve(7) == 7
        assert planner.can_decide
        with pytest.raises(ConfigError, match="simulations is -1"):
            planner.improve(-1)
        for bad in (2.5, float("nan"), True):  # 2.5 once looped forever (chunks of 0)
            with pytest.raises(ConfigError, match=f"simulations is {bad!r}; allowed: an int"):
                planner.improve(bad)

    def test_decision_is_in_the_space_and_near_the_peak(self):
        planner = self._planner()
        planner.reset(np.zeros(1))
        planner.improve(600)
        d = planner.decide()
        assert -1.0 <= d.action <= 1.0 and int(d.tau) >= 1
        assert abs(d.action - 0.3) < 0.15, d

    def test_same_seed_same_decisions(self):
        def run(seed: int) -> list[tuple[float, int]]:
            planner = self._planner(seed)
            planner.reset(np.zeros(1))
            out = []
            for _ in range(3):
                planner.improve(50)
                d = planner.decide()
                out.append((d.action, int(d.tau)))
                planner.advance(d)
            return out

        assert run(3) == run(3)

    def test_advance_and_correct_keep_it_planning(self):
        planner = self._planner()
        planner.reset(np.zeros(1))
        planner.improve(50)
        planner.advance(planner.decide())
        planner.correct(np.array([5.0]))
        planner.improve(50)
        assert planner.can_decide
        assert abs(planner.decide().action - 0.3) < 0.3


class ClockContract:
    """Rules every clock obeys (the ``clocks.Clock`` protocol). A clock's test subclasses
    this and defines ``make()`` and ``advance(clock, seconds)``, which lets at least
    ``seconds`` of the clock's time pass (by simulations, or by waiting)."""

    def make(self) -> Any:
        raise NotImplementedError

    def advance(self, clock: Any, seconds: float) -> None:
        raise NotImplementedError

    def test_it_is_a_clock_whose_time_never_goes_back(self):
        from clocks import Clock

        clock = self.make()
        assert isinstance(clock, Clock)
        times = []
        for _ in range(5):
            times.append(clock.now())
            self.advance(clock, 0.01)
        assert times == sorted(times) and times[-1] > times[0]

    def test_a_deadline_expires_when_now_reaches_it(self):
        clock = self.make()
        deadline = clock.now() + 0.02
        assert not clock.expired(deadline)
        self.advance(clock, 0.03)
        assert clock.now() >= deadline and clock.expired(deadline)

    @pytest.mark.asyncio
    async def test_sleep_until_returns_at_the_deadline_never_before(self):
        clock = self.make()
        deadline = clock.now() + 0.02
        lateness = await clock.sleep_until(deadline)
        assert clock.now() >= deadline and lateness >= 0.0
        assert clock.expired(deadline)
        # A deadline in the past returns at once, late by the time since.
        assert await clock.sleep_until(deadline - 1.0) >= 0.0
