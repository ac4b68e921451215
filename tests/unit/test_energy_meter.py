"""The energy meter both the agent and the payload world integrate SYS_STATUS with: whole steps, whatever the
order and rate of the power samples against the step's times."""

import pytest

from mavlink_common.energy import EnergyMeter


def _meter(times, power_w=100.0):
    meter = EnergyMeter()
    for t in times:
        meter.add(t, power_w)
    return meter


def test_samples_at_the_step_times_give_each_step_exactly():
    meter = _meter([k / 10 for k in range(31)])
    assert meter.energy_between(1.0, 2.0) == pytest.approx(100.0)
    assert meter.energy_between(0.0, 3.0) == pytest.approx(300.0)


def test_a_step_closed_before_its_last_power_sample_still_counts_the_whole_step():
    # the step at t = 2.0 is evaluated on the position report of that tick, before the tick's SYS_STATUS
    meter = _meter([k / 10 for k in range(20)])  # up to 1.9
    assert meter.energy_between(1.0, 2.0) == pytest.approx(100.0)


def test_power_reported_less_often_than_the_steps_are_cut_still_counts_every_step():
    meter = _meter([0.0, 0.5, 1.0, 1.5])  # SYS_STATUS at 2 Hz; steps at 0.25, 1.25, 2.25
    assert meter.energy_between(0.25, 1.25) == pytest.approx(100.0)
    assert meter.energy_between(1.25, 2.25) == pytest.approx(100.0)  # the last 0.75 s at the latest power


def test_between_two_samples_the_later_samples_power_is_the_intervals():
    meter = EnergyMeter()
    meter.add(0.0, 100.0)
    meter.add(1.0, 300.0)  # the power of (0, 1]
    assert meter.energy_between(0.0, 0.5) == pytest.approx(150.0)


def test_a_long_gap_is_unknown_energy():
    meter = _meter([0.0, 1.0])
    assert meter.energy_between(0.0, 7.0) is None
    assert meter.energy_between(-1.0, 1.0) is None  # before the history
