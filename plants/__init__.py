"""Plants (gymnasium environments) and the fast planning models that mirror them."""

from ._gym import GymPlant, make
from .classic import mountain_car_model, pendulum_model

__all__ = ["GymPlant", "make", "mountain_car_model", "pendulum_model"]
