"""Episodes in one process with the simulated clock: the reference every other mode matches."""

from __future__ import annotations

import functools
from collections import Counter
from collections.abc import Callable
from typing import Any, Literal

from .._errors import ConfigError
from .._model import Model
from .._plant import Plant
from ._defaults import default_planner, first_periods
from ._edges import Drift, drift_of
from ._estimate import Estimator
from ._parallel import grouped
from ._protocol import AnytimePlanner
from ._results import EpisodeResult
from ._session import Missed, PlannerSession, first_sims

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
    first_wait: float | Literal["auto"] = "auto",
) -> EpisodeResult:
    """Run one episode with the simulated clock, planner and plant in lockstep in this
    process (the budget, correction and pre-emption rules are :class:`PlannerSession`'s).

    The defaults are the command's: ``model`` None builds the plant's model,
    ``make_planner`` None is SSP-MCTS fitted to the plant
    (:func:`~anytime_mcts.runtime.default_planner`), and ``drift`` ``"auto"`` cuts edges at
    the plant's own threshold (None: never). Nothing is fit without an ``estimator``. The
    first decision gets ``first_wait`` (:class:`~.RuntimeConfig`'s) at ``sims_per_step``
    simulations a period.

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
    periods = first_periods(plant, first_wait, plant.control_period)
    session = PlannerSession(
        make_planner(model, seed),
        model,
        sims_per_step,
        tolerance,
        drift,
        estimator,
        rebuild,
        first_sims(periods, sims_per_step),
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
