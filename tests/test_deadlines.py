"""The real clock's deadlines: the learned margin, offers, where the time of a decision went."""

from __future__ import annotations

import json
import math
from typing import Any

import numpy as np
import pytest
from contracts import deadlines_met

import plants
from anytime_mcts.app.compose import planner_config
from anytime_mcts.runtime import (
    PlannerSpec,
    Runtime,
    RuntimeConfig,
    planner_spec,
)
from anytime_mcts.runtime._deadlines import OFFER_AFTER


def _stalling_run(
    tmp_path, every: int, stall: float, episodes: int, margin=None, publish="anytime",
    params=None, **planner,
):  # fmt: skip
    """Real-clock Pendulum episodes (60 steps) of a planner that stops for ``stall``
    seconds in every ``every``-th slice (``planner``: more of ``faulty.stalling``'s
    arguments, or SSPConfig fields), on a plant with ``params`` (the model's, unfitted,
    when given): the episodes and the telemetry's lines."""
    plant = plants.make("Pendulum-v1", **({} if params is None else {"params": params}))
    cfg = planner_config(plant, "ssp")
    fields = {k: getattr(cfg, k) for k in cfg.__dataclass_fields__}
    kwargs = {**fields, "every": every, "stall": stall, **planner}
    spec = PlannerSpec("faulty:stalling", kwargs)
    path = tmp_path / "telemetry.jsonl"
    with open(path, "w") as stream:
        rcfg = RuntimeConfig(
            clock="real", max_steps=60, standby=False, margin=margin, publish=publish,
            adapt="auto" if params is None else "off",
        )  # fmt: skip
        with Runtime(plant, spec, rcfg, stream) as rt:
            result = rt.run(episodes, seed=0)
    return result, path.read_text().splitlines()


@pytest.mark.slow
def test_the_margin_is_learned_from_the_workers_stalls_and_no_decision_is_missed(tmp_path):
    """A worker that stops for 8 ms every few slices (as one that another process keeps
    from its core): a fixed margin of 10% of the period (5 ms at 20 Hz) is shorter than the
    stall; the learned one grows past it, within half a period, and decisions are in time
    (the margin is set for two late in a thousand; one in the 24 here is let pass, for a
    stall that another process on the machine lengthens past what was learned)."""
    (first, ep), lines = _stalling_run(tmp_path, 6, 0.008, episodes=2)
    # A fixed margin of 5 ms missed 2 and 1 here (RuntimeConfig(margin=0.005), one run).
    assert first.steps == ep.steps == 60 and first.misses + ep.misses <= 1, (first, ep)
    assert ep.margin_ms is not None and 1.25 * 8.0 <= ep.margin_ms <= 25.0, ep
    rows = [json.loads(line) for line in lines if '"lateness_ms"' in line]
    # Rows show the margin of the decision in force; an episode the largest it heard (its
    # last decision, meant for after its end, is in force at no row).
    assert 1.25 * 8.0 <= max(r["margin_ms"] for r in rows) <= max(first.margin_ms, ep.margin_ms)
    assert rows[0]["margin_ms"] == pytest.approx(5.0)  # the first decision: 10% of a period
    assert rows[-1]["episode"] == 2


@pytest.mark.slow
def test_telemetry_says_where_the_time_of_each_decision_and_miss_went(tmp_path):
    # A worker that stops for 30 ms (more than half a 50 ms period) every 20 slices, with a
    # fixed margin of 1 ms and no offers: it misses, and the telemetry shows why (a
    # decision meant for the missed step, taken a tick later).
    (ep,), lines = _stalling_run(tmp_path, 20, 0.03, episodes=1, margin=0.001, publish="final")
    events = [json.loads(x) for x in lines if '"event"' in x]
    decisions = [e for e in events if e["event"] == "decision"]
    misses = [e for e in events if e["event"] == "miss"]
    assert len(decisions) == ep.decisions - 1  # the first is waited for, before tick 0
    assert len(misses) == ep.misses >= 1
    assert all(d["read_ms"] >= 0 and d["woke_late_ms"] >= 0 for d in decisions)
    # Publication to read is the deadline to the read: the wake-up's lateness and more.
    assert all(d["late_ms"] + d["read_ms"] >= d["woke_late_ms"] for d in decisions)
    # The decisions meant for a missed step, taken a tick or more later: the worker's
    # (published after the deadline) or the channel's (stamped before it, seen after).
    taken_late = {d["meant_for"] for d in decisions if d["meant_for"] < d["step"]}
    assert any(m["step"] in taken_late for m in misses)
    assert all(m["margin_ms"] == pytest.approx(1.0) for m in misses)  # the margin in force


@pytest.mark.slow
def test_an_offer_stands_in_for_a_decision_that_comes_late(tmp_path):
    """Anytime publication: holds of 1-2 steps, and a worker that stops for 20 ms in the
    last slice before a deadline when it is shorter than 1.5 ms (three deadlines in four),
    with a fixed margin of 1 ms. Publishing only the decision, those decisions are late;
    with offers, the plant takes the best decision so far there, and misses nothing (one
    is let pass, for a busy machine)."""
    stalls = {
        "every": 1, "stall": 0.02, "near": 0.0015, "episodes": 1, "margin": 0.001,
        "tau_max": 2,
    }  # fmt: skip
    (final,), _ = _stalling_run(tmp_path, publish="final", **stalls)
    (anytime,), lines = _stalling_run(tmp_path, publish="anytime", **stalls)
    assert final.offers == 0 and final.misses >= 8, final
    assert anytime.misses <= 1 and anytime.offers >= 8, anytime
    events = [json.loads(x) for x in lines if '"event": "decision"' in x]
    taken = [e for e in events if e["offer"]]
    assert len(taken) == anytime.offers
    # An offer is published before its deadline (the decision it stands in for, after).
    assert all(e["meant_for"] == e["step"] and e["late_ms"] < 0 for e in taken), taken


@pytest.mark.slow
def test_offers_come_on_a_plant_that_corrects_every_step_of_an_expensive_model(tmp_path):
    """A plant 30% heavier than the model, so that every observation corrects (re-roots)
    the tree, and a model so expensive that a worker runs one simulation in 8 ms: fewer
    than the offers' minimum between two corrections, more over a three-step hold. The
    search a correction re-roots keeps its plan and still counts toward an offer: the
    worker offers in every hold, and a stall of 30 ms before each deadline (the decision
    late) costs no miss. (Counted from each correction, no offer came, as on Reacher with
    a heavier arm, and each such stall was a miss.)"""
    (ep,), lines = _stalling_run(
        tmp_path, 1, 0.03, episodes=1, margin=0.001, params={"m": 1.3}, near=0.0015,
        pace=0.008, tau_min=3, tau_max=3,
    )  # fmt: skip
    # Counted from each correction: 1 decision, 57 misses, no offer (one run).
    assert ep.offers >= 10 and ep.misses <= 1, ep  # one let pass, for a busy machine
    assert ep.steps == 60 and ep.corrections >= 50, ep  # a correction at (nearly) every step
    rows = [json.loads(x) for x in lines if '"lateness_ms"' in x]
    assert np.median([r["sims"] for r in rows]) < OFFER_AFTER, [r["sims"] for r in rows]


def test_the_learned_margin_grows_with_the_stalls_and_shrinks_back_when_they_stop():
    from anytime_mcts.runtime._deadlines import Budget, learned_margin

    class Clock:
        t = 0.0

        def now(self):
            return self.t

    clock = Clock()
    budget = Budget(clock)

    def checks(n, gap, stall_every=0, stall=0.0):
        for i in range(n):
            clock.t += stall if stall_every and i % stall_every == 0 else gap
            budget.exhausted(0)

    least, most = 0.005, 0.025
    checks(Budget.GAPS, 0.0005)  # a quiet machine: chunks of half a millisecond
    assert learned_margin(budget.gaps, least, most) == least
    checks(Budget.GAPS, 0.0005, stall_every=50, stall=0.012)  # 12 ms stalls, 1 in 50
    grown = learned_margin(budget.gaps, least, most)
    assert 0.012 < grown <= most
    checks(Budget.GAPS // 2, 0.0005)  # half the kept gaps quiet again: still stalls
    assert least < learned_margin(budget.gaps, least, most) <= grown
    checks(Budget.GAPS // 2, 0.0005)  # all of them: back to the least
    assert learned_margin(budget.gaps, least, most) == least


def test_the_learned_margin_makes_at_most_the_share_of_decisions_late_that_it_is_given():
    from anytime_mcts.runtime._deadlines import learned_margin

    quiet = np.full(2000, 0.0005)  # chunks of half a millisecond
    assert learned_margin(quiet, 0.002, 0.01) == 0.002  # the least
    busy = quiet.copy()
    busy[::100] = 0.005  # one scheduler slice in a hundred checks: 9% of the time
    # 20 stalls of 5 ms in 1.09 s: late past m with chance 20 (5 ms - m) / 1.09 s = 1%.
    m = 0.005 - 0.01 * 1.09 / 20
    assert learned_margin(busy, 0.002, 0.01, share=0.01) == pytest.approx(1.25 * m)
    late = np.maximum(busy - m, 0.0).sum() / busy.sum()
    assert late == pytest.approx(0.01)
    two_in_1000 = 0.005 - 0.002 * 1.09 / 20  # the default share
    assert learned_margin(busy, 0.002, 0.01) == pytest.approx(1.25 * two_in_1000)
    assert learned_margin(busy, 0.002, 0.004) == 0.004  # the most
    assert learned_margin(busy, 0.002, 0.002) == 0.002  # fixed
    # A stall longer than twice the most a margin may be (the host's 100 ms) is left out:
    # the margin stays where the other stalls put it, not at the most.
    host = busy.copy()
    host[50] = 0.1
    assert learned_margin(host, 0.002, 0.01) == pytest.approx(
        1.25 * (0.005 - 0.002 * host.sum() / 20)
    )
    assert learned_margin(quiet + (np.arange(2000) == 7) * 0.1, 0.002, 0.01) == 0.002
    assert learned_margin(np.full(3, 0.1), 0.002, 0.01) == 0.002  # only such stalls
    assert learned_margin(host, 0.002, 0.06) > 0.05  # a most that covers most of it
    assert learned_margin(np.zeros(0), 0.002, 0.01) == 0.002  # nothing measured yet
    assert learned_margin(np.zeros(5), 0.002, 0.01) == 0.002  # no time measured


@pytest.mark.slow
def test_real_clock_on_an_emulator_starts_no_simulation_it_cannot_finish():
    # A 300-frame simulation takes a good part of Pong's 83 ms period: the worker must stop
    # starting simulations one simulation's time before each deadline.
    plant = plants.make("ALE/Pong-v5", sticky=0.0)
    cfg = planner_config(plant, "ssp")
    assert cfg.depth == 60
    rcfg = RuntimeConfig(clock="real", max_steps=40, standby=False)
    with Runtime(plant, planner_spec(cfg), rcfg) as rt:
        (ep,) = rt.run(1, seed=0)
    assert ep.steps == 40 and ep.corrections == 0
    # A simulation started too late shows as a miss after a stall of at most one
    # simulation, well under a period.
    assert deadlines_met(ep, rt.controller.period), ep


class _SteppingClock:
    """Plant time that moves ``tick`` seconds at every read: a slice of search ends and a
    deadline comes after so many reads, whatever the machine's speed."""

    def __init__(self, tick: float = 2e-4) -> None:
        self.t, self.tick = 0.0, tick

    def now(self) -> float:
        self.t += self.tick
        return self.t

    def expired(self, deadline: float) -> bool:
        return self.now() >= deadline


def test_the_real_clock_episode_on_a_scripted_plant_decides_offers_corrects_and_cuts():
    """RealEpisode's steps against a scripted sequence of observations and deadlines, in
    this process: the first decision at its deadline and nothing more until the plant has
    begun; the decision started on time; an offer for the next deadline; a correction
    that keeps the target; a drift that cuts the edge; the end of the episode."""
    import threading

    from anytime_mcts.runtime._channel import (
        CMD_RESET,
        REPLY_DECISION,
        REPLY_OFFER,
        Channel,
        Control,
        Observation,
    )
    from anytime_mcts.runtime._deadlines import Budget, RealEpisode
    from anytime_mcts.runtime._edges import drift_of
    from anytime_mcts.runtime._worker import Worker, WorkerConfig

    plant = plants.make("Pendulum-v1")
    model = plant.model_spec.build()
    period, margin = plant.control_period, 0.005
    spec = planner_spec(planner_config(plant, "ssp").replace(depth=10, tau_min=4, tau_max=4))
    channel = Channel.create(64)
    w = None
    try:
        cfg = WorkerConfig(
            channel=channel.name, state_cap=64, model=plant.model_spec, planner=spec,
            worker_id=1, scale=1.0, origin=0.0, period=period, margin=margin, tolerance=0.0,
            drift=drift_of(plant, plant.preempt),
        )  # fmt: skip
        w = Worker(cfg, threading.Semaphore(0), threading.Semaphore(0))
        w.clock = _SteppingClock()  # type: ignore[assignment]
        w.budget = Budget(w.clock)  # type: ignore[arg-type]
        ctl = Control(
            episode=1, seed=0, command=CMD_RESET, worker=1, real_clock=True, sims_per_step=1,
            step=0,
        )  # fmt: skip
        channel.send_control(ctl)
        w.control_seq = channel.control.seq

        def observe(step: int, state: Any, edge: Any, done: bool = False) -> None:
            channel.send_observation(
                Observation(
                    episode=1, step=step, applied_action=edge.action if step else math.nan,
                    done=done, edge_id=edge.decision_id if step else 0,
                    edge_end=edge.tau if step else 0, time=period * (step + 1), state=state,
                )
            )  # fmt: skip

        def next_reply(ep: RealEpisode, rounds: int = 100_000) -> Any:
            seq = channel.reply.seq
            for _ in range(rounds):
                assert ep.round()
                if channel.reply.seq != seq:
                    return channel.read_reply()[1]
            return None

        s0 = plant.reset(0)
        observe(0, s0, None)
        ep = RealEpisode(w, ctl)
        assert ep.target == 0 and not ep.offering  # the plant waits for the first decision
        first = next_reply(ep)
        assert (first.kind, first.for_step, first.start_step) == (REPLY_DECISION, 0, 0)
        assert w.clock.t >= period - margin  # published at its deadline less the margin
        assert ep.pending is not None and ep.pending.id == first.decision_id and ep.target == 4
        assert next_reply(ep, rounds=50) is None and ep.held  # nothing until the plant began
        channel.send_begun(1, period)

        s1 = model.step(s0, first.action)[0]
        observe(1, s1, first)  # the plant started the decision on time, as predicted
        offer = next_reply(ep)
        assert ep.pending is None and w.corrections == 0
        assert (offer.kind, offer.start_step) == (REPLY_OFFER, 4)  # the next deadline's

        s2 = model.step(s1, first.action)[0]
        observe(2, s2 + np.array([1e-4, 0.0]), first)  # a correction, within the drift rule
        assert ep.round() and w.corrections == 1 and w.preemptions == 0 and ep.target == 4

        observe(3, s2 + np.array([0.5, 0.0]), first)  # past the threshold, before the end
        assert ep.round() and w.preemptions == 1 and ep.target == 3  # cut: decide at tick 3
        cut = next_reply(ep)
        assert cut.start_step == 3 and cut.kind in (REPLY_DECISION, REPLY_OFFER)

        observe(4, s2, first, done=True)
        assert not ep.round()  # the episode is done
    finally:
        if w is not None:
            w.channel.close()
        channel.close()
