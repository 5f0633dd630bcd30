"""Atari 2600 games through ale-py: a sticky gymnasium plant and a private, never sticky
emulator as the planning model.

One base step is ``frame_skip`` frames. Model states are ``bytes``: the emulator's serialized
state followed by its CRC-32 (4 bytes, little endian), so that a worker in another process
can load the plant's state as a correction and any damage to it is caught.
"""

from __future__ import annotations

import zlib
from typing import Any, cast

import ale_py
import gymnasium as gym
import numpy as np

from anytime_mcts import ConfigError, Discrete, ModelError, ModelSpec, StepResult

gym.register_envs(ale_py)
ale_py.ALEInterface.setLoggerMode(ale_py.LoggerMode.Error)  # no banner on every emulator

FRAME_RATE = 60.0  # Atari frames per second of game time
DEFAULT_FRAME_SKIP = 5  # as in the UCT and IW(1) baselines
DEFAULT_MAX_FRAMES = 18_000  # five minutes of play
DEFAULT_STICKY = 0.25  # as in the v5 environments


def save_state(ale: Any) -> bytes:
    """The emulator's current state as a model state."""
    payload = ale.cloneState().serialize()
    return bytes(payload) + zlib.crc32(payload).to_bytes(4, "little")


def _load_state(ale: Any, state: Any) -> None:
    if not isinstance(state, bytes):
        raise ModelError(f"an ALE state is bytes (serialized emulator state), got {type(state)}")
    payload, crc = state[:-4], state[-4:]
    if len(state) < 5 or zlib.crc32(payload).to_bytes(4, "little") != crc:
        raise ModelError(f"corrupted ALE state ({len(state)} bytes): its CRC-32 does not match")
    try:
        decoded = ale_py.ALEState(payload)
    except Exception as err:  # the emulator rejects it with a bare SystemError
        raise ModelError(
            f"corrupted ALE state ({len(state)} bytes): the emulator could not decode it"
        ) from err
    ale.restoreState(decoded)


class AtariModel:
    """A private emulator of ``game`` driven by ``restoreState``/``cloneState``.

    Args:
        game: ALE ROM name (``"pong"``).
        frame_skip: Frames per base step.
        mode, difficulty: Game mode and difficulty, None for the defaults.
    """

    def __init__(
        self, game: str, frame_skip: int = DEFAULT_FRAME_SKIP, mode: int | None = None,
        difficulty: int | None = None,
    ) -> None:  # fmt: skip
        ale = ale_py.ALEInterface()
        ale.setFloat("repeat_action_probability", 0.0)
        ale.setInt("random_seed", 0)
        rom = ale_py.roms.get_rom_path(game)
        if rom is None:
            raise ConfigError(f"ale-py ships no ROM for game {game!r}")
        ale.loadROM(rom)
        if mode is not None:
            ale.setMode(mode)
        if difficulty is not None:
            ale.setDifficulty(difficulty)
        self.ale = ale
        self.game = game
        self.frame_skip = frame_skip
        self._actions = list(ale.getMinimalActionSet())
        self.action_space = Discrete(len(self._actions))
        self._start = ale.cloneState()

    def _act(self, action: Any, steps: int, gamma: float) -> tuple[float, int, bool]:
        a = self._actions[self.action_space.check(action)]
        ale, skip = self.ale, self.frame_skip
        total, disc = 0.0, 1.0
        for t in range(steps):
            r = 0
            for _ in range(skip):
                r += ale.act(a)
            total += disc * r
            disc *= gamma
            if ale.game_over():
                return total, t + 1, True
        return total, steps, False

    def step(self, state: Any, action: Any) -> tuple[bytes, float, bool]:
        state, reward, _, done = self.hold(state, action, 1, 1.0)
        return state, reward, done

    def hold(
        self, state: Any, action: Any, steps: int, gamma: float
    ) -> tuple[bytes, float, int, bool]:
        """Apply ``action`` for ``steps`` base steps: one restore and one clone in all."""
        _load_state(self.ale, state)
        total, ran, done = self._act(action, steps, gamma)
        return save_state(self.ale), total, ran, done

    def rollout(
        self, state: Any, actions: np.ndarray, hold: int, steps: int, gamma: float
    ) -> tuple[float, int]:
        """Random rollout from ``state``: one restore, no clone."""
        _load_state(self.ale, state)
        total, disc, ran = 0.0, 1.0, 0
        for a in actions.tolist():
            k = min(hold, steps - ran)
            if k <= 0:
                break
            r, n, done = self._act(a, k, gamma)
            total += disc * r
            disc *= gamma**n
            ran += n
            if done:
                break
        return total, ran

    def raw_frames(self, frames: int, seed: int = 0) -> int:
        """Emulate ``frames`` frames with random actions, no tree and no cloning (the
        benchmark's reference rate). Returns the frames run."""
        rng = np.random.default_rng(seed)
        ale, actions = self.ale, self._actions
        ale.restoreState(self._start)
        for a in rng.integers(len(actions), size=frames).tolist():
            ale.act(actions[a])
            if ale.game_over():
                ale.restoreState(self._start)
        return frames


def atari_model(game: str, frame_skip: int = DEFAULT_FRAME_SKIP, mode: int | None = None,
                difficulty: int | None = None) -> AtariModel:  # fmt: skip
    return AtariModel(game, frame_skip, mode, difficulty)


class AtariPlant:
    """An ALE game by gymnasium id, one base step = ``frame_skip`` frames.

    Args:
        env_id: ``ALE/<Game>-v5`` (any ALE id gymnasium knows).
        frame_skip: Frames per base step (default 5).
        sticky: Probability that the emulator repeats the previous action on a frame (plant
            only; 0 gives a deterministic plant that the model reproduces exactly).
        max_frames: Episode cap in frames (default 18,000); loss of a life is not terminal.
        full_action_space: All 18 actions instead of the game's minimal set.
    """

    def __init__(
        self,
        env_id: str,
        *,
        frame_skip: int = DEFAULT_FRAME_SKIP,
        sticky: float = DEFAULT_STICKY,
        max_frames: int = DEFAULT_MAX_FRAMES,
        full_action_space: bool = False,
    ) -> None:
        if not (isinstance(frame_skip, int) and frame_skip >= 1):
            raise ConfigError(f"frame_skip is {frame_skip!r}; allowed: an integer >= 1")
        if not 0.0 <= sticky < 1.0:
            raise ConfigError(f"sticky is {sticky!r}; allowed: 0 <= sticky < 1")
        if not (isinstance(max_frames, int) and max_frames >= frame_skip):
            raise ConfigError(f"max_frames is {max_frames!r}; allowed: an integer >= frame_skip")
        if full_action_space:
            raise ConfigError(
                "full_action_space is not supported yet: the model plans over the minimal set"
            )
        spec_kwargs = gym.spec(env_id).kwargs
        self.env: Any = cast(
            Any,
            gym.make(
                env_id,
                frameskip=frame_skip,
                repeat_action_probability=sticky,
                max_num_frames_per_episode=max_frames,
                full_action_space=False,
                obs_type="ram",
            ),
        )
        self.env_id = env_id
        self.game = spec_kwargs["game"]
        self.frame_skip = frame_skip
        self.max_frames = max_frames
        self.sticky = sticky
        self.exact = sticky == 0.0
        self.control_period = frame_skip / FRAME_RATE
        self.tau_range = (1, 8)
        # Emulator states are bytes: no distance to measure drift by.
        self.drift_scale: tuple[float, ...] | None = None
        self.preempt: float | None = None
        self.planning: dict[str, Any] = {"depth": 300 // frame_skip, "gamma": 0.99}
        mode, difficulty = spec_kwargs.get("mode"), spec_kwargs.get("difficulty")
        self.model_spec = ModelSpec(
            "plants.atari:atari_model",
            {"game": self.game, "frame_skip": frame_skip, "mode": mode, "difficulty": difficulty},
        )
        self.python_model_spec = None
        self.action_space = Discrete(int(self.env.action_space.n))
        self._done = True

    @property
    def max_steps(self) -> int:
        """The episode cap in base steps."""
        return self.max_frames // self.frame_skip

    def reset(self, seed: int) -> bytes:
        self.env.reset(seed=seed)
        self._done = False
        return self.state()

    def step(self, action: Any) -> StepResult:
        if self._done:
            raise ModelError(f"{self.env_id}: step after the episode ended; call reset first")
        a = self.action_space.check(action)
        _, reward, terminated, truncated, _ = self.env.step(a)
        self._done = bool(terminated or truncated)
        return StepResult(float(reward), bool(terminated), bool(truncated))

    def state(self) -> bytes:
        return save_state(self.env.unwrapped.ale)

    def close(self) -> None:
        self.env.close()
