"""Deadline bookkeeping of the control loop (loop_timing.py), by hand."""

import pytest

from path_tracking_mpc.loop_timing import CommandTiming


def test_latency_deadline_and_drops_counted_once():
    t = CommandTiming(0.02)
    t.on_published(0, 10.000)
    t.on_published(0, 10.500)                 # a resend keeps the first time
    assert t.on_command(0, 10.005) == pytest.approx(0.005)
    assert t.on_command(0, 10.006) is None    # a repeat of an answered stamp
    t.on_step_past(0)                          # answered in time: no miss
    t.on_published(20, 10.020)
    t.on_step_past(20)                         # stepped on without its command: a miss
    assert t.on_command(20, 10.045) == pytest.approx(0.025)  # late arrival, not counted twice
    t.on_published(40, 10.040)
    assert t.on_command(40, 10.070) == pytest.approx(0.030)  # later than its period: a miss
    t.on_published(60, 10.060)                 # never answered: dropped
    t.on_published(80, 10.080)                 # the final measurement ends the run: not dropped
    t.finish(last_stamp_ns=80)
    s = t.summary()
    assert s == {"published": 5, "answered": 3, "deadline_misses": 2, "max_latency_ms": pytest.approx(30.0),
                 "dropped": 1, "max_publish_lateness_ms": 0.0, "misses_after_late_publish": 0}
    assert t.on_command(999, 11.0) is None     # a command for a stamp we never sent


def test_a_late_tick_is_a_miss_of_the_plant_not_of_the_controller():
    """Real time: tick 1 was due at 10.020 but the plant published at 10.034 (its own process held
    off): the command 5 ms later still misses tick 2 at 10.040. It counts as a deadline miss (the
    plant applied the previous command) and as one after a late publication."""
    t = CommandTiming(0.02)
    t.on_published(0, 10.001, scheduled=10.000)
    t.on_command(0, 10.003)
    t.on_published(20, 10.034, scheduled=10.020)
    t.on_step_past(20)                          # tick 2 at 10.040: unanswered
    assert t.on_command(20, 10.039 + 0.002) == pytest.approx(0.007)
    t.on_published(40, 10.041, scheduled=10.040)
    t.on_step_past(40)                          # a slow controller: a miss, not the plant's
    t.on_command(40, 10.075)
    s = t.summary()
    assert s["deadline_misses"] == 2
    assert s["misses_after_late_publish"] == 1
    assert s["max_publish_lateness_ms"] == pytest.approx(14.0)
    assert s["max_latency_ms"] == pytest.approx(34.0)
