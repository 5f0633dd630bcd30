"""Fixed-layout messages in one shared-memory segment, each slot behind a sequence word.

Writer: bump the sequence to odd, write the fields, bump it to even. Reader: read the
sequence, copy the fields, read the sequence again; a torn read (odd, or changed) is retried.
This relies on x86-64 keeping stores in order (total store order), as CPython and NumPy
write them one after the other: other machines are refused (``SUPPORTED_MACHINES``; run
them with the simulated clock inline). No pickling on the hot path: fields are packed with
``struct`` and states are raw bytes.

Every message is a record (:class:`Control`, :class:`Observation`, :class:`Reply`,
:class:`PlanNote`, :class:`Begun`) whose wire format is derived from its fields
(:class:`_Codec`): an ``int`` field is an int64, a ``float`` a float64, a ``bool`` one byte,
an ``Action`` ``action_dim`` float64s; the fields named as a record's blob (a state, an
estimate, a plan) follow the struct as raw bytes. A new field is added to its record alone.

One owner (the plant side) creates and unlinks the segment; workers attach and never unlink.
"""

from __future__ import annotations

import contextlib
import dataclasses
import math
import operator
import os
import platform
import struct
import time
from collections.abc import Callable
from dataclasses import dataclass
from multiprocessing import shared_memory
from typing import Any

import numpy as np

from .._errors import ConfigError, ModelError

# Control commands (plant to worker).
CMD_RESET = 1  # start an episode: plan from the observation of step 0
CMD_STOP = 2  # the worker exits
CMD_TAKEOVER = 3  # a new worker continues the episode from the newest observation

# Reply kinds (worker to plant).
REPLY_DECISION = 1
REPLY_CONTINUE = 2  # simulated clock: the edge goes on
REPLY_MISSED = 3  # simulated clock: the decision is missed, hold one more step
REPLY_OFFER = 4  # real clock: the best decision so far for a deadline still ahead

SUPPORTED_MACHINES = ("x86_64", "amd64")  # platform.machine(), lower case

STATE_VECTOR = 1  # float64 vector
STATE_BYTES = 2  # opaque bytes (an emulator state)

Action = Any  # a float, or a float64 array of the channel's action_dim
State = Any  # a float64 vector or opaque bytes (see pack_state), carried in the blob


@dataclass(slots=True)
class Observation:
    """Plant to worker, one a base step (a ring of them). Not frozen: the plant makes one
    inside every ``act``, and a frozen record's ``__init__`` calls ``object.__setattr__``
    a field (docs/runtime.md, "Design notes")."""

    episode: int
    step: int  # base steps since reset; the state is the one after them
    applied_action: Action  # action applied on the step that led here (nan at step 0)
    done: bool
    edge_id: int  # decision in force for the next step
    edge_end: int  # step at which the plant takes its next decision
    time: float  # plant time of the observation (seconds)
    state: State


@dataclass(frozen=True, slots=True)
class Reply:
    """Worker to plant: a decision, an offer, or (simulated clock) what a step did."""

    episode: int
    worker: int
    for_step: int
    kind: int
    decision_id: int
    start_step: int  # the step at which the decision is meant to start
    tau: int
    action: Action
    sims: int
    time: float
    corrections: int
    preemptions: int
    stall_ms: float  # real clock: the longest gap between two budget checks (0: sim clock)
    margin_ms: float = 0.0  # real clock: how long before its deadline it was due (0: sim)
    # The decision's value, best value and visits (nan, nan, 0 for no decision): what
    # several workers' candidates are merged by (see ``_parallel.merge``).
    value: float = math.nan
    best: float = math.nan
    visits: int = 0
    seeded: int = 0  # several workers: re-roots that started from the winner's plan
    # What the worker's estimator learned (empty without one): fits adopted so far in the
    # run, the observed step of the newest adoption, the values in use, the newest fit's
    # standard deviations; carried as the reply's blob.
    estimate: tuple[float, ...] = ()
    # With several planning workers: the worker's incumbent plan from the end of the
    # decision's edge (float64 rows of actions, one a base step, as raw bytes; empty: none),
    # which the plant hands the others if this candidate wins (``Channel.send_plan``);
    # carried in the blob after the estimate.
    plan: bytes = b""


@dataclass(frozen=True, slots=True)
class Control:
    """Plant to worker: start an episode, take one over, or stop."""

    episode: int
    seed: int
    command: int
    worker: int
    real_clock: bool
    sims_per_step: int
    step: int  # the observation to start from (0 at reset, the newest at a takeover)


@dataclass(frozen=True, slots=True)
class PlanNote:
    """Plant to worker: the winner's plan of decision ``decision_id`` (see
    :attr:`Reply.plan`), before the observation that shows its edge began."""

    decision_id: int
    plan: bytes


@dataclass(frozen=True, slots=True)
class Begun:
    """Plant to worker: the plant has every worker's first decision of ``episode`` and
    dates its step 0 at plant time ``time``."""

    episode: int
    time: float


_FORMATS = {"int": "q", "float": "d", "bool": "?"}
_BLOBS = {Observation: ("state",), Reply: ("estimate", "plan"), PlanNote: ("plan",)}


class _Codec:
    """A record's fields in the struct of its slot, derived from its annotations: every
    field but the record's blob fields (``_BLOBS``), in order; an observation's state kind
    (:func:`pack_state`) after them."""

    def __init__(self, cls: type, action_dim: int = 1) -> None:
        blobs = _BLOBS.get(cls, ())
        fields = dataclasses.fields(cls)
        head = fields[: len(fields) - len(blobs)]
        assert tuple(f.name for f in fields[len(head) :]) == blobs, cls
        self.cls, self.action_dim, self.action_at = cls, action_dim, -1
        fmt = "<"
        for i, f in enumerate(head):
            if f.type == "Action":
                self.action_at = i
                fmt += f"{action_dim}d"
            else:
                fmt += _FORMATS[str(f.type)]
        self.struct = struct.Struct(fmt + ("q" if cls is Observation else ""))
        # attrgetter, not dataclasses.astuple, which copies every field deeply.
        self._get = operator.attrgetter(*(f.name for f in head))
        self.n = len(head)

    def values(self, record: Any) -> tuple[Any, ...]:
        """The record's struct fields, an action spread over ``action_dim`` floats."""
        v = self._get(record)
        v = v if isinstance(v, tuple) else (v,)
        a, d = self.action_at, self.action_dim
        if a < 0 or d == 1:
            return v
        action = np.broadcast_to(np.asarray(v[a], np.float64), (d,))
        return (*v[:a], *action.tolist(), *v[a + 1 :])

    def make(self, v: tuple[Any, ...], *blobs: Any) -> Any:
        """The record from its struct's values (an action folded back into one field) and
        its blob fields' values, in the order of its fields (positions derived from them:
        a keyword call through a dict took microseconds more inside the handoff)."""
        a, d = self.action_at, self.action_dim
        if a >= 0 and d > 1:
            v = (*v[:a], np.array(v[a : a + d]), *v[a + d :])
        return self.cls(*v[: self.n], *blobs)

    def blank(self) -> tuple[Any, ...]:
        """Zero in every field: a message of episode 0, which matches none."""
        return self.struct.unpack(bytes(self.struct.size))


class _Slot:
    """One message behind a sequence word: [seq u64][blob length u64][fields][blob]."""

    SPIN = 200_000  # reads of an odd sequence word before giving up (a few milliseconds)

    def __init__(self, buf: memoryview, offset: int, codec: _Codec, blob_cap: int):
        self._buf = buf
        # The sequence word and the blob's length as Python ints in place: an item of a
        # memoryview is read and stored in one 8-byte access, at a tenth of a NumPy
        # scalar's cost (a write takes four of them).
        self._seq = buf[offset : offset + 16].cast("Q")
        self.codec = codec
        self._fields = fields = codec.struct
        self._f_off = offset + 16
        self._b_off = self._f_off + fields.size
        self._cap = blob_cap

    @staticmethod
    def footprint(codec: _Codec, blob_cap: int) -> int:
        return (16 + codec.struct.size + blob_cap + 63) // 64 * 64

    @property
    def seq(self) -> int:
        return int(self._seq[0])

    def release(self) -> None:
        """Let go of the view into the segment (before it is closed)."""
        self._seq.release()

    def write(self, values: tuple[Any, ...], blob: bytes = b"") -> None:
        if len(blob) > self._cap:
            raise ModelError(f"a state of {len(blob)} bytes exceeds the channel's {self._cap}")
        s = self._seq[0]
        # Odd while writing. A writer that died mid-write left the word odd: the next one
        # goes on from the following odd value, so that readers never take its half-written
        # message for a finished one.
        writing = s + 1 if s % 2 == 0 else s + 2
        self._seq[0] = writing
        self._fields.pack_into(self._buf, self._f_off, *values)
        self._buf[self._b_off : self._b_off + len(blob)] = blob
        self._seq[1] = len(blob)
        self._seq[0] = writing + 1

    def read(self) -> tuple[int, tuple[Any, ...], bytes]:
        """(sequence, fields, blob), never torn. A message that stays half-written for
        ``SPIN`` tries (its writer died mid-write) reads as no message: sequence 0 and zero
        fields, which match no episode."""
        seq = self._seq
        for _ in range(self.SPIN):
            s1 = seq[0]
            if s1 & 1:
                continue
            n = seq[1]
            values = self._fields.unpack_from(self._buf, self._f_off)
            blob = bytes(self._buf[self._b_off : self._b_off + min(n, self._cap)])
            if seq[0] == s1:
                return s1, values, blob
        return 0, self.codec.blank(), b""


def pack_state(state: Any) -> tuple[int, bytes]:
    if isinstance(state, np.ndarray):
        return STATE_VECTOR, np.ascontiguousarray(state, dtype=np.float64).tobytes()
    if isinstance(state, bytes):
        return STATE_BYTES, state
    raise ModelError(
        f"the runtime carries float64 vectors and bytes as states, got {type(state).__name__}"
    )


def unpack_state(kind: int, blob: bytes) -> Any:
    if kind == STATE_VECTOR:
        return np.frombuffer(blob, dtype=np.float64).copy()
    return blob


class Channel:
    """The plant's and one worker's shared memory: control and replies in single slots,
    observations in a ring so that a worker reads every step. Several planning workers
    (``RuntimeConfig.planners``) have a channel each."""

    RING = 64

    def __init__(
        self,
        shm: shared_memory.SharedMemory,
        state_cap: int,
        owner: bool,
        action_dim: int = 1,
        estimate_len: int = 0,
        plan_len: int = 0,
    ) -> None:
        self.shm = shm
        self.state_cap = state_cap
        self.owner = owner
        self.action_dim = action_dim
        buf = shm.buf
        assert buf is not None
        self.estimate_len, self.plan_len = estimate_len, plan_len
        slots, off = [], 0
        for codec, blob_cap in self._layout(state_cap, action_dim, estimate_len, plan_len):
            slots.append(_Slot(buf, off, codec, blob_cap))
            off += _Slot.footprint(codec, blob_cap)
        self._slots = slots
        self.control, self.reply, self.plan, self.begun, *self.ring = slots
        # The worker's heartbeat: the plant time of its newest slice of search, one aligned
        # float64 (a single store, never torn), so that the plant loop sees a live worker
        # with one read rather than a system call (see Supervisor.lost).
        self._beat = buf[off : off + 8].cast("d")

    @classmethod
    def _layout(
        cls, state_cap: int, action_dim: int, estimate_len: int, plan_len: int
    ) -> list[tuple[_Codec, int]]:
        """The segment's slots in order, as (codec, blob capacity): control, reply (its
        blob: the estimate and the plan), plan, begun, and the ring of observations."""
        return [
            (_Codec(Control), 0),
            (_Codec(Reply, action_dim), 8 * (estimate_len + plan_len)),
            (_Codec(PlanNote), 8 * plan_len),
            (_Codec(Begun), 0),
            *[(_Codec(Observation, action_dim), state_cap)] * cls.RING,
        ]

    @classmethod
    def size(
        cls, state_cap: int, action_dim: int = 1, estimate_len: int = 0, plan_len: int = 0
    ) -> int:
        layout = cls._layout(state_cap, action_dim, estimate_len, plan_len)
        return sum(_Slot.footprint(codec, blob_cap) for codec, blob_cap in layout) + 64

    @classmethod
    def create(
        cls, state_cap: int, action_dim: int = 1, estimate_len: int = 0, plan_len: int = 0
    ) -> Channel:
        """A new segment. ``plan_len``: floats of a plan the channel carries (a planning
        worker of several: plan steps times the action's components; 0 for one worker)."""
        machine = platform.machine()
        if machine.lower() not in SUPPORTED_MACHINES:
            raise ConfigError(
                f"the shared-memory channel needs x86-64's store order; this machine is "
                f"{machine!r} (allowed: {', '.join(SUPPORTED_MACHINES)}); run the simulated "
                "clock with --mode inline instead"
            )
        if state_cap < 8:
            raise ConfigError(f"state capacity is {state_cap} bytes; allowed: >= 8")
        size = cls.size(state_cap, action_dim, estimate_len, plan_len)
        shm = shared_memory.SharedMemory(create=True, size=size)
        assert shm.buf is not None
        shm.buf[:] = bytes(len(shm.buf))
        return cls(shm, state_cap, True, action_dim, estimate_len, plan_len)

    @classmethod
    def attach(
        cls, name: str, state_cap: int, action_dim: int = 1, estimate_len: int = 0,
        plan_len: int = 0,
    ) -> Channel:  # fmt: skip
        # Workers are spawned children and share the owner's resource tracker: attaching
        # registers the same name again (a no-op there), and only the owner unlinks.
        shm = shared_memory.SharedMemory(name=name)
        return cls(shm, state_cap, False, action_dim, estimate_len, plan_len)

    @property
    def name(self) -> str:
        return self.shm.name

    # -- typed messages --------------------------------------------------------------------

    def send_control(self, c: Control) -> None:
        self.control.write(self.control.codec.values(c))

    def read_control(self) -> tuple[int, Control]:
        seq, v, _ = self.control.read()
        return seq, self.control.codec.make(v)

    def send_observation(self, o: Observation, packed: tuple[int, bytes] | None = None) -> None:
        """``packed``: ``pack_state(o.state)``, if the caller has it already."""
        slot = self.ring[o.step % self.RING]
        kind, blob = pack_state(o.state) if packed is None else packed
        slot.write((*slot.codec.values(o), kind), blob)

    def _observation(self, slot: _Slot, v: tuple[Any, ...], blob: bytes) -> Observation:
        return slot.codec.make(v, unpack_state(v[-1], blob))

    def read_observation(self, episode: int, step: int) -> Observation | None:
        """The observation of ``step`` in ``episode``; None while it is not written yet.

        A reader more than ``RING`` steps behind finds its step overwritten: it gets the
        newest observation of the episode instead (its ``step`` is larger than asked for),
        so that it catches up rather than waiting for a step that is gone."""
        slot = self.ring[step % self.RING]
        seq, v, blob = slot.read()
        if seq == 0 or v[0] != episode or v[1] < step:
            return None
        if v[1] > step:
            return self._newest(episode)
        return self._observation(slot, v, blob)

    def _newest(self, episode: int) -> Observation | None:
        best = None
        for slot in self.ring:
            seq, v, blob = slot.read()
            if seq != 0 and v[0] == episode and (best is None or v[1] > best[1][1]):
                best = (slot, v, blob)
        return None if best is None else self._observation(*best)

    def send_reply(self, r: Reply) -> None:
        blob = np.asarray(r.estimate, np.float64).tobytes() if r.estimate else b""
        if r.plan:
            if len(r.estimate) != self.estimate_len:
                raise ModelError(
                    f"a reply with a plan has {len(r.estimate)} estimate values; the channel "
                    f"carries {self.estimate_len}"
                )
            blob += r.plan[: 8 * self.plan_len]
        self.reply.write(self.reply.codec.values(r), blob)

    def clear_reply(self) -> None:
        """Overwrite the reply slot with a blank message (episode 0 matches none), half-written
        ones included. The plant's process does it once the worker that wrote there is dead,
        so that its reads neither spin on an odd sequence word nor see its last message."""
        self.reply.write(self.reply.codec.blank())

    def read_reply(self) -> tuple[int, Reply]:
        seq, v, blob = self.reply.read()
        e = 8 * self.estimate_len if len(blob) >= 8 * self.estimate_len else 0
        estimate = tuple(np.frombuffer(blob[:e], np.float64).tolist()) if e else ()
        return seq, self.reply.codec.make(v, estimate, blob[e:])

    def send_plan(self, decision_id: int, plan: bytes) -> None:
        """The plant hands this channel's worker the winner's plan of decision
        ``decision_id`` (:attr:`Reply.plan`), before the observation that shows it began."""
        note = PlanNote(decision_id=decision_id, plan=plan[: 8 * self.plan_len])
        self.plan.write(self.plan.codec.values(note), note.plan)

    def read_plan(self, decision_id: int) -> np.ndarray | None:
        """The plan the plant handed over for decision ``decision_id`` (rows of actions, one
        a base step), or None if it handed none for it."""
        _, v, blob = self.plan.read()
        note: PlanNote = self.plan.codec.make(v, blob)
        if note.decision_id != decision_id or decision_id == 0 or not note.plan:
            return None
        return np.frombuffer(note.plan, np.float64).reshape(-1, self.action_dim).copy()

    def send_begun(self, episode: int, time: float) -> None:
        """The plant has every worker's first decision of ``episode`` and dates its step 0
        at plant time ``time``: from here on it reads the reply slot at every tick."""
        self.begun.write(self.begun.codec.values(Begun(episode=episode, time=time)))

    def begun_at(self, episode: int) -> float | None:
        """The time step 0 of ``episode`` is dated from, once the plant has begun it."""
        _, v, _ = self.begun.read()
        begun: Begun = self.begun.codec.make(v)
        return begun.time if begun.episode == episode else None

    def beat(self, time: float) -> None:
        """The worker is searching at plant time ``time``."""
        self._beat[0] = time

    @property
    def last_beat(self) -> float:
        """The plant time of the worker's newest heartbeat (0 before the first)."""
        return float(self._beat[0])

    def close(self) -> None:
        # Views into the buffer must go before the mapping can close.
        for slot in self._slots:
            slot.release()
        self._beat.release()
        self._slots, self.ring = [], []
        self.control = self.reply = self.plan = self.begun = None  # type: ignore[assignment]
        self.shm.close()
        if self.owner:
            with contextlib.suppress(FileNotFoundError):  # someone removed it under us
                self.shm.unlink()


def spin_then_wait(
    ready: Callable[[], bool], sem: Any, alive: Callable[[], bool], spin: float = 0.005
) -> bool:
    """Wait until ``ready()``: busy-poll for up to ``spin`` seconds, then sleep on ``sem``.

    A message that comes while polling is seen at once; one that comes later waits for the
    semaphore's wake-up. The poll is timed, not counted (docs/runtime.md, "Design notes").

    Returns False if ``alive()`` turns False while waiting.
    """
    end = time.perf_counter() + spin
    while not ready():
        if time.perf_counter() > end:
            break
    else:
        return True
    while not ready():
        if not alive():
            return False
        sem.acquire(timeout=0.05)
    return True


def handoff_floor(messages: int, gap: float = 5e-4) -> list[float]:
    """The least a handoff costs on this machine: one-way times (s, sorted) of ``messages``
    replies through the runtime's own channel (a :class:`Reply` written by a spawned process
    after ``gap`` seconds of spinning, read by :func:`spin_then_wait` as the plant reads a
    worker's reply), with no search on either side. Nothing is left behind."""
    import multiprocessing

    ctx = multiprocessing.get_context("spawn")
    channel = Channel.create(8)
    to_parent = ctx.Semaphore(0)
    child = ctx.Process(
        target=_floor_echo,
        args=(channel.name, messages, gap, to_parent, os.getpid()),
        daemon=True,
    )
    times: list[float] = []
    try:
        child.start()
        seen = [channel.reply.seq]

        def changed() -> bool:
            return channel.reply.seq != seen[0]

        for i in range(1, messages + 1):
            go = Control(
                episode=0, seed=0, command=0, worker=0, real_clock=True, sims_per_step=0, step=i
            )  # reply number i
            channel.send_control(go)
            if not spin_then_wait(changed, to_parent, child.is_alive):
                raise RuntimeError("the handoff benchmark's echo process died")
            seen[0], r = channel.read_reply()
            times.append(time.monotonic() - r.time)
    finally:
        child.kill()
        child.join()
        channel.close()
    return sorted(times)


def _floor_echo(name: str, messages: int, gap: float, to_parent: Any, parent: int) -> None:
    """:func:`handoff_floor`'s other side: at each go from the plant side, spin ``gap``
    seconds and reply, stamped at the write; it ends with its parent (pid ``parent``: one
    killed while this process started is seen too), however that ends."""
    channel = Channel.attach(name, 8)
    seen = 0
    for _ in range(messages):
        while (s := channel.control.seq) == seen or s & 1:  # odd: the go is being written
            if os.getppid() != parent:
                return
        seen = s
        end = time.perf_counter() + gap
        while time.perf_counter() < end:
            pass
        reply = Reply(
            episode=1, worker=1, for_step=0, kind=1, decision_id=1, start_step=1, tau=1,
            action=0.0, sims=1, time=time.monotonic(), corrections=0, preemptions=0,
            stall_ms=0.0,
        )  # fmt: skip
        channel.send_reply(reply)
        to_parent.release()
    channel.close()
