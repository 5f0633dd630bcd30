"""The sweeps' settings: the presets of the paper's evaluation and of the model-error panel,
and the cells they expand to."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from ..._errors import ConfigError


@dataclass(frozen=True, slots=True)
class SweepCell:
    """One episode of a sweep.

    ``env`` is the gymnasium id; ``label`` names the plant variant in the results (default:
    the id). ``planner`` names the planner in the results; ``preset`` is the planner it
    runs (default: ``planner``), with ``overrides`` (config fields; ``"tau"`` fixes the hold,
    an integer or ``"max"`` for the plant's longest).
    """

    experiment: str
    env: str
    planner: str
    budget: int  # simulations per base step (0 with the real clock)
    seed: int
    max_steps: int | None = None
    plant_options: dict[str, Any] = field(default_factory=dict)
    overrides: dict[str, Any] = field(default_factory=dict)
    label: str = ""
    preset: str = ""
    clock: str = "sim"
    planners: int = 1  # planning workers (searches merged at each decision)

    @property
    def key(self) -> tuple[str, str, int, int, str]:
        return (self.label or self.env, self.planner, self.budget, self.seed, self.clock)


def row_key(row: dict[str, Any]) -> tuple[str, str, int, int, str]:
    return (row["env"], row["planner"], row["budget"], row["seed"], row.get("clock") or "sim")


@dataclass(frozen=True, slots=True)
class Preset:
    """A sweep's settings. ``seeds`` episodes per (environment, planner, budget)."""

    envs: tuple[str, ...]
    planners: tuple[str, ...]
    budgets: tuple[int, ...]
    seeds: int
    max_steps: int | None = None
    plant_options: dict[str, Any] = field(default_factory=dict)
    overrides: dict[str, Any] = field(default_factory=dict)
    description: str = ""

    def cells(self, experiment: str) -> list[SweepCell]:
        return [
            SweepCell(
                experiment=experiment,
                env=env,
                planner=planner,
                budget=budget,
                seed=seed,
                max_steps=self.max_steps,
                plant_options=dict(self.plant_options),
                overrides=dict(self.overrides),
            )
            for env in self.envs
            for planner in self.planners
            for budget in self.budgets
            for seed in range(self.seeds)
        ]


CONTINUOUS_ENVS = ("Pendulum-v1", "MountainCarContinuous-v0")
ATARI_GAMES = ("Asterix", "BeamRider", "Freeway", "Seaquest", "SpaceInvaders")
ATARI_ENVS = tuple(f"ALE/{g}-v5" for g in ATARI_GAMES)

SWEEP_PRESETS: dict[str, dict[str, Preset]] = {
    "continuous": {
        "smoke": Preset(
            CONTINUOUS_ENVS,
            ("pw", "pw_hoot", "ssp"),
            (5, 20),
            1,
            max_steps=40,
            description="2 budgets, 1 episode cut at 40 steps",
        ),
        "here": Preset(
            CONTINUOUS_ENVS,
            ("pw", "pw_hoot", "ssp"),
            (5, 10, 20, 50, 100, 200, 500),
            100,
            description="7 budgets, 100 full episodes each (about 10 minutes here)",
        ),
        "paper": Preset(
            CONTINUOUS_ENVS,
            ("pw", "pw_hoot", "ssp"),
            (5, 10, 20, 50, 100, 200, 500, 1000),
            500,
            description="8 budgets, 500 full episodes each (the paper's Mountain Car count)",
        ),
    },
    "atari": {
        "smoke": Preset(
            ATARI_ENVS,
            ("ssp", "uct"),
            (4,),
            1,
            max_steps=20,
            plant_options={"max_frames": 100},
            overrides={"depth": 10},
            description="4 simulations per step, depth 50 frames, 100 frames",
        ),
        "here": Preset(
            ATARI_ENVS,
            ("ssp", "uct"),
            (20,),
            5,
            plant_options={"max_frames": 3000},
            overrides={"depth": 20},
            description="20 simulations per step, depth 100 frames, episodes cut "
            "at 3,000 frames, 5 episodes per game (about 40 minutes here)",
        ),
        "paper": Preset(
            ATARI_ENVS,
            ("ssp", "uct"),
            (500,),
            10,
            plant_options={"max_frames": 18_000},
            overrides={"depth": 60},
            description="500 simulations per step, depth 300 frames, 18,000-frame "
            "episodes, 10 episodes per game",
        ),
    },
}


@dataclass(frozen=True, slots=True)
class RobustPlant:
    """A plant of the model-error panel: ``env`` made with ``options``, planned at
    ``budget`` simulations a step (simulated clock) with ``overrides`` of its planner."""

    label: str
    env: str
    options: dict[str, Any] = field(default_factory=dict)
    budget: int = 100
    overrides: dict[str, Any] = field(default_factory=dict)


@dataclass(frozen=True, slots=True)
class RobustPlanner:
    """A planner row of the panel: ``preset`` with ``overrides``. ``model_noise`` plans
    with the plant's own noise (a stochastic model: its actuator noise, or the ALE's sticky
    actions), on the plants that have it; ``adapt`` fits the model's parameters to the
    plant as it runs (``RuntimeConfig.adapt`` "auto"), on the plants whose models declare
    parameters (all but the ALE's); ``oracle`` plans on the plant's true parameters (the
    ceiling of adapting), on the plants with other parameters. Every other row plans on the
    model as built, adapting nothing. ``tau`` fixes the hold (an integer, or "max")."""

    label: str
    preset: str
    adapt: bool = False
    oracle: bool = False
    model_noise: bool = False
    tau: int | str | None = None

    def runs_on(self, plant: RobustPlant) -> bool:
        atari = plant.env.startswith("ALE/")
        if self.model_noise and not (plant.options.get("actuator_noise") or atari):
            return False  # ALE: sticky 0.25 by default
        return not ((self.adapt and atari) or (self.oracle and "params" not in plant.options))

    def overrides(self) -> dict[str, Any]:
        """The cell's overrides of this row (``run_cell`` reads them)."""
        over: dict[str, Any] = {}
        if self.adapt:
            over["adapt"] = True
        if self.oracle:
            over["oracle"] = True
        if self.tau is not None:
            over["tau"] = self.tau
        return over


@dataclass(frozen=True, slots=True)
class RobustPreset:
    """How much of the panel a preset runs: episodes per row in each clock (an ALE plant's
    apart), a cap on an episode's steps, and how many of :data:`ROBUST_PLANTS` (the first
    ones) also run with the real clock."""

    sim_episodes: int
    real_episodes: int
    atari_sim_episodes: int
    atari_real_episodes: int
    max_steps: int | None
    real_plants: int


ROBUST_PLANTS: tuple[RobustPlant, ...] = (
    RobustPlant("Pendulum-v1", "Pendulum-v1"),
    RobustPlant("Pendulum-v1 noise 0.2", "Pendulum-v1", {"actuator_noise": 0.2}),
    RobustPlant("Pendulum-v1 noise 0.5", "Pendulum-v1", {"actuator_noise": 0.5}),
    RobustPlant("Pendulum-v1 m=1.3", "Pendulum-v1", {"params": {"m": 1.3}}),
    RobustPlant("Pendulum-v1 g=12", "Pendulum-v1", {"params": {"g": 12.0}}),
    RobustPlant("MountainCarContinuous-v0", "MountainCarContinuous-v0"),
    RobustPlant(
        "MountainCarContinuous-v0 noise 0.3", "MountainCarContinuous-v0",
        {"actuator_noise": 0.3},
    ),
    RobustPlant(
        "MountainCarContinuous-v0 power=0.0012", "MountainCarContinuous-v0",
        {"params": {"power": 0.0012}},
    ),
    # MuJoCo's models step in Python: 20 simulations per step. The masses are the model's
    # 4.2 (pole2) and 0.0356 (each arm link) made 5.0 and 2.8 times heavier.
    RobustPlant(
        "InvertedDoublePendulum-v5 pole2=5.0", "InvertedDoublePendulum-v5",
        {"params": {"body_mass:pole2": 5.0}}, budget=20,
    ),
    RobustPlant(
        "Reacher-v5 arms x2.8", "Reacher-v5",
        {"params": {"body_mass:body0": 0.0997, "body_mass:body1": 0.0997}}, budget=20,
    ),
    # The emulator is the model: 20 simulations per step of depth 100 frames, as the Atari
    # here preset, so that a row takes minutes rather than hours here.
    RobustPlant(
        "ALE/Pong-v5 sticky 0.25", "ALE/Pong-v5", {"max_frames": 1000}, budget=20,
        overrides={"depth": 20},
    ),
)  # fmt: skip
ROBUST_PLANNERS: tuple[RobustPlanner, ...] = (
    RobustPlanner("ssp", "ssp"),
    RobustPlanner("ssp adapt", "ssp", adapt=True),
    RobustPlanner("oracle", "ssp", oracle=True),
    RobustPlanner("ssp noise model", "ssp", model_noise=True),
    RobustPlanner("ssp tau=1", "ssp", tau=1),
    RobustPlanner("ssp tau=3", "ssp", tau=3),
    RobustPlanner("ssp tau=max", "ssp", tau="max"),
    RobustPlanner("pw_hoot", "pw_hoot"),
    RobustPlanner("ps", "ps"),
)
ROBUST_PRESETS: dict[str, RobustPreset] = {
    "smoke": RobustPreset(1, 1, 1, 1, 12, 1),
    "here": RobustPreset(20, 10, 5, 2, None, len(ROBUST_PLANTS)),
}


def robustness_cells(name: str) -> list[SweepCell]:
    """The model-error panel: every plant variant x planner x clock."""
    if name not in ROBUST_PRESETS:
        raise ConfigError(f"unknown preset robustness/{name}; allowed: smoke, here")
    preset = ROBUST_PRESETS[name]
    cells = []
    for clock in ("sim", "real"):
        panel = ROBUST_PLANTS if clock == "sim" else ROBUST_PLANTS[: preset.real_plants]
        for plant in panel:
            atari = plant.env.startswith("ALE/")
            if clock == "sim":
                n = preset.atari_sim_episodes if atari else preset.sim_episodes
            else:
                n = preset.atari_real_episodes if atari else preset.real_episodes
            for row in ROBUST_PLANNERS:
                if not row.runs_on(plant):
                    continue
                options = dict(plant.options)
                if row.model_noise:
                    options["model_noise"] = True
                over = row.overrides()
                overrides = {**plant.overrides, **over} if row.preset != "ps" else over
                cells += [
                    SweepCell(
                        experiment="robustness", env=plant.env, planner=row.label,
                        budget=plant.budget if clock == "sim" else 0, seed=seed,
                        max_steps=preset.max_steps, plant_options=options,
                        overrides=overrides, label=plant.label, preset=row.preset,
                        clock=clock,
                    )
                    for seed in range(n)
                ]  # fmt: skip
    return cells


def sweep_preset(experiment: str, name: str) -> Preset:
    if experiment == "robustness":
        robustness_cells(name)  # validates the name
        preset = ROBUST_PRESETS[name]
        return Preset(
            envs=tuple(dict.fromkeys(p.label for p in ROBUST_PLANTS)),
            planners=tuple(p.label for p in ROBUST_PLANNERS),
            budgets=(0,),
            seeds=0,
            description=f"model-error panel, {preset.sim_episodes} simulated and "
            f"{preset.real_episodes} real-clock episodes per row",
        )
    try:
        return SWEEP_PRESETS[experiment][name]
    except KeyError:
        known = ", ".join(SWEEP_PRESETS.get(experiment, {}))
        raise ConfigError(f"unknown preset {experiment}/{name}; allowed: {known}") from None


# -- one cell ------------------------------------------------------------------------------
