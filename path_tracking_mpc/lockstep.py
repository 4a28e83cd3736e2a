"""The lockstep rules of the loop, ROS-free: which stamp a node answers, which condition goes with
which measurement, which command the plant may take.

:class:`LockstepGate` answers every measurement stamp once, in order; :class:`ConditionPairing`
holds the controller's admitted measurements and the classifier's conditions until both halves
of a stamp are there; :func:`command_verdict` is the plant's rule for a command. The ROS nodes
(:mod:`path_tracking_mpc.ros.lockstep`) only feed them, so every gap (a stall, a burst, a stale
backlog, a late condition) is tested here without DDS.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from .measurement import Measurement


class LockstepGate:
    """Answers every measurement stamp exactly once, in stamp order.

    :meth:`admit` says what to do with a measurement: :data:`NEW` (a new, finite stamp: compute
    the answer, then :meth:`answered`), :data:`REPEAT` (the last answered stamp again, a plant
    resend: the cached answer has been republished through ``publish``), :data:`STALE` (older
    than the last answer: dropped), :data:`RESTART` (more than ``max_stamp_jump_ns`` before the
    newest stamp: a new run; the gate started over, treat it as new after resetting the node),
    :data:`FUTURE` (more than ``max_stamp_jump_ns`` after the
    newest stamp admitted: dropped) or :data:`NON_FINITE` (rejected). The counters feed the
    node's /diagnostics.

    Rejected input never moves the gate: its safe answer goes out through
    :meth:`answer_rejected`, so a bad message with a far-future stamp cannot make every real
    stamp after it look stale (a lockstep loop would stall on it). A jump is accepted again once
    ``resync_count`` measurements in a row jumped and kept in step among themselves (each within
    ``max_stamp_jump_ns`` of the previous one): a plant that really moved on, e.g. after this
    node stalled for a while in real time; one injected message cannot do that.

    "In step" is measured from :attr:`newest` (the newest stamp admitted), not from the last
    answer: a node that admitted a stamp it cannot answer yet (the controller waiting for that
    stamp's condition) must take the next ones too, or it would never rejoin after a jump.
    """

    NEW, REPEAT, STALE, FUTURE, NON_FINITE = "new", "repeat", "stale", "future", "non-finite"
    #: a plausible stamp more than ``max_stamp_jump_ns`` before the newest admitted one: a new run
    #: (a restarted plant, its time back at 0); the gate started over and admitted it as new
    RESTART = "restart"

    def __init__(self, publish: Callable[[Any], None], max_stamp_jump_ns: int = 1_000_000_000,
                 resync_count: int = 5):
        self.publish = publish
        self.max_stamp_jump_ns = int(max_stamp_jump_ns)
        self.resync_count = int(resync_count)
        self.last_stamp: int | None = None
        self.newest: int | None = None   # the newest stamp admitted NEW (answered or not)
        self.cached: Any = None
        self.answers = 0
        self.repeats = 0
        self.stale = 0
        self.future = 0
        self.rejected = 0
        self.resyncs = 0
        self.restarts = 0
        self.jumped_back: tuple[int, int] | None = None   # (from, to) stamps of the last RESTART
        self._jumps: list[int] = []   # consecutive stamps that jumped (resync)

    def reset(self) -> None:
        """Forget the run (a new one starts: a restarted plant, a reset on request); the
        counters stay."""
        self.last_stamp = self.newest = self.cached = None
        self._jumps.clear()

    def is_answered(self, stamp_ns: int) -> bool:
        """True for a stamp at or before the last answered one."""
        return self.last_stamp is not None and stamp_ns <= self.last_stamp

    def is_jump_back(self, stamp_ns: int) -> bool:
        """True for a stamp more than ``max_stamp_jump_ns`` before the newest admitted one."""
        return self.newest is not None and self.newest - stamp_ns > self.max_stamp_jump_ns

    def is_next(self, stamp_ns: int) -> bool:
        """True for a stamp the plant could be waiting on: not answered yet, and not more than
        ``max_stamp_jump_ns`` after the newest admitted stamp. Only such stamps get a safe answer."""
        ref = self.newest if self.newest is not None else self.last_stamp
        return not self.is_answered(stamp_ns) and (ref is None or stamp_ns - ref <= self.max_stamp_jump_ns)

    def admit(self, m: Measurement) -> str:
        stamp = m.stamp_ns
        if self.is_jump_back(stamp) and m.implausible_field() is None:
            # time went back further than any backlog: a new run, not a late message of this one
            self.jumped_back = (self.newest, stamp)
            self.reset()
            self.restarts += 1
            self.newest = stamp
            return self.RESTART
        if self.is_answered(stamp):
            if stamp == self.last_stamp:
                self.repeats += 1
                if self.cached is not None:
                    self.publish(self.cached)
                return self.REPEAT
            self.stale += 1
            return self.STALE
        plausible = m.implausible_field() is None
        if not self.is_next(stamp):
            if not (plausible and self._jumps and 0 < stamp - self._jumps[-1] <= self.max_stamp_jump_ns):
                self._jumps.clear()
            if plausible:
                self._jumps.append(stamp)
            if len(self._jumps) < self.resync_count:
                self.future += 1
                return self.FUTURE
            self.resyncs += 1
        self._jumps.clear()
        if not plausible:  # non-finite or absurd: never acted upon
            self.rejected += 1
            return self.NON_FINITE
        self.newest = stamp if self.newest is None else max(self.newest, stamp)
        return self.NEW

    def answered(self, stamp_ns: int, msg: Any) -> None:
        """Record (and publish) the answer to ``stamp_ns``."""
        self.last_stamp = stamp_ns
        self.newest = stamp_ns if self.newest is None else max(self.newest, stamp_ns)
        self.cached = msg
        self.answers += 1
        self.publish(msg)

    def answer_rejected(self, msg: Any) -> None:
        """Publish the answer to rejected input (the safe command) without moving the gate."""
        self.publish(msg)


class ConditionPairing:
    """The controller's measurements admitted NEW and the conditions that go with them, by stamp.

    A condition is kept for any stamp not answered yet, whether its measurement came already or
    not: after a stall the two topics' backlogs arrive interleaved (three sensor messages make a
    measurement, one message a condition), so a condition may be far ahead of the last answer
    and must still be there when its measurement completes. :meth:`take` hands out the newest
    stamp that has both halves (``needs_condition`` False: the newest measurement) and forgets
    everything at or before it. Both stores are bounded by ``capacity``: measurements drop the
    longest-waiting, conditions the largest stamp (a flood of far-future junk goes first, the
    real condition the loop waits for stays)."""

    def __init__(self, gate: LockstepGate, needs_condition: bool, capacity: int = 1000):
        self.gate = gate
        self.needs_condition = needs_condition
        self.capacity = int(capacity)
        self.pending: dict[int, Measurement] = {}
        self.conditions: dict[int, Any] = {}

    def add_measurement(self, m: Measurement) -> None:
        """A measurement :meth:`LockstepGate.admit` called NEW."""
        self.pending[m.stamp_ns] = m
        while len(self.pending) > self.capacity:  # no condition comes (a dead classifier)
            del self.pending[next(iter(self.pending))]

    def add_condition(self, stamp_ns: int, cond: Any) -> bool:
        """Keep ``cond`` for ``stamp_ns``; False (dropped) when that stamp is answered already
        (unless it jumped back: the next run's, come before its measurement)."""
        if self.gate.is_answered(stamp_ns) and not self.gate.is_jump_back(stamp_ns):
            return False
        self.conditions[stamp_ns] = cond
        while len(self.conditions) > self.capacity:
            del self.conditions[max(self.conditions)]
        return stamp_ns in self.conditions

    def has_condition(self, stamp_ns: int) -> bool:
        return stamp_ns in self.conditions

    def discard(self, stamp_ns: int) -> None:
        """``stamp_ns`` got the safe answer: not to be computed."""
        self.pending.pop(stamp_ns, None)

    def ready(self) -> int | None:
        """The stamp :meth:`take` would hand out (None: nothing complete)."""
        if self.needs_condition:
            return max((s for s in self.pending if s in self.conditions), default=None)
        return max(self.pending, default=None)

    def take(self) -> tuple[Measurement, Any] | None:
        """``(measurement, condition or None)`` of the newest complete stamp, and everything at or
        before that stamp forgotten (older ones are skipped; newer ones wait for theirs)."""
        stamp = self.ready()
        if stamp is None:
            return None
        m, cond = self.pending[stamp], self.conditions.get(stamp)
        for s in [s for s in self.pending if s <= stamp]:
            del self.pending[s]
        for s in [s for s in self.conditions if s <= stamp]:
            del self.conditions[s]
        return m, cond


#: what the plant does with a command (:func:`command_verdict`)
TAKE, UNPUBLISHED, SUPERSEDED, TOO_OLD = "take", "unpublished", "superseded", "too old"


def command_verdict(stamp_ns: int, pending_ns: int | None, last_taken_ns: int, max_age_ns: int) -> str:
    """The plant's rule for a command answering measurement ``stamp_ns`` while it waits on
    ``pending_ns``: :data:`UNPUBLISHED` (no such measurement yet: junk, or another loop),
    :data:`SUPERSEDED` (older than a command already taken), :data:`TOO_OLD` (it answers a
    measurement more than ``max_age_ns`` before the pending one: a backlog after a stall, about
    a car that has moved on; it must neither steer the car nor count as the controller being
    back for the watchdog) or :data:`TAKE`."""
    if pending_ns is None or stamp_ns > pending_ns:
        return UNPUBLISHED
    if stamp_ns < last_taken_ns:
        return SUPERSEDED
    if pending_ns - stamp_ns > max_age_ns:
        return TOO_OLD
    return TAKE
