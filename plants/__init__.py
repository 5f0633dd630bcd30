"""Plants (gymnasium and ALE environments) and the fast planning models that mirror them."""

from ._gym import GymPlant
from ._policy import EnvController
from ._registry import Registration, SlowModelWarning, make, register, time_scale_defaults
from .atari import AtariModel, AtariPlant
from .classic import mountain_car_model, pendulum_model, pendulum_model_python
from .generic import GymStepModel

__all__ = [
    "AtariModel",
    "AtariPlant",
    "EnvController",
    "GymPlant",
    "GymStepModel",
    "Registration",
    "SlowModelWarning",
    "make",
    "mountain_car_model",
    "pendulum_model",
    "pendulum_model_python",
    "register",
    "time_scale_defaults",
]
