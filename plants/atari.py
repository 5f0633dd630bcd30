"""Atari 2600 games through ale-py: a sticky gymnasium plant and a private emulator as the
planning model, nominal (never sticky) or stochastic (sticky, drawn from the planner's
random stream).

One base step is ``frame_skip`` frames. Model states are ``bytes``: the emulator's serialized
state, the last action applied (one byte: its index in the minimal action set, which a
sticky frame repeats), then the CRC-32 of both (4 bytes, little endian), so that a worker in
another process can load the plant's state as a correction and any damage to it is caught.
"""

from __future__ import annotations

import zlib
from typing import Any, cast

import ale_py
import gymnasium as gym
import numpy as np

from anytime_mcts import ConfigError, Discrete, ModelError, ModelSpec, StepResult, uniforms

gym.register_envs(ale_py)
ale_py.ALEInterface.setLoggerMode(ale_py.LoggerMode.Error)  # no banner on every emulator

FRAME_RATE = 60.0  # Atari frames per second of game time
DEFAULT_FRAME_SKIP = 5  # as in the UCT and IW(1) baselines
DEFAULT_MAX_FRAMES = 18_000  # five minutes of play
DEFAULT_STICKY = 0.25  # as in the v5 environments


def save_state(ale: Any, last_action: int) -> bytes:
    """The emulator's current state and the last action applied (a minimal-set index) as a
    model state."""
    payload = bytes(ale.cloneState().serialize()) + bytes([last_action])
    return payload + zlib.crc32(payload).to_bytes(4, "little")


def _load_state(ale: Any, state: Any) -> int:
    """Restore ``state`` into ``ale``; returns its last action applied."""
    if not isinstance(state, bytes):
        raise ModelError(f"an ALE state is bytes (serialized emulator state), got {type(state)}")
    payload, crc = state[:-4], state[-4:]
    if len(state) < 6 or zlib.crc32(payload).to_bytes(4, "little") != crc:
        raise ModelError(f"corrupted ALE state ({len(state)} bytes): its CRC-32 does not match")
    try:
        decoded = ale_py.ALEState(payload[:-1])
    except Exception as err:  # the emulator rejects it with a bare SystemError
        raise ModelError(
            f"corrupted ALE state ({len(state)} bytes): the emulator could not decode it"
        ) from err
    ale.restoreState(decoded)
    return payload[-1]


class AtariModel:
    """A private emulator of ``game`` driven by ``restoreState``/``cloneState``.

    Args:
        game: ALE ROM name (``"pong"``).
        frame_skip: Frames per base step.
        mode, difficulty: Game mode and difficulty, None for the defaults.
        sticky: > 0 makes the model stochastic as the v5 plant is: given the planner's
            random stream (``rng``), each frame repeats the last action applied with this
            probability. Without ``rng`` it predicts the nominal, never sticky, game.
    """

    def __init__(
        self, game: str, frame_skip: int = DEFAULT_FRAME_SKIP, mode: int | None = None,
        difficulty: int | None = None, sticky: float = 0.0,
    ) -> None:  # fmt: skip
        if not 0.0 <= sticky < 1.0:
            raise ConfigError(f"sticky is {sticky!r}; allowed: 0 <= sticky < 1")
        self.sticky = float(sticky)
        self.stochastic = sticky > 0.0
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

    def _restore(self, state: Any) -> int:
        last = _load_state(self.ale, state)
        if last >= len(self._actions):
            raise ModelError(
                f"an ALE state's last action is {last}; allowed: 0..{len(self._actions) - 1}"
            )
        return last

    def _act(
        self, action: Any, last: int, steps: int, gamma: float, rng: np.ndarray | None
    ) -> tuple[float, int, bool, int]:
        """(discounted reward, steps run, game over, last action applied) of holding
        ``action`` after ``last``; sticky frames when ``rng`` is given."""
        index = self.action_space.check(action)
        ale, skip, actions = self.ale, self.frame_skip, self._actions
        sticks = None
        if rng is not None and self.stochastic:
            sticks = (uniforms(rng, steps * skip) < self.sticky).tolist()
        total, disc = 0.0, 1.0
        for t in range(steps):
            r = 0
            for f in range(skip):
                if sticks is None or not sticks[t * skip + f]:
                    last = index
                r += ale.act(actions[last])
            total += disc * r
            disc *= gamma
            if ale.game_over():
                return total, t + 1, True, last
        return total, steps, False, last

    def step(
        self, state: Any, action: Any, rng: np.ndarray | None = None
    ) -> tuple[bytes, float, bool]:
        state, reward, _, done = self.hold(state, action, 1, 1.0, rng)
        return state, reward, done

    def hold(
        self, state: Any, action: Any, steps: int, gamma: float, rng: np.ndarray | None = None
    ) -> tuple[bytes, float, int, bool]:
        """Apply ``action`` for ``steps`` base steps: one restore and one clone in all."""
        last = self._restore(state)
        total, ran, done, last = self._act(action, last, steps, gamma, rng)
        return save_state(self.ale, last), total, ran, done

    def rollout(
        self, state: Any, actions: np.ndarray, hold: int, steps: int, gamma: float,
        rng: np.ndarray | None = None,
    ) -> tuple[float, int]:  # fmt: skip
        """Random rollout from ``state``: one restore, no clone."""
        last = self._restore(state)
        total, disc, ran = 0.0, 1.0, 0
        for a in actions.tolist():
            k = min(hold, steps - ran)
            if k <= 0:
                break
            r, n, done, last = self._act(a, last, k, gamma, rng)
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
                difficulty: int | None = None, sticky: float = 0.0) -> AtariModel:  # fmt: skip
    return AtariModel(game, frame_skip, mode, difficulty, sticky)


class AtariPlant:
    """An ALE game by gymnasium id, one base step = ``frame_skip`` frames.

    Args:
        env_id: ``ALE/<Game>-v5`` (any ALE id gymnasium knows).
        frame_skip: Frames per base step (default 5).
        sticky: Probability that the emulator repeats the previous action on a frame (0
            gives a deterministic plant that the model reproduces exactly).
        model_noise: Hand the stickiness to the planning model, so that the planner plans
            with it (a stochastic model, see :class:`AtariModel`); by default the model is
            the nominal, never sticky, game.
        max_frames: Episode cap in frames (default 18,000); loss of a life is not terminal.
        full_action_space: All 18 actions instead of the game's minimal set.
    """

    def __init__(
        self,
        env_id: str,
        *,
        frame_skip: int = DEFAULT_FRAME_SKIP,
        sticky: float = DEFAULT_STICKY,
        model_noise: bool = False,
        max_frames: int = DEFAULT_MAX_FRAMES,
        full_action_space: bool = False,
    ) -> None:
        if not (isinstance(frame_skip, int) and frame_skip >= 1):
            raise ConfigError(f"frame_skip is {frame_skip!r}; allowed: an integer >= 1")
        if not 0.0 <= sticky < 1.0:
            raise ConfigError(f"sticky is {sticky!r}; allowed: 0 <= sticky < 1")
        if not isinstance(model_noise, bool) or (model_noise and sticky == 0.0):
            raise ConfigError(
                f"model_noise is {model_noise!r}; allowed: true (with sticky > 0) or false"
            )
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
            {"game": self.game, "frame_skip": frame_skip, "mode": mode, "difficulty": difficulty}
            | ({"sticky": sticky} if model_noise else {}),
        )
        self.python_model_spec = None
        self.action_space = Discrete(int(self.env.action_space.n))
        self._done = True
        self._last = 0

    @property
    def max_steps(self) -> int:
        """The episode cap in base steps."""
        return self.max_frames // self.frame_skip

    def reset(self, seed: int) -> bytes:
        self.env.reset(seed=seed)
        self._done = False
        self._last = 0  # the emulator starts from NOOP, the minimal set's first action
        return self.state()

    def step(self, action: Any) -> StepResult:
        if self._done:
            raise ModelError(f"{self.env_id}: step after the episode ended; call reset first")
        a = self.action_space.check(action)
        _, reward, terminated, truncated, _ = self.env.step(a)
        # The action commanded, as the last applied: it differs only when every frame of
        # the step stuck (sticky ** frame_skip, 0.1% at the defaults).
        self._last = a
        self._done = bool(terminated or truncated)
        return StepResult(float(reward), bool(terminated), bool(truncated))

    def state(self) -> bytes:
        return save_state(self.env.unwrapped.ale, self._last)

    def close(self) -> None:
        self.env.close()
