"""Property tests (hypothesis): bad input is one clear error, never a traceback or a hang."""

from __future__ import annotations

import contextlib
import io
import math

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import plants
from anytime_mcts import ConfigError, PSConfig, SSPConfig
from anytime_mcts.app.cli import build_parser
from anytime_mcts.runtime import RuntimeConfig

NUMBERS = st.one_of(
    st.integers(-10, 10**6),
    st.floats(allow_nan=True, allow_infinity=True),
    st.booleans(),
    st.text(max_size=5),
    st.none(),
)


@pytest.mark.parametrize("config", [SSPConfig, PSConfig, RuntimeConfig])
@settings(max_examples=200, deadline=None)
@given(data=st.data())
def test_any_config_is_built_or_refused_with_one_config_error(config, data):
    names = sorted(config.__dataclass_fields__)
    fields = data.draw(st.dictionaries(st.sampled_from(names), NUMBERS, max_size=4))
    try:
        config(**fields)
    except ConfigError as err:
        text = str(err)
        assert "\n" not in text and " is " in text and "allowed: " in text


NUMERIC_FLAGS = ["--episodes", "--seed", "--max-steps", "--hz", "--tolerance", "--scale",
                 "--first-wait", "--sims-per-step", "--depth", "--tau-max"]  # fmt: skip


@pytest.mark.slow
@settings(max_examples=300, deadline=None)
@given(st.sampled_from(NUMERIC_FLAGS), st.text(min_size=1, max_size=8))
def test_any_number_on_the_command_line_parses_or_is_one_usage_line(flag, value):
    if value.startswith("-") and not value[1:2].isdigit():
        value = "x" + value  # argparse would take it for an option
    err = io.StringIO()
    with contextlib.redirect_stderr(err):
        try:
            args = build_parser().parse_args(["run", flag, value])
        except SystemExit as stop:
            assert stop.code == 2
            lines = err.getvalue().strip().splitlines()
            assert len(lines) == 1 and lines[0].startswith("anytime-mcts run: error: argument")
            return
    parsed = getattr(args, flag[2:].replace("-", "_"))
    assert isinstance(parsed, int | float) and math.isfinite(parsed) and parsed >= 0


OPTION_VALUES = st.one_of(NUMBERS, st.dictionaries(st.text(max_size=3), NUMBERS, max_size=2))


@settings(
    max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow]
)  # fmt: skip
@given(
    st.dictionaries(
        st.sampled_from(["actuator_noise", "params", "max_episode_steps", "model_noise", "push",
                         "sticky", "bogus"]),
        OPTION_VALUES,
        max_size=2,
    )
)  # fmt: skip
def test_any_plant_options_build_a_plant_or_are_one_config_error(options):
    try:
        plant = plants.make("Pendulum-v1", **options)
    except ConfigError as err:
        assert "\n" not in str(err)
        return
    plant.close()


@pytest.mark.parametrize("env_id", ["Pendulum-v", "ALE/Pongg-v5", "", "MountainCar"])
def test_unknown_plants_are_one_config_error(env_id):
    with pytest.raises(ConfigError, match="unknown plant"):
        plants.make(env_id)
