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



class AnswerWatch:
    """Whether the loop still answers, as the launcher sees it from outside (1 Hz reports).

    The plant's count of answered measurements (/plant/timing) is the verdict: when it has not
    grown for ``bound_s`` wall seconds, the run is not being controlled (lockstep: no step;
    real time: the plant runs on under its watchdog), whatever the nodes say. :meth:`culprit`
    names whom: the plant if it went silent itself; else the first node of ``chain`` (upstream
    first: the classifier feeds the controller) that went silent (no /diagnostics: a stopped
    process) or whose last answered stamp (the header of its /diagnostics) is behind the plant's
    current one (lockstep: at all; real time: by more than half the bound, a healthy node is a
    period behind and the reports are up to a second apart); else the last node (it answers,
    but nothing it sends reaches the plant in time). ROS-free: the launcher feeds it."""

    PLANT = "plant_simulator"

    def __init__(self, bound_s: float, chain: list[str], start_wall: float, lockstep: bool):
        self.bound_s = float(bound_s)
        self.chain = list(chain)
        self.lag_ns = 0 if lockstep else round(0.5 * self.bound_s * 1e9)
        self._answered: int | None = None
        self._answered_at = start_wall        # wall time the plant's count last grew
        self._plant_heard = start_wall
        self._plant_stamp: int | None = None  # the stamp the plant is at
        self._heard = {n: start_wall for n in self.chain}
        self._stamps: dict[str, int] = {}

    def on_plant(self, answered: int, stamp_ns: int, wall: float) -> None:
        """A /plant/timing report: its answered count and the stamp it is at."""
        self._plant_heard = wall
        self._plant_stamp = stamp_ns
        if self._answered is None or answered > self._answered:
            self._answered_at = wall
        self._answered = answered

    def on_node(self, node: str, last_answered_ns: int, wall: float) -> None:
        """A node's /diagnostics report (stamped with the last stamp it answered)."""
        if node in self._heard:
            self._heard[node] = wall
            self._stamps[node] = last_answered_ns

    def silent_for(self, wall: float) -> float:
        """Wall seconds since the plant last took a new answer (or since the start)."""
        return wall - self._answered_at

    def unresponsive(self, wall: float) -> str | None:
        """The node to blame when the plant took no answer for ``bound_s`` s, else None."""
        return self.culprit(wall) if self.silent_for(wall) >= self.bound_s else None

    def culprit(self, wall: float) -> str:
        if wall - self._plant_heard >= self.bound_s:
            return self.PLANT
        for node in self.chain:
            if wall - self._heard[node] >= self.bound_s:
                return node
        if self._plant_stamp is not None:
            for node in self.chain:
                if self._stamps.get(node, -1) < self._plant_stamp - self.lag_ns:
                    return node
        return self.chain[-1]
