from __future__ import annotations

import pytest

from clocks import Clock, RealClock, SimulatedClock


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
    with pytest.raises(ValueError, match="scale is 0; allowed: a number > 0"):
        RealClock(scale=0)
