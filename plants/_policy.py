"""Planning inside a user's own gymnasium loop: a :class:`~anytime_mcts.runtime.Controller`
that reads its states from the user's environment."""

from __future__ import annotations

from typing import IO, Any

import numpy as np

from anytime_mcts import ConfigError
from anytime_mcts.runtime import Controller, PlannerSpec, RuntimeConfig

from ._gym import GymPlant
from ._registry import make


class EnvController(Controller):
    """A controller for a registered id (or any gymnasium id the generic model covers),
    for a loop that steps its own ``gymnasium`` environment of that id.

    ``reset_env(env, seed)`` after the user's ``env.reset``, then after each ``env.step``
    ``observe_env(env)`` at once and ``act_env(env)`` when the next step comes: each reads
    the true state from ``env.unwrapped`` as the registry does for its own plants, and
    ``reset_env`` and ``act_env`` return the action ready for ``env.step`` (the
    environment's dtype and shape). ``planner`` defaults to SSP-MCTS with the plant's
    planning settings and τ range; ``options`` are the plant's options of
    ``plants.make`` (``params`` and the like describe the plant the model is built for).

    What an environment needs to be planned this way: a registration (``plants.register``)
    or what the generic model needs (a gymnasium id whose ``unwrapped`` has a ``state``
    vector that ``env.step`` advances, see ``docs/plants.md``). ALE games are not: their
    state is the emulator's, which only the project's own plant loop (``Runtime``) reads.
    """

    def __init__(
        self,
        env_id: str,
        planner: PlannerSpec | None = None,
        config: RuntimeConfig | None = None,
        telemetry: IO[str] | None = None,
        **options: Any,
    ) -> None:
        plant = make(env_id, **options)
        if not isinstance(plant, GymPlant):
            plant.close()
            raise ConfigError(
                f"{env_id}: act_env reads a gymnasium environment's state, and this plant's "
                "state is not one (an ALE game's is the emulator's); run it with Runtime"
            )
        self._space = plant.env.action_space
        self._read = plant.state_of
        try:
            super().__init__(plant, planner, config, telemetry)
        finally:
            plant.close()  # the description stays; its own environment is not stepped

    def state_of(self, env: Any) -> Any:
        """The true state of ``env`` (of this controller's id) as the model takes it."""
        return self._read(env.unwrapped)

    def reset_env(self, env: Any, seed: int = 0, time: float | None = None) -> Any:
        """:meth:`reset` from ``env``'s state: the first action, for ``env.step``."""
        return self.env_action(self.reset(self.state_of(env), seed, time))

    def act_env(self, env: Any, time: float | None = None) -> Any:
        """:meth:`act` from ``env``'s state: this step's action, for ``env.step``."""
        return self.env_action(self.act(self.state_of(env), time))

    def observe_env(self, env: Any) -> None:
        """:meth:`observe` from ``env``'s state, right after ``env.step``: the workers
        correct from it a period before the step it starts, as under the runtime's own
        plant loop."""
        self.observe(self.state_of(env))

    def env_action(self, action: Any) -> Any:
        """A controller's action as ``env.step`` takes it."""
        if self._space.shape == ():  # Discrete
            return int(action)
        return np.asarray(action, dtype=self._space.dtype).reshape(self._space.shape)
