from __future__ import annotations

import time

import pytest
from contracts import ClockContract

from clocks import Clock, RealClock, SimulatedClock


class TestSimulatedClock(ClockContract):
    def make(self) -> SimulatedClock:
        return SimulatedClock(sims_per_unit=1000)

    def advance(self, clock: SimulatedClock, seconds: float) -> None:
        clock.charge(round(seconds * clock.sims_per_unit))


class TestRealClock(ClockContract):
    def make(self) -> RealClock:
        return RealClock(scale=2.0)

    def advance(self, clock: RealClock, seconds: float) -> None:
        time.sleep(seconds / clock.scale)


def test_simulated_clock_advances_only_with_simulations():
    clock = SimulatedClock(sims_per_unit=100)
    assert isinstance(clock, Clock)
    assert clock.now() == 0.0
    clock.charge(50)
    assert clock.now() == 0.5
    assert not clock.expired(0.51)
    clock.charge(1)
    assert clock.expired(0.51)
    with pytest.raises(ValueError, match="time can't go backwards"):
        clock.charge(-1)


def test_real_clock_is_monotonic_and_scaled():
    slow = RealClock(scale=0.25)
    a = slow.now()
    b = slow.now()
    assert 0.0 <= a <= b
    # Plant seconds are wall seconds times the scale, from the origin.
    for scale in (0.25, 4.0):
        clock = RealClock(scale=scale, origin=time.monotonic() - 2.0)
        assert 2.0 * scale <= clock.now() < 2.1 * scale
        assert clock.wall_time(clock.now()) == pytest.approx(time.monotonic(), abs=0.05)
    with pytest.raises(ValueError, match="scale is 0; allowed: a number > 0"):
        RealClock(scale=0)
