"""Clocks that gate the search: simulated (counts simulations) and real (monotonic wall time).

Standard library only. No other code in the project reads wall time.
"""

from ._clocks import Clock, RealClock, SimulatedClock

__all__ = ["Clock", "RealClock", "SimulatedClock"]
