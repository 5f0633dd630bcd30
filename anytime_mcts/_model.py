"""What the planner needs of a world: step a state with an action, get reward and termination."""

from __future__ import annotations

from typing import Any, Protocol, runtime_checkable

import numpy as np

from ._spaces import ActionSpace


@runtime_checkable
class Model(Protocol):
    """A planning model: deterministic, state in and state out.

    ``step`` must not change the state it is given. Actions are floats for a :class:`Box` and
    integers for :class:`Discrete`. Any Python object can be a state.

    Two optional methods let a model whose states are costly to load and save (an emulator)
    do many steps per load; the planner uses them when present:

    - ``hold(state, action, steps, gamma) -> (state, discounted reward, steps run,
      terminated)``: apply one action for ``steps`` base steps, stopping at termination.
    - ``rollout(state, actions, hold, steps, gamma) -> (discounted return, steps run)``: apply
      ``actions`` in turn, each for ``hold`` base steps, ``steps`` in all or until termination.
    """

    @property
    def action_space(self) -> ActionSpace: ...

    def step(self, state: Any, action: Any) -> tuple[Any, float, bool]:
        """The next state, the reward of this base step and whether the episode terminated."""
        ...


@runtime_checkable
class CompiledModel(Model, Protocol):
    """A model whose state is a float64 vector and whose step is also a numba kernel.

    ``step_kernel(state, action, out) -> (reward, terminated)`` is an ``@numba.njit`` function
    writing the next state into ``out`` (which may be ``state`` itself); the action is a
    float64 (the action index for discrete spaces). The planner then runs whole simulations
    in compiled code.
    """

    @property
    def state_dim(self) -> int: ...

    @property
    def step_kernel(self) -> Any: ...


def same_state(a: Any, b: Any, tolerance: float = 0.0) -> bool:
    """Equal model states; float vectors may differ by ``tolerance`` (max absolute)."""
    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        a, b = np.asarray(a), np.asarray(b)
        if a.shape != b.shape:
            return False
        if tolerance > 0.0:
            return bool(np.max(np.abs(a - b), initial=0.0) <= tolerance)
        return bool(np.array_equal(a, b))
    return bool(a == b)
