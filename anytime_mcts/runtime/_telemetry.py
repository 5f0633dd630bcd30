"""Telemetry: one JSON line per plant step, events, and a summary at the end."""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass
from typing import IO, Any


@dataclass(frozen=True, slots=True)
class StepRow:
    """One plant step as the runtime saw it."""

    episode: int
    time: float  # plant time of the tick (seconds)
    step: int  # base steps done, this one included
    action: float  # action applied on this step
    tau: int  # hold of the edge in force (base steps)
    sims: int  # simulations behind the decision in force
    lateness_ms: float  # how late the tick ran against its absolute deadline (real clock)
    reward: float
    misses: int  # decisions missed so far in the episode
    corrections: int  # worker tree rebuilds so far in the episode
    restarts: int  # worker restarts so far in the run
    preemptions: int = 0  # edges cut for drift so far in the episode


class Telemetry:
    """Writes rows as JSON lines to ``stream`` (None: keeps only the counters)."""

    def __init__(self, stream: IO[str] | None) -> None:
        self.stream = stream

    def row(self, row: StepRow) -> None:
        if self.stream is not None:
            self.stream.write(json.dumps(asdict(row)) + "\n")

    def event(self, kind: str, **fields: Any) -> None:
        if self.stream is not None:
            self.stream.write(json.dumps({"event": kind, **fields}) + "\n")

    def summary(self, **fields: Any) -> None:
        if self.stream is not None:
            clean = {
                k: (None if isinstance(v, float) and not math.isfinite(v) else v)
                for k, v in fields.items()
            }
            self.stream.write(json.dumps({"summary": clean}) + "\n")
            self.stream.flush()

    def flush(self) -> None:
        if self.stream is not None:
            self.stream.flush()
