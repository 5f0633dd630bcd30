"""The shared-memory channel: records cross it whole, between real processes."""

from __future__ import annotations

import math
import time
from typing import Any

import numpy as np
import pytest
from contracts import observation, reply

from anytime_mcts.runtime._channel import (
    Begun,
    Channel,
    Control,
    Observation,
    PlanNote,
    Reply,
    _Codec,
    _Slot,
)


@pytest.mark.slow
def test_seqlock_readers_never_see_a_torn_message():
    import multiprocessing

    ch = Channel.create(64)
    ctx = multiprocessing.get_context("spawn")
    stop = ctx.Event()
    writer = ctx.Process(target=_hammer, args=(ch.name, stop))
    writer.start()
    try:
        start = time.monotonic() + 60.0  # the writer's process starts first
        while ch.read_reply()[0] == 0 and time.monotonic() < start:
            time.sleep(0.001)
        seen = set()
        deadline = time.monotonic() + 1.0
        while time.monotonic() < deadline:
            _, r = ch.read_reply()
            assert r.for_step == r.start_step == r.tau == r.sims == r.stall_ms, r
            assert r.action == float(r.tau) and r.corrections == r.preemptions == r.tau
            seen.add(r.tau)
        assert len(seen) > 100  # the writer really raced the reader
    finally:
        stop.set()
        writer.join(5)
        ch.close()


def _hammer(name: str, stop) -> None:

    ch = Channel.attach(name, 64)
    i = 0
    while not stop.is_set():
        i += 1
        ch.send_reply(
            reply(
                for_step=i,
                decision_id=i,
                start_step=i,
                tau=i,
                action=float(i),
                sims=i,
                corrections=i,
                preemptions=i,
                stall_ms=float(i),
            )
        )
    ch.close()


def test_vector_actions_cross_the_channel_between_processes():
    """A channel three actions wide, in real shared memory: a worker process reads the
    observation's applied action and answers with a decision whose action is a vector."""
    import multiprocessing

    ch = Channel.create(64, action_dim=3)
    ctx = multiprocessing.get_context("spawn")
    worker = ctx.Process(target=_echo_vector, args=(ch.name,))
    worker.start()
    try:
        applied = np.array([0.25, -1.5, 3.0])
        ch.send_observation(
            observation(
                episode=7,
                step=4,
                applied_action=applied,
                edge_id=2,
                edge_end=6,
                time=0.5,
                state=np.arange(3.0),
            )
        )
        deadline = time.monotonic() + 60.0
        while ch.read_reply()[1].episode != 7 and time.monotonic() < deadline:
            time.sleep(0.001)
        r = ch.read_reply()[1]
        assert isinstance(r.action, np.ndarray) and r.action.tolist() == [0.5, -3.0, 6.0]
        assert (r.for_step, r.tau, r.sims, r.stall_ms) == (4, 2, 6, 0.5)
        ch.send_observation(
            observation(
                episode=7,
                step=5,
                applied_action=math.nan,
                done=True,
                edge_id=2,
                edge_end=6,
                time=0.6,
                state=np.zeros(3),
            )
        )
        o = ch.read_observation(7, 5)
        assert o is not None and np.isnan(o.applied_action).all() and o.applied_action.shape == (3,)
        worker.join(30)
        assert worker.exitcode == 0
    finally:
        if worker.is_alive():
            worker.kill()
        ch.close()


def _echo_vector(name: str) -> None:

    ch = Channel.attach(name, 64, action_dim=3)
    deadline = time.monotonic() + 60.0
    while (o := ch.read_observation(7, 4)) is None and time.monotonic() < deadline:
        time.sleep(0.001)
    assert o is not None
    ch.send_reply(
        reply(
            episode=7,
            for_step=o.step,
            start_step=o.step,
            tau=o.edge_id,
            action=2 * o.applied_action,
            sims=o.edge_end,
            time=o.time,
            stall_ms=o.time,
        )
    )
    ch.close()


def test_states_too_large_for_the_channel_are_refused():
    ch = Channel.create(16)
    try:
        from anytime_mcts import ModelError

        with pytest.raises(ModelError, match="a state of 24 bytes exceeds the channel's 16"):
            ch.send_observation(observation(state=np.zeros(3)))
    finally:
        ch.close()
    assert _Slot.footprint(_Codec(Begun), 0) == 64  # slots are cache-line aligned


def test_a_writer_that_died_mid_write_leaves_no_torn_message_and_no_hang():

    ch = Channel.create(64)
    try:
        ch.send_reply(reply(for_step=5, decision_id=7, start_step=5, tau=3, action=0.5, sims=10))
        ch.reply._seq[0] += np.uint64(1)  # a writer killed between its two sequence writes
        t0 = time.monotonic()
        seq, r = ch.read_reply()
        assert time.monotonic() - t0 < 1.0
        assert seq == 0 and r.episode == 0  # no message, rather than a hang or a torn one
        ch.send_reply(
            reply(worker=2, for_step=6, decision_id=8, start_step=6, tau=2, action=0.25, sims=11)
        )  # a replacement writes
        seq, r = ch.read_reply()
        assert seq % 2 == 0 and r.worker == 2 and r.for_step == 6
        # The plant resets the slot of a worker it found dead: the odd word is gone at once.
        ch.reply._seq[0] += np.uint64(1)
        ch.clear_reply()
        assert ch.reply.seq % 2 == 0
        seq, r = ch.read_reply()
        assert seq == ch.reply.seq and r.episode == 0 and r.worker == 0
    finally:
        ch.close()


def test_a_reader_that_fell_behind_the_ring_catches_up():

    ch = Channel.create(64)
    try:
        for step in range(ch.RING + 10):
            ch.send_observation(observation(step=step, state=np.full(2, step)))
        assert ch.read_observation(1, ch.RING + 20) is None  # not written yet
        obs = ch.read_observation(1, 3)  # overwritten long ago
        assert obs is not None and obs.step == ch.RING + 9
        assert obs.state.tolist() == [ch.RING + 9] * 2
    finally:
        ch.close()


def _example(cls: type, action_dim: int) -> Any:
    """A record of ``cls`` with a distinct value in every field, chosen from the field's
    annotation alone: a field added to a record is in this test without a change."""
    import dataclasses

    values: dict[str, Any] = {}
    for i, f in enumerate(dataclasses.fields(cls), start=1):
        kind = str(f.type)
        if kind == "int":
            values[f.name] = 1000 + i
        elif kind == "float":
            values[f.name] = i + 0.25
        elif kind == "bool":
            values[f.name] = True
        elif kind == "Action":
            values[f.name] = i + 0.5 if action_dim == 1 else np.arange(action_dim) + i + 0.5
        elif kind == "State":
            values[f.name] = np.array([i + 0.125, -1.5, 3.0])
        elif f.name == "estimate":
            values[f.name] = (3.0, 7.0, 1.25, 0.5)
        elif kind == "bytes":
            values[f.name] = np.arange(2.0 * action_dim).tobytes()
        else:
            raise AssertionError(f"{cls.__name__}.{f.name}: a field of type {kind} has no test")
    return cls(**values)


def _same(a: Any, b: Any) -> bool:
    import dataclasses

    return all(
        np.array_equal(getattr(a, f.name), getattr(b, f.name)) for f in dataclasses.fields(a)
    )


@pytest.mark.parametrize("action_dim", [1, 3])
def test_every_message_crosses_the_channel_whole_in_every_field(action_dim):

    ch = Channel.create(64, action_dim=action_dim, estimate_len=4, plan_len=2 * action_dim)
    try:
        control = _example(Control, action_dim)
        ch.send_control(control)
        assert ch.read_control()[1] == control
        obs = _example(Observation, action_dim)
        ch.send_observation(obs)
        got = ch.read_observation(obs.episode, obs.step)
        assert got is not None and _same(got, obs)
        reply = _example(Reply, action_dim)
        ch.send_reply(reply)
        assert _same(ch.read_reply()[1], reply)
        note = _example(PlanNote, action_dim)
        ch.send_plan(note.decision_id, note.plan)
        plan = ch.read_plan(note.decision_id)
        assert plan is not None and plan.tobytes() == note.plan
        begun = _example(Begun, action_dim)
        ch.send_begun(begun.episode, begun.time)
        assert ch.begun_at(begun.episode) == begun.time and ch.begun_at(1) is None
        ch.clear_reply()  # a blank reply: episode 0, which matches none
        assert ch.read_reply()[1].episode == 0
    finally:
        ch.close()
