"""What an episode returns, whichever mode ran it (the inline run, the runtime's plant
loop): :class:`EpisodeResult`."""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any


@dataclass(frozen=True, slots=True)
class EpisodeResult:
    """One episode: its seed, return, base steps, decisions and how often each tau was chosen."""

    seed: int
    total_return: float
    steps: int
    decisions: int
    tau_hist: dict[int, int]
    corrections: int  # tree rebuilds after the plant differed from the prediction
    misses: int  # decisions not ready in time (the plant held the action one more step)
    terminated: bool  # the plant reported termination (MountainCar: the goal)
    restarts: int = 0  # worker restarts during the run, up to the end of this episode
    preemptions: int = 0  # edges cut because the plant drifted from the plan
    # Real clock: the worker's longest gap between two budget checks in the episode (ms of
    # plant time), as far as its decisions reported it; None in the simulated clock.
    worst_stall_ms: float | None = None
    # Real clock: the largest margin before a deadline that a decision was published with
    # in the episode (ms; learned from the worker's stalls unless RuntimeConfig.margin is
    # set); None in the simulated clock.
    margin_ms: float | None = None
    # Real clock: decisions the plant took from the worker's offer, the best it had before
    # the deadline, because the decision itself came late (RuntimeConfig.publish);
    # None in the simulated clock.
    offers: int | None = None
    # The model's parameters that the runtime fits to the plant (RuntimeConfig.adapt): the
    # values in use at the episode's end, the newest fit's standard deviations (inf where
    # the transitions did not determine a value yet), and the fits adopted in the episode.
    # None when nothing is fit.
    parameters: dict[str, float] | None = None
    parameter_std: dict[str, float] | None = None
    adoptions: int = 0

    def to_json(self) -> dict[str, Any]:
        """The episode as JSON: the fields, with ``total_return`` as ``return`` and the tau
        histogram's keys as strings, an undetermined standard deviation as null."""
        fields = dataclasses.asdict(self)
        fields["tau_hist"] = {str(k): v for k, v in sorted(self.tau_hist.items())}
        if self.parameter_std is not None:  # JSON has no infinity: not determined is null
            fields["parameter_std"] = {
                k: (v if math.isfinite(v) else None) for k, v in self.parameter_std.items()
            }
        return {"seed": self.seed, "return": fields.pop("total_return"), **fields}
