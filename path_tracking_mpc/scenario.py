"""A scenario: its track, speed profile, start state and end rule, from ``scenario.*`` params.

The end rule is one function used by the in-process runner, the launcher and the bag
analysis, so every route cuts a run at the same control step.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from .config import ConfigError, ScenarioParams, as_params
from .drive_limits import DriveLimits
from .measurement import NS_PER_S
from .speed_profile import speed_profile_from_scenario
from .track import FrenetTracker, Projection, Track
from .track_files import track_file_format

# An open-track run that takes longer than this many times the profile's lap time has stalled.
STALL_FACTOR = 3.0


def check_turnable(track: Track, wheelbase: float, steering_angle_limit: float, source: str = "") -> None:
    """ConfigError at load time for a curvature the car cannot turn at any speed: the kinematic
    limit |kappa| <= tan(delta_max) / L (full lock ``vehicle.steering_angle_limit``, wheelbase
    ``vehicle.wheelbase``; at speed the real limit is lower, so this only refuses the impossible).
    Without it such a track ran every lap to a deviation stop."""
    samples = track.to_samples()
    k = np.abs(samples["curvature"])
    limit = math.tan(steering_angle_limit) / wheelbase
    if k.size and float(k.max()) > limit:
        i = int(np.argmax(k))
        raise ConfigError(f"{source or 'track'}: curvature {float(samples['curvature'][i]):.4g} 1/m at s = "
                          f"{float(samples['s'][i]):.1f} m (radius {1.0 / float(k[i]):.2f} m) is beyond what "
                          f"the car can turn: tan(steering_angle_limit {steering_angle_limit} rad) "
                          f"/ wheelbase "
                          f"{wheelbase:.3f} m = {limit:.4g} 1/m (radius {1.0 / limit:.2f} m)")


@dataclass(frozen=True)
class Scenario:
    params: ScenarioParams
    track: Track
    profile: Any  # SpeedProfile

    @classmethod
    def from_params(cls, params: Mapping[str, Any]) -> "Scenario":
        p = as_params(params)
        track = scenario_track(p)
        limits = DriveLimits.from_params(p) if p.speed_profile.drive_limits_enabled else None
        return cls(p.scenario, track, speed_profile_from_scenario(track, p.scenario, limits))

    @classmethod
    def from_parts(cls, params: ScenarioParams, track: Track, profile) -> "Scenario":
        return cls(params, track, profile)

    @property
    def initial_speed(self) -> float:
        sc = self.params
        # an explicit initial speed is scaled with the profile (scenario.speed_scale)
        if sc.initial_speed >= 0.0:
            return sc.initial_speed * sc.speed_scale
        return float(self.profile.speed_at(0.0))

    def initial_state(self) -> dict:
        """Plant start: on the path at s = 0, offset by e0 and dpsi0, cornering at r = Ux kappa."""
        sc = self.params
        x0, y0 = self.track.position(0.0)
        psi = float(self.track.heading(0.0))
        e0 = sc.initial_lateral_offset
        ux = self.initial_speed
        return dict(x=float(x0) - e0 * math.sin(psi), y=float(y0) + e0 * math.cos(psi),
                    yaw=psi + sc.initial_heading_offset, vx=ux, vy=0.0,
                    yaw_rate=ux * float(self.track.curvature(0.0)), steering_angle=0.0, stamp_ns=0)

    def time_limit(self) -> float:
        return self._time_limit

    @cached_property
    def _time_limit(self) -> float:
        sc = self.params
        if sc.duration > 0.0:
            return sc.duration
        return STALL_FACTOR * self.profile.lap_time() + 10.0

    def monitor(self) -> "RunMonitor":
        """A fresh project-then-end-rule loop for one run (see :class:`RunMonitor`)."""
        return RunMonitor(self)

    def end_reason(self, stamp_ns: int, station: float, lateral_error: float) -> str | None:
        """None while running; 'completed', 'deviation' or 'timeout' at the step that ends it."""
        sc = self.params
        t = stamp_ns / NS_PER_S
        if not math.isfinite(lateral_error) or abs(lateral_error) > sc.abort_lateral_deviation:
            return "deviation"
        if sc.duration > 0.0:
            return "completed" if t >= sc.duration - 1e-9 else None
        if station >= self.track.length:
            return "completed"
        if t >= self.time_limit():
            return "timeout"
        return None


class RunMonitor:
    """Project each measurement of a run, then apply the scenario's end rule: the one loop of
    the in-process runner, the plant node and the metrics, so every route ends a run at the same
    control step."""

    def __init__(self, scenario: Scenario):
        self.scenario = scenario
        self.tracker = FrenetTracker(scenario.track)

    def check(self, stamp_ns: int, x: float, y: float) -> tuple[Projection, str | None]:
        """The foot point of (x, y) and None while running, or the reason the run ends here."""
        proj = self.tracker.project(x, y)
        return proj, self.scenario.end_reason(stamp_ns, proj.s, proj.lateral_error)


def scenario_track(params: Mapping[str, Any]) -> Track:
    """The driven path of ``scenario.*`` (:meth:`Scenario.from_params` without the speed profile,
    so cheap: ``ptmpc`` checks a --track, --laps or --params with it before any run starts): the
    track file read and checked, the window cut, a circuit laid out ``scenario.laps`` times (within
    :data:`~path_tracking_mpc.track.MAX_PATH_SAMPLES`), the car able to turn it and the path not
    running back over itself."""
    p = as_params(params)
    sc = p.scenario
    if sc.closed and tuple(sc.window) != (0.0, -1.0):
        raise ConfigError(f"scenario.closed: a circuit is driven whole, from its start; "
                          f"scenario.window {list(sc.window)} must be [0, -1]")
    if not sc.closed and sc.laps != 1:
        raise ConfigError(f"scenario.laps {sc.laps}: more than one lap needs scenario.closed: true")
    track = Track.from_file(sc.track_file, window=sc.window, sample_spacing=sc.track_sample_spacing,
                            smoothing=sc.point_track_smoothing, closed=sc.closed)
    if sc.closed:
        track = track.circuit(sc.laps, sc.track_file)
    check_turnable(track, p.vehicle.wheelbase, p.vehicle.steering_angle_limit, sc.track_file)
    # after the curvature check (a too-tight hairpin is refused for that, more to the point);
    # point tracks were checked as they were built, naming the nearest input point
    if track_file_format(sc.track_file) == "clothoid":
        track.check_no_doubling_back(sc.track_file)
    return track


def track_overrides(track: str | None, window: tuple[float, float] | None, laps: int | None = None) -> dict:
    """``--track FILE [--window S0 S1] [--laps N]`` as parameters: a track without a window is
    driven whole; ``laps`` makes it a closed circuit driven N times (scenario.closed/laps)."""
    o: dict[str, Any] = {}
    if laps is not None:
        o["scenario.closed"] = True
        o["scenario.laps"] = int(laps)
        o["scenario.window"] = [0.0, -1.0]
    if track is not None:
        o["scenario.track_file"] = str(Path(track).resolve())
        if window is None:
            o["scenario.window"] = [0.0, -1.0]
    if window is not None:
        o["scenario.window"] = [float(window[0]), float(window[1])]
    return o
