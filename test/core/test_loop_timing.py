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


# --- AnswerWatch: the launcher's unresponsive verdict -------------------------------------------

TS_NS = 20_000_000
CHAIN = ["condition_classifier", "mpc_controller"]


def _realtime_run(watch, seconds, controller_answers_until=None, classifier_alive=True, t0=0.0):
    """1 Hz reports of a real-time run: the plant at 50 Hz; the controller answers (and the plant
    takes its answers) until ``controller_answers_until`` s of wall time."""
    answered, ctrl = 0, 0
    for i in range(int(seconds) + 1):
        wall = t0 + i
        stamp = round(wall / 0.02) * TS_NS
        if controller_answers_until is None or wall < controller_answers_until:
            answered, ctrl = int(wall / 0.02), stamp - TS_NS
        watch.on_plant(answered, stamp, wall)
        if classifier_alive:
            watch.on_node("condition_classifier", stamp, wall + 0.3)
        watch.on_node("mpc_controller", ctrl, wall + 0.6)
    return t0 + seconds


def test_watch_a_healthy_realtime_run_is_never_unresponsive():
    from path_tracking_mpc.loop_timing import AnswerWatch

    w = AnswerWatch(5.0, CHAIN, 0.0, lockstep=False)
    end = _realtime_run(w, 60)
    assert w.unresponsive(end + 0.9) is None and w.silent_for(end + 0.9) < 2.0


def test_watch_names_a_controller_that_is_alive_but_answers_nothing():
    """The reported stall: the controller's /diagnostics keep coming, its last answered stamp
    stays at t = 4 s, the classifier keeps up, the plant takes nothing."""
    from path_tracking_mpc.loop_timing import AnswerWatch

    w = AnswerWatch(5.0, CHAIN, 0.0, lockstep=False)
    _realtime_run(w, 7, controller_answers_until=4.0)   # the last answer taken at 3 s
    assert w.unresponsive(7.9) is None                   # 4.9 s of silence: within the bound
    assert w.unresponsive(8.0) == "mpc_controller"


def test_watch_names_a_stopped_classifier_before_the_controller_that_waits_for_it():
    from path_tracking_mpc.loop_timing import AnswerWatch

    w = AnswerWatch(5.0, CHAIN, 0.0, lockstep=False)
    _realtime_run(w, 10)
    for i in range(11, 20):                # classifier SIGSTOPped at 10.5 s: controller waits
        w.on_plant(int(10 / 0.02), round(i / 0.02) * TS_NS, i)
        w.on_node("mpc_controller", 10 * 50 * TS_NS, i + 0.6)
    assert w.unresponsive(19.0) == "condition_classifier"


def test_watch_lockstep_names_the_node_behind_the_plant_and_a_silent_plant():
    """Lockstep: the plant waits on k and keeps reporting; whoever has not answered k is named,
    even if its /diagnostics still come (alive but stuck)."""
    from path_tracking_mpc.loop_timing import AnswerWatch

    k = 300 * TS_NS
    for stuck, stamps in [("mpc_controller", {"condition_classifier": k, "mpc_controller": k - TS_NS}),
                          ("condition_classifier", {"condition_classifier": k - TS_NS,
                                                    "mpc_controller": k - TS_NS})]:
        w = AnswerWatch(5.0, CHAIN, 0.0, lockstep=True)
        w.on_plant(299, k, 0.5)
        for i in range(1, 8):
            w.on_plant(299, k, float(i))
            for node, s in stamps.items():
                w.on_node(node, s, i + 0.2)
        assert w.unresponsive(4.0) is None and w.unresponsive(5.6) == stuck
    w = AnswerWatch(5.0, ["mpc_controller"], 0.0, lockstep=True)
    w.on_plant(10, 11 * TS_NS, 0.5)
    for i in range(1, 8):
        w.on_node("mpc_controller", 10 * TS_NS, float(i))   # the plant went silent (SIGSTOP)
    assert w.unresponsive(6.0) == "plant_simulator"


def test_watch_a_run_that_finished_unanswered_is_unresponsive():
    """The verdict at the end: the last bound seconds without an answer fail the run even though
    the plant finished (a duration run ends 'completed' under its watchdog)."""
    from path_tracking_mpc.loop_timing import AnswerWatch

    w = AnswerWatch(5.0, ["mpc_controller"], 0.0, lockstep=False)
    _realtime_run(w, 15, controller_answers_until=6.0)
    assert w.unresponsive(15.2) == "mpc_controller"
