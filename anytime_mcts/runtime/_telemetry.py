"""Telemetry: one JSON line per plant step, events, and a summary at the end."""

from __future__ import annotations

import contextlib
import json
import math
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass
from typing import IO, Any

from .._errors import TelemetryError


@dataclass(frozen=True, slots=True)
class StepRow:
    """One plant step as the runtime saw it."""

    episode: int
    time: float  # plant time of the tick (seconds)
    step: int  # base steps done, this one included
    action: Any  # action applied on this step: a float, or a list for a vector action
    tau: int  # hold of the edge in force (base steps)
    sims: int  # simulations behind the decision in force
    lateness_ms: float  # how late the tick ran against its absolute deadline (real clock)
    reward: float
    misses: int  # decisions missed so far in the episode
    corrections: int  # worker tree rebuilds so far in the episode
    restarts: int  # worker restarts so far in the run
    preemptions: int = 0  # edges cut for drift so far in the episode
    margin_ms: float = 0.0  # real clock: how long before its deadline the decision in
    # force was due (learned from the worker's stalls); 0 in the simulated clock
    state: list[float] | None = None  # the state after the step, a vector's floats (a
    # page draws the plant from it); None for a state that is not a float vector


class Telemetry:
    """Writes rows as JSON lines to ``stream`` (None: keeps only the counters), and hands
    every line to each of ``listeners`` (a live page), in the calling thread.

    The first line is flushed at once, so that a file that cannot be written (a full disk)
    is found at the first step rather than at the end. A refused write closes the stream
    and raises :class:`TelemetryError` naming the file; nothing more is written.
    """

    def __init__(self, stream: IO[str] | None, listeners: Sequence[Callable[[str], None]] = ()):
        self.stream = stream
        self.listeners = list(listeners)
        self._flushed = False

    @property
    def active(self) -> bool:
        """Something reads the lines: a stream or a listener (else details are not made)."""
        return self.stream is not None or bool(self.listeners)

    def row(self, row: StepRow) -> None:
        if self.active:  # the plant loop's tick: no line made that nothing reads
            self._write(json.dumps(asdict(row)))

    def event(self, kind: str, **fields: Any) -> None:
        if self.active:
            self._write(json.dumps({"event": kind, **fields}))

    def summary(self, **fields: Any) -> None:
        clean = {
            k: (None if isinstance(v, float) and not math.isfinite(v) else v)
            for k, v in fields.items()
        }
        self._write(json.dumps({"summary": clean}), flush=True)

    def flush(self) -> None:
        self._write("", flush=True)

    def _write(self, line: str, flush: bool = False) -> None:
        if line:
            for listener in self.listeners:
                listener(line)
        stream = self.stream
        if stream is None:
            return
        try:
            if line:
                stream.write(line + "\n")
            if flush or not self._flushed:
                stream.flush()
                self._flushed = True
        except OSError as err:
            self.stream = None
            with contextlib.suppress(OSError):
                stream.close()  # closes the file even though its last flush fails
            name = getattr(stream, "name", "the telemetry stream")
            raise TelemetryError(
                f"telemetry {name!r}: {err.strerror or err}; the run stopped"
            ) from None
