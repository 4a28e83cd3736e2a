"""The ROS-free lockstep rules (path_tracking_mpc.lockstep) after every kind of gap: a node that
stalled and comes back rejoins, whatever order its two inputs' backlogs arrive in, and the plant
takes no command about a car that has moved on."""

from __future__ import annotations

from dataclasses import replace

import pytest

from path_tracking_mpc.lockstep import (
    SUPERSEDED,
    TAKE,
    TOO_OLD,
    UNPUBLISHED,
    ConditionPairing,
    LockstepGate,
    command_verdict,
)
from path_tracking_mpc.measurement import Measurement

TS = 20_000_000  # ns, the shipped mpc.sample_time
M = Measurement(stamp_ns=0, x=1.0, y=2.0, yaw=0.1, vx=20.0, vy=0.1, yaw_rate=0.2, ax=0.0, ay=4.0,
                steering_angle=0.02)


class Controller:
    """What the mpc_controller node does with the gate and the pairing (nodes/mpc_controller.py:
    admit, keep, answer the newest complete stamp), without ROS."""

    def __init__(self, switched: bool = True):
        self.sent: list = []
        self.gate = LockstepGate(self.sent.append)
        self.pairing = ConditionPairing(self.gate, needs_condition=switched)
        self.answered: list[int] = []
        self.verdicts: list[str] = []

    def measurement(self, k: int) -> None:
        m = replace(M, stamp_ns=k * TS)
        verdict = self.gate.admit(m)
        self.verdicts.append(verdict)
        if verdict == LockstepGate.NEW:
            self.pairing.add_measurement(m)
            self._process()

    def condition(self, k: int) -> None:
        if self.pairing.add_condition(k * TS, f"cond{k}"):
            self._process()

    def _process(self) -> None:
        got = self.pairing.take()
        if got is not None:
            m, cond = got
            assert cond is None or cond == f"cond{m.stamp_ns // TS}"   # the condition of that stamp
            self.answered.append(m.stamp_ns // TS)
            self.gate.answered(m.stamp_ns, f"cmd{m.stamp_ns // TS}")


def _in_step(c: Controller, ks, condition_first: bool = False, switched: bool = True) -> None:
    for k in ks:
        if condition_first and switched:
            c.condition(k)
        c.measurement(k)
        if not condition_first and switched:
            c.condition(k)


@pytest.mark.parametrize("condition_first", [False, True])
def test_every_stamp_is_answered_once_whichever_half_comes_first(condition_first):
    c = Controller()
    _in_step(c, range(50), condition_first)
    assert c.answered == list(range(50)) and c.gate.answers == 50


@pytest.mark.parametrize("switched, condition_first", [(True, False), (True, True), (False, False)])
def test_a_stalled_controller_rejoins_live_after_a_jump(switched, condition_first):
    """The reported stall: answered up to k = 199, then the plant ran on 2 s (100 stamps) while
    this node stood still, and its queues were lost; live measurements come from k = 300 on,
    each condition just after (or before) its measurement. It rejoins after resync_count jumped
    stamps and answers every one after, in both modes (before: switched dropped every condition
    more than 1 s after the last answer, so the resynced stamp never had one and the node never
    came back)."""
    c = Controller(switched)
    _in_step(c, range(200), condition_first, switched)
    _in_step(c, range(300, 400), condition_first, switched)
    n = c.gate.resync_count
    assert c.verdicts[200:200 + n - 1] == [LockstepGate.FUTURE] * (n - 1)
    assert c.answered[200:] == list(range(300 + n - 1, 400))
    assert c.gate.resyncs == 1 and c.gate.last_stamp == 399 * TS


def test_after_a_jump_the_stamps_after_the_resync_are_taken_while_its_condition_lags():
    """Conditions three periods late (a slow classifier link) right after the jump: the
    measurements after the resynced one are admitted (in step with it, not with the last answer),
    so each gets answered when its condition comes."""
    c = Controller()
    _in_step(c, range(100))
    n = c.gate.resync_count
    live = list(range(500, 560))
    for i, k in enumerate(live):
        c.measurement(k)
        if i >= 3:
            c.condition(live[i - 3])
    assert c.verdicts[100:] == [LockstepGate.FUTURE] * (n - 1) + [LockstepGate.NEW] * (len(live) - n + 1)
    assert c.answered[100:] == live[n - 1:-3]


@pytest.mark.parametrize("ratio", [1, 3, 10])
def test_a_burst_backlog_with_the_conditions_running_ahead_is_caught_up(ratio):
    """After SIGCONT both queues hold 2 s (100 stamps) and a condition is one message against the
    measurement's three: the conditions run ``ratio`` times ahead of the measurements, far more
    than 1 s past the last answer. Nothing is dropped as far-future, the node ends in step with
    the plant, every answer is for a newer stamp than the one before."""
    c = Controller()
    _in_step(c, range(100))
    backlog = list(range(100, 200))
    conds = iter(backlog)
    for k in backlog:
        for _ in range(ratio):
            nxt = next(conds, None)
            if nxt is not None:
                c.condition(nxt)
        c.measurement(k)
    assert LockstepGate.FUTURE not in c.verdicts
    assert c.answered[-1] == 199 and c.answered == sorted(set(c.answered))
    _in_step(c, range(200, 210))                     # live again
    assert c.answered[-10:] == list(range(200, 210))


def test_a_burst_of_measurements_before_their_conditions_answers_the_newest_first():
    c = Controller()
    _in_step(c, range(10))
    for k in range(10, 60):
        c.measurement(k)                              # 1 s of measurements, no condition yet
    for k in range(10, 60):
        c.condition(k)                                # then their conditions
    assert c.answered[10:] == list(range(10, 60))     # each in turn as its condition completes it
    c2 = Controller()
    _in_step(c2, range(10))
    for k in range(10, 60):
        c2.measurement(k)
    for k in reversed(range(10, 60)):
        c2.condition(k)                               # newest first: the older ones are skipped
    assert c2.answered[10:] == [59]
    assert c2.pairing.pending == {} and c2.pairing.conditions == {}


def test_a_stale_backlog_is_dropped_and_never_answered_twice():
    """Measurements and conditions older than the last answer (a late queue, a replay) touch
    nothing: STALE (or REPEAT for the last one), their conditions not kept."""
    c = Controller()
    _in_step(c, range(100))
    sent = len(c.sent)
    for k in range(50, 99):
        assert not c.pairing.add_condition(k * TS, "old")
        c.measurement(k)
    assert set(c.verdicts[100:]) == {LockstepGate.STALE}
    c.measurement(99)
    assert c.verdicts[-1] == LockstepGate.REPEAT and c.sent[-1] == "cmd99" and len(c.sent) == sent + 1
    assert c.answered == list(range(100)) and c.pairing.conditions == {}


def test_a_condition_far_ahead_waits_for_its_measurement():
    """A condition may come long before its measurement (it is kept for any unanswered stamp);
    the measurement then completes it."""
    c = Controller()
    _in_step(c, range(10))
    c.condition(400)
    assert c.answered[-1] == 9
    for k in range(395, 401):                          # the plant jumped: resync at the 5th
        c.measurement(k)
    assert c.answered[-1] == 400 and c.pairing.conditions == {}


def test_a_flood_of_future_conditions_never_pushes_out_the_one_the_loop_waits_for():
    c = Controller()
    c.pairing.capacity = 50
    _in_step(c, range(5))
    c.condition(5)
    for j in range(200):
        c.pairing.add_condition(10**18 + 2 * j + 1, "junk")
    c.measurement(5)
    assert c.answered[-1] == 5 and len(c.pairing.conditions) <= 50


def test_one_far_future_measurement_moves_nothing():
    """Injected far-future input must not resync the gate or move its reference."""
    c = Controller()
    _in_step(c, range(10))
    c.gate.admit(replace(M, stamp_ns=10**18))
    assert c.gate.newest == 9 * TS
    _in_step(c, range(10, 20))
    assert c.answered == list(range(20))


@pytest.mark.parametrize("stamp, pending, last, want", [
    (10 * TS, 10 * TS, 9 * TS, TAKE),          # the one the plant waits on
    (8 * TS, 10 * TS, 7 * TS, TAKE),           # a recent one (real time, within the age bound)
    (11 * TS, 10 * TS, 9 * TS, UNPUBLISHED),   # no such measurement yet
    (8 * TS, 10 * TS, 9 * TS, SUPERSEDED),     # older than one already taken
    (0, 200 * TS, -1, TOO_OLD),                # a 2 s old backlog command after a stall
    (5 * TS, None, -1, UNPUBLISHED),           # nothing published
])
def test_command_verdict(stamp, pending, last, want):
    assert command_verdict(stamp, pending, last, max_age_ns=25 * TS) == want


def test_a_backlog_after_a_stall_never_reaches_the_plant():
    """The plant waits on k = 300 (it ran on 2 s under its watchdog); the stalled controller's
    backlog answers k = 200..299 in order, then the live stamps: only the recent ones are taken."""
    taken = []
    last = -1
    for k in [*range(200, 300), 300]:
        v = command_verdict(k * TS, 300 * TS, last, max_age_ns=25 * TS)
        if v == TAKE:
            taken.append(k)
            last = k * TS
    assert taken == list(range(275, 301))


def test_gate_starts_over_when_time_jumps_back_further_than_a_backlog():
    """A restarted plant (time back at 0): RESTART, the gate forgets the run and its t=0 is new;
    a stamp only a little older than the last answer stays STALE. The next run's condition that
    comes before its measurement is kept."""
    from path_tracking_mpc.lockstep import ConditionPairing, LockstepGate
    from path_tracking_mpc.measurement import Measurement

    def m(t_ns):
        return Measurement(stamp_ns=t_ns, x=0.0, y=0.0, yaw=0.0, vx=10.0, vy=0.0, yaw_rate=0.0, ax=0.0,
                           ay=0.0, steering_angle=0.0)

    sent = []
    gate = LockstepGate(sent.append)
    pairing = ConditionPairing(gate, needs_condition=True)
    for k in range(1, 301):
        assert gate.admit(m(k * 20_000_000)) == LockstepGate.NEW
        gate.answered(k * 20_000_000, k)
    assert gate.admit(m(299 * 20_000_000)) == LockstepGate.STALE
    assert pairing.add_condition(0, "next run's first") is True
    assert gate.admit(m(0)) == LockstepGate.RESTART
    assert gate.jumped_back == (300 * 20_000_000, 0) and gate.restarts == 1
    assert not gate.is_answered(0) and gate.is_next(20_000_000)
    gate.answered(0, "first")
    assert gate.admit(m(20_000_000)) == LockstepGate.NEW
