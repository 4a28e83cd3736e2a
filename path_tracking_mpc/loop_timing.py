"""Deadline bookkeeping of the sampled control loop (the plant's side of it).

Measurement k is published at wall time t_k; its command must come back within one control
period, before the plant steps past k. :class:`CommandTiming` counts, per run:

* ``deadline_misses``: measurements whose command came later than one period after publication,
  or not at all before the plant stepped on (real time: it then applies the previous command);
* ``max_latency_ms``: the worst time from publishing a measurement to receiving its command;
* ``dropped``: measurements never answered (the last one, which ends the run, excepted);
* ``max_publish_lateness_ms`` (real time): how late the plant itself published a measurement
  against its tick schedule t_0 + k Ts; the controller's budget for it shrinks by as much;
* ``misses_after_late_publish``: the misses whose command came within one period of publication,
  i.e. the plant's own late tick (its process not running), not the controller, ate the budget.

ROS-free; the ``plant_simulator`` node feeds it and publishes its summary on /plant/timing, which
the launcher writes into ``run.json``.
"""

from __future__ import annotations

TIMING_KEYS = ("published", "answered", "deadline_misses", "max_latency_ms", "dropped",
               "max_publish_lateness_ms", "misses_after_late_publish")


class CommandTiming:
    def __init__(self, period: float):
        self.period = float(period)
        self._sent: dict[int, float] = {}      # stamp -> wall time published, not yet answered
        self._missed: set[int] = set()
        self.published = 0
        self.answered = 0
        self.deadline_misses = 0
        self.max_latency = 0.0
        self.dropped = 0
        self.max_publish_lateness = 0.0
        self.misses_after_late_publish = 0

    def on_published(self, stamp_ns: int, wall: float, scheduled: float | None = None) -> None:
        """Measurement ``stamp_ns`` went out (a resend keeps the first time); ``scheduled``: the
        wall time its tick was due (real time)."""
        if stamp_ns not in self._sent:
            self._sent[stamp_ns] = wall
            self.published += 1
            if scheduled is not None:
                self.max_publish_lateness = max(self.max_publish_lateness, wall - scheduled)

    def on_command(self, stamp_ns: int, wall: float) -> float | None:
        """The first command for ``stamp_ns`` arrived; returns its latency (s), None if it is a
        repeat or answers no measurement of ours."""
        t = self._sent.pop(stamp_ns, None)
        if t is None:
            return None
        latency = wall - t
        self.answered += 1
        self.max_latency = max(self.max_latency, latency)
        if latency > self.period and stamp_ns not in self._missed:
            self._missed.add(stamp_ns)
            self.deadline_misses += 1
        elif stamp_ns in self._missed and latency <= self.period:
            # it missed the tick, yet came within a period of publication: the tick was late
            self.misses_after_late_publish += 1
        self._missed.discard(stamp_ns)
        return latency

    def on_step_past(self, stamp_ns: int) -> None:
        """The plant steps on from measurement ``stamp_ns``: unanswered by now is a missed deadline."""
        if stamp_ns in self._sent and stamp_ns not in self._missed:
            self._missed.add(stamp_ns)
            self.deadline_misses += 1

    def finish(self, last_stamp_ns: int | None = None) -> None:
        """End of the run: what is still unanswered (but the final measurement) was dropped."""
        self.dropped = sum(1 for s in self._sent if s != last_stamp_ns)

    def summary(self) -> dict:
        return {"published": self.published, "answered": self.answered,
                "deadline_misses": self.deadline_misses, "max_latency_ms": 1e3 * self.max_latency,
                "dropped": self.dropped, "max_publish_lateness_ms": 1e3 * self.max_publish_lateness,
                "misses_after_late_publish": self.misses_after_late_publish}
