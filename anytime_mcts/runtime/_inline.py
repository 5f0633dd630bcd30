"""Episodes in one process with the simulated clock: the reference every other mode matches."""

from __future__ import annotations

import dataclasses
import functools
import math
import statistics
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Literal

from .._errors import ConfigError
from .._model import Model
from .._plant import Plant
from ._defaults import default_planner
from ._edges import Drift, drift_of
from ._estimate import Estimator
from ._parallel import grouped
from ._protocol import AnytimePlanner
from ._session import Missed, PlannerSession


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


PlannerFactory = Callable[[Model, int], AnytimePlanner]


def run_episode_inline(
    plant: Plant,
    model: Model | None = None,
    make_planner: PlannerFactory | None = None,
    *,
    sims_per_step: int = 100,
    seed: int = 0,
    max_steps: int | None = None,
    on_step: Callable[[int, Any, float], None] | None = None,
    tolerance: float = 0.0,
    drift: Drift | Literal["auto"] | None = "auto",
    estimator: Estimator | None = None,
    planners: int = 1,
) -> EpisodeResult:
    """Run one episode with the simulated clock, planner and plant in lockstep in this
    process (the budget, correction and pre-emption rules are :class:`PlannerSession`'s).

    The defaults are the command's: ``model`` None builds the plant's model,
    ``make_planner`` None is SSP-MCTS fitted to the plant
    (:func:`~anytime_mcts.runtime.default_planner`), and ``drift`` ``"auto"`` cuts edges at
    the plant's own threshold (None: never). Nothing is fit without an ``estimator``.

    With ``planners`` > 1, that many planners from ``make_planner`` search from the same
    root, each with ``sims_per_step`` simulations a step and its own random stream, and
    each decision is merged from theirs (:class:`~._parallel.RootParallel`).

    With an ``estimator`` the model's parameters are fit to the plant as it runs, from the
    estimator's model on (pass the same estimator to every episode of a run: what it
    learned carries over, the plant being the same)."""
    if sims_per_step < 1:
        raise ConfigError(f"sims_per_step is {sims_per_step}; allowed: an integer >= 1")
    if model is None:
        model = plant.model_spec.build()
    if make_planner is None:
        make_planner = default_planner(plant).build
    if drift == "auto":
        drift = drift_of(plant, plant.preempt)
    make_planner = grouped(make_planner, planners)
    state = plant.reset(seed)
    rebuild = None
    if estimator is not None:
        model = estimator.model
        rebuild = functools.partial(_build, make_planner, seed)
    adoptions = estimator.adoptions if estimator is not None else 0
    session = PlannerSession(
        make_planner(model, seed), model, sims_per_step, tolerance, drift, estimator, rebuild
    )
    decision = session.start(state)
    taus: Counter[int] = Counter([decision.tau])
    total, steps = 0.0, 0
    while True:
        result = plant.step(session.action)
        total += result.reward
        steps += 1
        if on_step is not None:
            on_step(steps, session.action, result.reward)
        if result.terminated or result.truncated or steps == max_steps:
            return EpisodeResult(
                seed, total, steps, session.decisions, dict(taus), session.corrections,
                session.misses, result.terminated, preemptions=session.preemptions,
                **learned(estimator, adoptions),
            )  # fmt: skip
        outcome = session.observe(plant.state())
        if outcome is not None and not isinstance(outcome, Missed):
            taus[outcome.tau] += 1


def _build(make_planner: PlannerFactory, seed: int, model: Model) -> AnytimePlanner:
    return make_planner(model, seed)


def learned(estimator: Estimator | None, adoptions_before: int) -> dict[str, Any]:
    """An episode's :class:`EpisodeResult` fields of what ``estimator`` learned (none
    without one)."""
    if estimator is None:
        return {}
    return {
        "parameters": estimator.values,
        "parameter_std": estimator.std,
        "adoptions": estimator.adoptions - adoptions_before,
    }


# Two-sided 97.5% quantiles of Student's t for 1..30 degrees of freedom.
_T975 = (
    12.706, 4.303, 3.182, 2.776, 2.571, 2.447, 2.365, 2.306, 2.262, 2.228,
    2.201, 2.179, 2.160, 2.145, 2.131, 2.120, 2.110, 2.101, 2.093, 2.086,
    2.080, 2.074, 2.069, 2.064, 2.060, 2.056, 2.052, 2.048, 2.045, 2.042,
)  # fmt: skip


def ci95(values: list[float]) -> float:
    """Half-width of the 95% confidence interval of the mean (Student t); 0 for one value."""
    n = len(values)
    if n < 2:
        return 0.0
    t = _T975[n - 2] if n - 1 <= len(_T975) else 1.96
    return t * statistics.stdev(values) / math.sqrt(n)
