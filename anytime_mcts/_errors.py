"""One hierarchy of domain errors; messages say what was given and what is allowed."""


class AnytimeMCTSError(Exception):
    """Base class of every error this project raises on purpose."""


class ConfigError(AnytimeMCTSError, ValueError):
    """A configuration value is outside what the planner or runtime can work with."""


class ModelError(AnytimeMCTSError, ValueError):
    """A model or plant was given a state or action it cannot take."""


class StateError(AnytimeMCTSError, RuntimeError):
    """A call was made in the wrong order for the object's state (``act`` before ``reset``
    or after ``close``): nothing in the configuration is wrong."""


class PlannerStateError(StateError):
    """A planner call was made in the wrong order (for example decide before reset, or a
    second ``advance`` of one decision)."""


class TelemetryError(AnytimeMCTSError, RuntimeError):
    """The telemetry file refused a write (a full disk, a closed pipe): the run stops."""
