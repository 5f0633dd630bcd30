"""The model learns the plant: its physical parameters refit from the transitions the
runtime sees.

Every observed base step is a transition (the state before it, the action applied, the
state after). The :class:`Estimator` keeps the last :attr:`Estimator.WINDOW` of them and,
every :attr:`Estimator.EVERY` new ones at first (then less often while fits change
nothing, twice as long after each), fits the parameters it adapts by bounded nonlinear
least squares (``scipy.optimize.least_squares``) on the model's one-step prediction error,
each state component divided by its drift scale. The fit's uncertainty is the usual one of
least squares: the residual variance times ``(J^T J)^-1`` at the solution. A fit is adopted
(the model in use is refit to it) only when it is both confident (every parameter's
standard deviation at most :attr:`Estimator.CONFIDENT` of its value) and different from
the values in use (one of them by more than :attr:`Estimator.CHANGE` of its value and
:attr:`Estimator.SIGNIFICANT` standard deviations: four, so that a plant that is the
model, noise and all, is not refit on a chance deviation of one fit in many).

The noise model: the plant's own noise (errors in the state, and zero-mean errors in the
applied action, which the step turns into state errors) is the residual; the commanded
action is taken as applied. A zero-mean actuator error is uncorrelated with what the
prediction is computed from (the state before the step and the commanded action), so it
widens the fit's interval and does not move its centre, except where the plant clips the
noisy action at the bounds of its box: there the mean applied action is smaller in size
than the commanded one. Transitions whose action lies within ``2 * action_noise`` of a
bound are therefore left out of the fit when the plant's actuator noise is known
(``action_noise``).

The fit is deterministic (the same transitions give the same estimate). The simulated
clock runs it when it is due, after the observation, and adopts it at once, so its runs
stay reproducible. A fit takes milliseconds (scipy's iterations, 5-10 ms for Pendulum's
200 transitions, of which scipy's own work is about 1 ms an iteration), more than a
real-clock worker may stall inside a search: there it runs in slices, right after a
publication (see ``Worker._learn``). A slice stops the fit after the iteration in which
its time ran out (``least_squares``' callback) and keeps the transitions and the point it
reached; the next slice goes on from there, and only a fit that converged is adopted.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from .. import _kernels
from .._errors import ConfigError
from .._model import CompiledModel, Model, Refittable, model_name, refit, step_params
from .._spaces import Box

Adapt = str | tuple[str, ...]  # "auto", "off", or parameter names


def adapted_names(model: Model, adapt: Adapt) -> tuple[str, ...]:
    """The parameters ``adapt`` fits on ``model``: ``"auto"`` the model's default set (none
    for a model without parameters), ``"off"`` none, or the names given (checked)."""
    declared = model.parameters if isinstance(model, Refittable) else {}
    if adapt == "off":
        return ()
    if adapt == "auto":
        return tuple(model.adapt_default) if isinstance(model, Refittable) else ()
    names = (adapt,) if isinstance(adapt, str) else tuple(adapt)
    if not names or not all(isinstance(n, str) for n in names):
        raise ConfigError(f"adapt is {adapt!r}; allowed: auto, off, or parameter names")
    for name in names:
        if name not in declared:
            known = ", ".join(declared) if declared else "none"
            raise ConfigError(
                f"adapt names {name!r}, which {model_name(model)} does not declare; its "
                f"parameters: {known}"
            )
    if len(set(names)) != len(names):
        raise ConfigError(f"adapt names a parameter twice: {', '.join(names)}")
    return names


def estimator_for(plant: Any, model: Model, adapt: Adapt) -> Estimator | None:
    """The estimator of ``plant`` for ``model`` (None when ``adapt`` fits nothing): the
    plant's drift scale weighs the components, its actuator noise (if it has the attribute)
    is the known noise."""
    names = adapted_names(model, adapt)
    if not names:
        return None
    noise = float(getattr(plant, "actuator_noise", 0.0))
    return Estimator(model, names, plant.drift_scale, noise)


@dataclass(frozen=True, slots=True)
class _Problem:
    """The transitions of one fit, as the predictions take them."""

    states: np.ndarray
    actions: list[Any]
    flat_actions: np.ndarray
    observed: np.ndarray

    @staticmethod
    def of(rows: list[tuple[Any, Any, Any]]) -> _Problem:
        actions = [r[1] for r in rows]
        return _Problem(
            np.array([np.asarray(r[0], np.float64) for r in rows]),
            actions,
            np.array(actions, np.float64),
            np.array([np.asarray(r[2], np.float64) for r in rows]),
        )


@dataclass(frozen=True, slots=True)
class Fit:
    """One fit: the values and their standard deviations (inf where the transitions do
    not determine them), over ``transitions`` transitions."""

    values: dict[str, float]
    std: dict[str, float]
    transitions: int


class Estimator:
    """Refits ``model``'s parameters ``names`` to the plant's transitions (see the module).

    ``scale``: per state component, the difference that counts as 1 (the drift scale);
    None weighs every component alike. ``action_noise``: the plant's actuator noise, if
    known (transitions near the action bounds are then left out).
    """

    MAX_NFEV = 40  # function evaluations of one fit, all its slices together
    WINDOW = 200  # transitions kept, the newest
    EVERY = 5  # new transitions between two fits, at first and after an adoption; each
    # fit that is not adopted doubles it, up to WINDOW (a fit of a MuJoCo model steps its
    # transitions tens of times in Python: seconds, where Pendulum's takes milliseconds)
    LEAST = 10  # transitions before the first fit
    CONFIDENT = 0.03  # the largest relative standard deviation of an adopted fit
    CHANGE = 0.01  # the smallest relative change that is adopted
    SIGNIFICANT = 4.0  # standard deviations of a change that is adopted

    def __init__(
        self,
        model: Model,
        names: tuple[str, ...],
        scale: tuple[float, ...] | None = None,
        action_noise: float = 0.0,
    ) -> None:
        if not names or not isinstance(model, Refittable):
            raise ConfigError(f"{model_name(model)}: an estimator needs parameters to fit")
        # Imported here, when a run adapts, not at the runtime's import: scipy.optimize
        # takes 1.2-1.4 s to import here, a third of a CLI call that fits nothing.
        from scipy.optimize import least_squares

        self._least_squares = least_squares
        self.model: Model = model  # the model in use: refit at every adoption
        self.names = names
        self._nominal = np.array([model.parameter_values[n] for n in names])
        if not np.all(self._nominal != 0.0):
            raise ConfigError(f"parameters {', '.join(names)} must not be 0 to be fit")
        bounds = np.array([model.parameters[n] for n in names])
        self._bounds = (bounds[:, 0] / self._nominal, bounds[:, 1] / self._nominal)
        lo, hi = np.minimum(*self._bounds), np.maximum(*self._bounds)
        self._bounds = (lo, hi)
        self._scale = None if scale is None else np.asarray(scale, np.float64)
        # A refit model reproduces a noise-free plant to the fit's precision (1e-8 of a
        # parameter), not to the last bit, so the runtime still corrects (re-roots) at
        # every observation after an adoption. Measured, 20 seeds: ignoring differences
        # below 1e-6 let the roots drift off the plant (each decision's root is the last
        # one's prediction) and cost Pendulum m=1.3 a return of 250; moving the root
        # without a rebuild planned as the oracle's kept tree does, which on Pendulum g=12
        # was 127 below rebuilding at every step (tree search at 100 simulations a step
        # gains from starting anew from the incumbent plan).

        self._rows: deque[tuple[Any, Any, Any]] = deque(maxlen=self.WINDOW)
        self._since = 0
        self._every = self.EVERY
        self._x = np.ones(len(names))  # the last fit, relative to the nominal values
        self._near_bound = 2.0 * action_noise
        space = model.action_space
        # A scalar box's bounds, near which a noisy action is clipped (None: no check).
        self._box = (
            (space.lows[0], space.highs[0]) if isinstance(space, Box) and space.dim == 1 else None
        )
        self._copy = None
        if isinstance(model, CompiledModel):
            self._copy = _kernels.specialise(model.step_kernel)
        self._entry: Any = None  # the copy's step_rows, compiled
        self._work: _Problem | None = None  # the transitions of a sliced fit under way
        self._spent = 0  # function evaluations of the fit under way
        self.fits = 0  # fits that ran to their end, adopted or not
        self.last: Fit | None = None  # the newest fit, adopted or not
        self.adoptions = 0

    @property
    def values(self) -> dict[str, float]:
        """The values in use."""
        values = getattr(self.model, "parameter_values", {})
        return {n: float(values[n]) for n in self.names}

    def add(self, state: Any, action: Any, observed: Any) -> None:
        """One observed base step: ``action`` applied in ``state`` led to ``observed``."""
        if self._box is not None and self._near_bound > 0.0:
            a = float(action)
            if min(a - self._box[0], self._box[1] - a) < self._near_bound:
                return
        self._rows.append((state, action, observed))
        self._since += 1

    @property
    def std(self) -> dict[str, float]:
        """The newest fit's standard deviations (inf before the first fit)."""
        return self.last.std if self.last is not None else dict.fromkeys(self.names, math.inf)

    @property
    def due(self) -> bool:
        """A fit is due, or a sliced one is under way."""
        return self._work is not None or (
            len(self._rows) >= self.LEAST and self._since >= self._every
        )

    def warm(self, state: Any) -> None:
        """Compile (or load) and run once what a fit runs, on transitions the model makes
        from ``state`` (a worker's warm-up: the first fit took 0.7 s), learning nothing."""
        space = self.model.action_space
        action = space.middle() if isinstance(space, Box) else 0
        after = self.model.step(state, action)[0]
        kept = self._x, self.last, self._spent, self.fits
        self.fit([(state, action, after)] * (len(self.names) + 2))
        self._x, self.last, self._spent, self.fits = kept

    def snapshot(self) -> list[tuple[Any, Any, Any]]:
        """The transitions kept, for a fit (counted as fit: the next is due in
        :attr:`EVERY`)."""
        self._since = 0
        return list(self._rows)

    def fit(
        self, rows: list[tuple[Any, Any, Any]], stop: Callable[[], bool] | None = None
    ) -> Fit | None:
        """Fit the parameters to ``rows`` (a :meth:`snapshot`), from the point the last fit
        reached. It reads nothing else that :meth:`add` or :meth:`adopt` change. ``stop``,
        asked after each iteration, ends the fit early when it says so: the fit then
        returns None (it has not converged), and :meth:`step` goes on from where it
        stopped."""
        self._spent = 0
        return self._fit(_Problem.of(rows), stop)

    def _fit(self, problem: _Problem, stop: Callable[[], bool] | None) -> Fit | None:
        scale = np.ones(problem.states.shape[1]) if self._scale is None else self._scale

        def residuals(x: np.ndarray) -> np.ndarray:
            values = dict(zip(self.names, (x * self._nominal).tolist(), strict=True))
            model = refit(self.model, values)
            if self._copy is not None:
                predicted = self._compiled_rows(model, problem.states, problem.flat_actions)
            else:
                predicted = self._python_rows(model, problem.states, problem.actions)
            return ((predicted - problem.observed) / scale).ravel()

        def sliced(x: np.ndarray) -> None:
            if stop is not None and stop():
                raise StopIteration  # least_squares returns the point reached, status -2

        x0 = np.clip(self._x, *self._bounds)
        # Differences of 1e-4 (relative) for the Jacobian: a model that rounds a term to
        # float32, as gymnasium's Pendulum does, is flat below 1e-7.
        result = self._least_squares(
            residuals, x0, bounds=self._bounds, method="trf", diff_step=1e-4, xtol=1e-10,
            ftol=1e-10, gtol=1e-10, max_nfev=self.MAX_NFEV - self._spent,
            callback=None if stop is None else sliced,
        )  # fmt: skip
        self._x = result.x
        self._spent += result.nfev
        if result.status == -2 and self._spent < self.MAX_NFEV:
            return None  # stopped: the next slice goes on from here
        std = self._std(result.jac, 2.0 * result.cost, result.fun.size)
        fit = Fit(
            dict(zip(self.names, (result.x * self._nominal).tolist(), strict=True)),
            dict(zip(self.names, (std * np.abs(self._nominal)).tolist(), strict=True)),
            len(problem.actions),
        )
        self.last = fit
        self.fits += 1
        return fit

    def step(self, stop: Callable[[], bool] | None = None) -> Model | None:
        """Fit now if due (or go on with a sliced fit); the refit model if the fit is
        adopted, else None. ``stop``: as :meth:`fit`'s; a fit it stops goes on at the next
        call, on the same transitions."""
        if not self.due:
            return None
        if self._work is None:
            self._work, self._spent = _Problem.of(self.snapshot()), 0
        fit = self._fit(self._work, stop)
        if fit is None:
            return None
        self._work = None
        return self.adopt(fit)

    def adopt(self, fit: Fit) -> Model | None:
        """The model refit to ``fit`` if it is adoptable (it is then the model in use),
        else None."""
        if not self.adoptable(fit):
            self._every = min(2 * self._every, self.WINDOW)
            return None
        self._every = self.EVERY
        self.model = refit(self.model, fit.values)
        self.adoptions += 1
        return self.model

    def adoptable(self, fit: Fit) -> bool:
        """Confident and different from the values in use."""
        used = self.values
        different = False
        for name in self.names:
            value, std, now = fit.values[name], fit.std[name], used[name]
            if not std <= self.CONFIDENT * abs(value):
                return False
            change = abs(value - now)
            if change > self.CHANGE * abs(now) and change > self.SIGNIFICANT * std:
                different = True
        return different

    @staticmethod
    def _std(jac: np.ndarray, rss: float, m: int) -> np.ndarray:
        """Standard deviations of least squares' solution (inf where ``J^T J`` is
        singular: the transitions do not determine the parameter)."""
        n = jac.shape[1]
        if m <= n:
            return np.full(n, math.inf)
        _, sv, vt = np.linalg.svd(jac, full_matrices=False)
        # A Jacobian of differences is singular only up to their second-order terms:
        # Pendulum's m, l and g together give 5e-5 (they enter as two terms), any two of
        # them 0.17-0.32 (relative parameters).
        if sv[0] == 0.0 or sv[-1] <= 1e-3 * sv[0]:
            return np.full(n, math.inf)
        cov = (vt.T / sv**2) @ vt * (rss / (m - n))
        return np.sqrt(np.diag(cov))

    def _compiled_rows(self, model: Model, states: np.ndarray, actions: np.ndarray) -> np.ndarray:
        assert self._copy is not None
        out = np.empty_like(states)
        args = (states, actions, step_params(model), out)
        if self._entry is None:  # the arrays keep their types
            what = f"the estimator's predictions for {model_name(model)}"
            self._entry = _kernels.compiled_entry(self._copy.step_rows, args, what)
        self._entry(*args)
        return out

    @staticmethod
    def _python_rows(model: Model, states: np.ndarray, actions: list[Any]) -> np.ndarray:
        return np.array(
            [
                np.asarray(model.step(s, a)[0], np.float64)
                for s, a in zip(states, actions, strict=True)
            ]
        )
