"""Fuzzy condition classifier of section IV-A (Fig. 8, Fig. 9, Table 1), plus candidate variables.

Each control period the four classification variables of the paper are formed from the
measurement: yaw acceleration (finite difference of the measured yaw rate), lateral jerk (finite
difference of the IMU's a_y), velocity heading deviation (11) ``dphi = dpsi + beta`` and its rate.
Their RMS over ``rms_window`` goes through the trapezoidal memberships of Fig. 8 (0 below L1, 1
above L2, linear between); the condition indicator alpha is the weighted mean of Fig. 9, and
``alpha >= 0.5`` means transient (switch flag 1).

Update timing. Step 1) of IV-B reads "if n < 10 (T_b/T_s) hold alpha, else update". Read
literally, with Tb = 0.2 s and Ts = 0.02 s, that is 100 steps = 2 s between updates, which
contradicts the stated purpose of Tb (0.2 s, resolving the ~7 Hz vehicle dynamics). We read it
as "n < 10 (= Tb/Ts)": alpha is recomputed every Tb = 0.2 s and held in between.
``classifier.buffer_time`` sets Tb; ``classifier.rms_window`` the RMS window (default Tb: one
buffer of samples, so each update sees exactly the samples since the previous one).

Sensor noise. The variables are finite differences, so measurement noise goes straight into
them (with 0.1 m/s^2 of a_y noise the lateral jerk alone reads ~7 m/s^3, above L1).
``classifier.measurement_filter_time_constant`` > 0 passes r, a_y and dphi through a first-order
low-pass before differencing; 0 (the default) is the paper's classifier on raw signals.

Candidate variables (not in the paper). :data:`CANDIDATE_VARIABLES` follow Table 1's four, so that
a classifier can be learned from data (docs/paper_notes.md, "Classifier variables beyond
Table 1"). Each is formed from what the classifier already has, the measurement and the track
through its :class:`~path_tracking_mpc.track.FrenetTracker` (foot point s), plus the car's mu g it
is given (``vehicle.friction_coefficient`` x ``vehicle.gravity``, the car the controller is told
about):

* ``lateral_acceleration`` = |a_y| (m/s^2), the IMU's;
* ``grip_utilization`` = sqrt(a_x^2 + a_y^2) / (mu g) (-), the share of the friction circle the
  measured acceleration uses. Not |a_y| / (mu g): that is ``lateral_acceleration`` over a
  constant, the same membership with scaled limits. a_x adds braking and driving in a corner,
  which take from the same friction as cornering, and the limits, shares of the car's grip, carry
  over to a car of another mu. Front and rear utilization apart would need the axle forces from
  a_y and the yaw acceleration (a noisy finite difference) and m, Izz, a, b; in steady cornering
  both equal |a_y| / (mu g), which the two variables above already carry;
* ``preview_curvature`` = |kappa(s_p)| (1/m) and ``curvature_rate`` = |dkappa/ds(s_p)| |vx|
  (1/(m s)), at the previewed station s_p = s + max(vx, 0) ``classifier.preview_time``: a
  transient begins where the curvature starts to change, and at the foot point it is already
  under way (``preview_time`` 0: the foot point). dkappa/ds is the path's own (its curvature is
  linear between samples), ds/dt taken as vx;
* ``speed`` = vx (m/s);
* ``planned_grip_utilization`` = max U_xd(s')^2 |kappa(s')| / (mu g) over s' in [s, s + max(vx, 0)
  ``classifier.plan_preview_time``] (-): the share of the car's grip the speed profile plans to
  use in cornering ahead, from the profile and the path (the classifier is given both), not from
  the car's state. It reads the plan: how close to its grip the lap is driven before a corner
  begins, where a measured level (``grip_utilization``) only sees the corner once it is under way.
  Lateral only: the sideslip a tracking error is built from is the cornering's. With
  ``classifier.plan_window: lap`` s' runs over the whole profile instead: one value per lap, how
  hard the lap is planned. That is the reading ``ptmpc calibrate``'s lap-level gate derives its
  limits from (the training laps' planned peaks); read over the preview, the same limits open the
  gate on every straight of a lap planned near the limit (measured on the paper road's
  aggressive lap, shipped car: switched 0.0902 m RMS with the preview, 0.0879 = beta with the lap).

The gate (not in the paper). ``classifier.gate_variable`` names one candidate whose membership g
(its own limits and direction) meets alpha of Fig. 9 by ``classifier.gate_law``
(:func:`gated_alpha`, not in the paper either):

* ``and`` (the default, and an old bag's): alpha g, the product t-norm, a fuzzy AND. With the gate
  closed (g = 0) the classifier says steady, y2, whatever the weighted mean says; g = 1 leaves the
  weighted mean in charge. The gate can only lower alpha;
* ``or``: alpha + g - alpha g, the probabilistic sum (the product t-norm's dual s-norm), a fuzzy
  OR. With g = 1 the classifier says transient, y3 (a blend's weight 1), whatever the weighted mean
  says; g = 0 leaves it in charge. The gate can only raise alpha. With a falling gate (direction
  -1) a lap planned far below the grip limit drives y3 for the whole stretch.

``none`` (the default of an old bag) is Fig. 9 alone, whatever the law. Why the AND: y3's beta_ss
of (13) is the linear tire's steady state; a lap planned near the grip limit drives the rear tire
into saturation, where the real sideslip leaves beta_ss, and the blend's or the switch's move to
y3 between corners then costs at the next corner entry (measured: ``ptmpc experiment switching``,
docs/results.md). Why the OR: on a car whose y3 wins every lap planned well below its limit
(config/variants/sports_car.yaml: y3 ahead on every normal lap, y2 on most aggressive ones), a
blend that follows the measured grip use sits between the two on the normal laps; the OR gate
gives those laps y3 whole and leaves the aggressive ones to the blend.

The levels (|a_y|, the friction share, vx) come from the raw measurement even with the low-pass
on: the RMS over the window already averages their noise; the filter is for the differences.
Every candidate is computed at every step (one bisection on the track and a few flops) and
published with the condition, so that runs of the paper's classifier record what a learner needs.
Its RMS goes through Fig. 8's membership with ``classifier.<name>_limits`` [L1, L2];
``classifier.<name>_direction`` -1 inverts it (1 - mu: a high value means steady, y2), +1 keeps
Fig. 8's sense. The paper's four have no direction: Fig. 8 and the Fig. 7 procedure define them
rising toward transient. ``classifier.<name>_weight`` enters Fig. 9 beside ``classifier.weights``.

A weight of 0 takes no part in alpha: the sums of Fig. 9 skip it, nothing is added (not even
0.0 x mu, so a NaN or inf in an unused variable cannot reach alpha). With Table 1's limits and
weights and every candidate at weight 0 (the shipped config,
config/variants/paper_table1_classifier.yaml) alpha is the paper's bit for bit: the same products
added in the same order (x + 0.0 == x would hold too, but skipping needs no argument).
"""

from __future__ import annotations

import bisect
import math
from collections import deque
from dataclasses import dataclass, fields

import numpy as np

from .config import GATE_CHOICES, GATE_LAWS, ClassifierParams
from .measurement import Measurement, wrap_angle
from .speed_profile import interp_scalar
from .track import FrenetTracker

#: Table 1's variables, in its order (``classifier.*_limits`` and ``classifier.weights``)
PAPER_VARIABLES = ("yaw_acceleration", "lateral_jerk", "velocity_heading_error",
                   "velocity_heading_error_rate")
#: the candidates, not in the paper: ``classifier.<name>_limits``, ``_weight`` and ``_direction`` each
CANDIDATE_VARIABLES = ("lateral_acceleration", "grip_utilization", "preview_curvature", "curvature_rate",
                       "speed", "planned_grip_utilization")
#: every variable: the order of a :class:`Condition`'s ``rms``, ``memberships`` and ``raw``
VARIABLES = PAPER_VARIABLES + CANDIDATE_VARIABLES
#: the unit of each variable (and of its RMS and limits)
VARIABLE_UNITS = {"yaw_acceleration": "rad/s^2", "lateral_jerk": "m/s^3", "velocity_heading_error": "rad",
                  "velocity_heading_error_rate": "rad/s", "lateral_acceleration": "m/s^2",
                  "grip_utilization": "-", "preview_curvature": "1/m", "curvature_rate": "1/(m s)",
                  "speed": "m/s", "planned_grip_utilization": "-"}
#: what each variable is (module docstring), for the message's documentation
VARIABLE_MEANINGS = {
    "yaw_acceleration": "dr/dt, finite difference of the measured yaw rate (Table 1)",
    "lateral_jerk": "da_y/dt, finite difference of the IMU's a_y (Table 1)",
    "velocity_heading_error": "dphi = dpsi + beta of (11) (Table 1)",
    "velocity_heading_error_rate": "d(dphi)/dt, finite difference of dphi (Table 1)",
    "lateral_acceleration": "|a_y| of the IMU (not in the paper)",
    "grip_utilization": "sqrt(a_x^2 + a_y^2) / (mu g), mu g of vehicle.* (not in the paper)",
    "preview_curvature": "|kappa| of the path at s + vx * classifier.preview_time (not in the paper)",
    "curvature_rate": "|dkappa/ds| vx of the path at s + vx * classifier.preview_time (not in the paper)",
    "speed": "vx (not in the paper)",
    "planned_grip_utilization": "peak of U_xd^2 |kappa| / (mu g) of the speed profile over s .. s + vx * "
                                "classifier.plan_preview_time, or the whole profile with "
                                "classifier.plan_window lap (not in the paper)",
}

# a candidate added here needs its three parameters in config.ClassifierParams, a unit and a meaning
_FIELDS = {f.name for f in fields(ClassifierParams)}
_UNDECLARED = [f"classifier.{v}_{p}" for v in CANDIDATE_VARIABLES for p in ("limits", "weight", "direction")
               if f"{v}_{p}" not in _FIELDS]
_UNDECLARED += [f"the unit of {v}" for v in VARIABLES if v not in VARIABLE_UNITS]
_UNDECLARED += [f"the meaning of {v}" for v in VARIABLES if v not in VARIABLE_MEANINGS]
_UNDECLARED += [f"a gate choice {g!r} that is no candidate" for g in GATE_CHOICES
                if g != "none" and g not in CANDIDATE_VARIABLES]
if _UNDECLARED:
    raise ImportError("classifier variables lack " + ", ".join(_UNDECLARED))


def variable_limits(params: ClassifierParams) -> tuple[tuple[float, float], ...]:
    """[L1, L2] of every variable in :data:`VARIABLES` order: Table 1's, then the candidates'."""
    return (params.yaw_acceleration_limits, params.lateral_jerk_limits, params.velocity_heading_error_limits,
            params.velocity_heading_error_rate_limits,
            *(getattr(params, f"{v}_limits") for v in CANDIDATE_VARIABLES))


def variable_weights(params: ClassifierParams) -> tuple[float, ...]:
    """The weight of every variable in Fig. 9, :data:`VARIABLES` order (Table 1's ``weights`` first)."""
    return (*params.weights, *(getattr(params, f"{v}_weight") for v in CANDIDATE_VARIABLES))


def variable_directions(params: ClassifierParams) -> tuple[int, ...]:
    """+1 (Fig. 8: high -> transient) or -1 (membership inverted) of every variable; Table 1's four
    from ``classifier.directions`` (the paper's: +1 each), the candidates' from ``_direction``."""
    return (tuple(int(d) for d in params.directions)
            + tuple(int(getattr(params, f"{v}_direction")) for v in CANDIDATE_VARIABLES))


def shown_variables(params: ClassifierParams) -> tuple[str, ...]:
    """What figures and summaries show: Table 1's four and the candidates that take part in alpha
    (a weight, or the gate)."""
    weights = dict(zip(VARIABLES, variable_weights(params)))
    return PAPER_VARIABLES + tuple(v for v in CANDIDATE_VARIABLES
                                   if weights[v] > 0.0 or v == params.gate_variable)


def trapezoid_membership(value: float, lower: float, upper: float) -> float:
    """Fig. 8: 0 below L1, 1 beyond L2, linear in between."""
    if value <= lower:
        return 0.0
    if value >= upper:
        return 1.0
    return (value - lower) / (upper - lower)


def membership(value: float, lower: float, upper: float, direction: int = 1) -> float:
    """Fig. 8's membership, or 1 minus it for ``direction`` -1 (a high value means steady)."""
    mu = trapezoid_membership(value, lower, upper)
    return mu if direction > 0 else 1.0 - mu


def gated_alpha(alpha, gate, law: str):
    """alpha of Fig. 9 met by a gate's membership ``gate`` (not in the paper, module docstring):
    ``and`` alpha g (the product t-norm), ``or`` alpha + g - alpha g (the probabilistic sum).
    Floats or numpy arrays alike: the runtime classifier (:func:`condition_indicator`) and the
    fit's vectorised alpha (:func:`~path_tracking_mpc.studies.classifier_fit.alphas`) both call it."""
    if law == "and":
        return alpha * gate
    if law == "or":  # alpha + g - alpha g as alpha + g (1 - alpha): g = 1 gives 1 and g = 0 alpha exactly
        return alpha + gate * (1.0 - alpha)
    raise ValueError(f"classifier.gate_law must be one of {list(GATE_LAWS)}, got {law!r}")


def condition_indicator(rms_values, params: ClassifierParams) -> tuple[float, tuple[float, ...]]:
    """Fig. 9: alpha = sum w_i mu_i / sum w_i over the variables of nonzero weight, met by the
    membership of ``classifier.gate_variable`` by ``classifier.gate_law`` (:func:`gated_alpha`)
    unless it is ``none`` (not in the paper, module docstring); returns (alpha, the memberships of
    every variable). ``rms_values`` in :data:`VARIABLES` order."""
    memberships = tuple(membership(v, lo, hi, d) for v, (lo, hi), d in
                        zip(rms_values, variable_limits(params), variable_directions(params), strict=True))
    weighted = total = 0.0
    for w, mu in zip(variable_weights(params), memberships):
        if w != 0.0:  # weight 0: no part in alpha, nothing added (module docstring)
            weighted += w * mu
            total += w
    alpha = weighted / total
    if params.gate_variable != "none":  # not in the paper: a fuzzy AND or OR with one membership
        alpha = gated_alpha(alpha, memberships[VARIABLES.index(params.gate_variable)], params.gate_law)
    return alpha, memberships


def switch_decision(alpha: float, transient: bool, threshold: float, hysteresis: float) -> bool:
    """IV-A: alpha >= threshold is transient. With ``hysteresis`` h > 0 (not in the paper) the
    threshold is thr + h/2 from steady and thr - h/2 from transient, so that an alpha hovering
    near thr does not switch the tracking error every Tb; h = 0 is the paper's test exactly."""
    if hysteresis == 0.0:
        return alpha >= threshold
    return alpha >= threshold - 0.5 * hysteresis if transient else alpha >= threshold + 0.5 * hysteresis


def rms_window_steps(params: ClassifierParams, sample_time: float) -> int:
    """Samples in the RMS window (``classifier.rms_window`` / Ts, at least one)."""
    return max(1, int(round(params.rms_window / sample_time)))


def _reads_plan(params: ClassifierParams) -> bool:
    return params.planned_grip_utilization_weight != 0.0 or params.gate_variable == "planned_grip_utilization"


def _planned_grip(track, profile, grip_acceleration: float) -> tuple[list, list]:
    """(stations, U_xd^2 |kappa| / (mu g) there) on the profile's grid, for :func:`_window_peak`."""
    grid = np.asarray(profile.s, dtype=float)
    share = np.asarray(profile.speed, dtype=float) ** 2 * np.abs(track.curvature(grid)) / grip_acceleration
    return grid.tolist(), share.tolist()


def planned_lap_peak(track, profile, grip_acceleration: float) -> float:
    """The lap's planned peak grip use, max U_xd^2 |kappa| / (mu g) over the profile's grid: what
    ``classifier.plan_window: lap`` reads on every step, and the one reading ``ptmpc calibrate``'s
    lap-level gate derives its limits from (not in the paper)."""
    return max(_planned_grip(track, profile, grip_acceleration)[1], default=0.0)


def _window_peak(plan: tuple[list, list], start: float, end: float) -> float:
    """The largest planned share over [start, end]: the grid points inside and both ends (linear
    between grid points, the end values beyond the profile's ends)."""
    grid, share = plan
    i0, i1 = bisect.bisect_right(grid, start), bisect.bisect_left(grid, end)
    peak = max(interp_scalar(start, grid, share), interp_scalar(end, grid, share))
    if i1 > i0:
        peak = max(peak, max(share[i0:i1]))
    return peak


@dataclass(frozen=True)
class Condition:
    """Classifier output at one control step (held between updates); ``rms``, ``memberships``
    and ``raw`` hold every variable, in :data:`VARIABLES` order (Table 1's four first)."""

    stamp_ns: int
    alpha: float                       # condition indicator, 0..1
    transient: bool                    # alpha >= threshold: use y3 (beta_ss) in switched mode
    rms: tuple[float, ...]             # RMS of VARIABLES at the last update
    memberships: tuple[float, ...]     # of VARIABLES at the last update (direction applied)
    raw: tuple[float, ...]             # instantaneous VARIABLES at this step
    updated: bool                      # alpha recomputed at this step

    @property
    def switch_flag(self) -> int:
        return int(self.transient)


class ConditionClassifier:
    """Stateful classifier: call :meth:`update` once per control period, in order. ``track`` is the
    path (a :class:`~path_tracking_mpc.track.Track`), ``profile`` the speed profile driven on it (a
    :class:`~path_tracking_mpc.speed_profile.SpeedProfile`, for ``planned_grip_utilization``; None:
    that variable reads NaN and must take no part); ``friction_coefficient`` and ``gravity`` are the
    car's as the controller is told (``vehicle.*``), for the two grip variables."""

    def __init__(self, params: ClassifierParams, sample_time: float, track, profile=None, *,
                 friction_coefficient: float, gravity: float):
        self.p = params
        self.ts = sample_time
        self.track = track
        self.grip_acceleration = friction_coefficient * gravity  # mu g (m/s^2)
        self._plan = None if profile is None else _planned_grip(track, profile, self.grip_acceleration)
        if self._plan is None and _reads_plan(params):
            raise ValueError("classifier.planned_grip_utilization takes part in alpha (a weight or the "
                             "gate) but the classifier was given no speed profile")
        # plan_window lap: one reading for the whole lap, the profile's peak
        self._lap_plan = (None if self._plan is None or params.plan_window != "lap"
                          else planned_lap_peak(track, profile, self.grip_acceleration))
        self._frenet = FrenetTracker(track)
        tau = params.measurement_filter_time_constant
        self._gain = 1.0 if tau <= 0.0 else sample_time / (tau + sample_time)  # discrete 1st order
        self.update_steps = max(1, int(round(params.buffer_time / sample_time)))
        self.window_steps = rms_window_steps(params, sample_time)
        self.reset()

    @classmethod
    def from_params(cls, params, track, profile=None) -> "ConditionClassifier":
        """From ``classifier.*``, ``mpc.sample_time``, ``vehicle.friction_coefficient`` and
        ``vehicle.gravity`` of a parameter mapping (a node's holds no other ``vehicle.*``)."""
        return cls(ClassifierParams.from_params(params), float(params["mpc.sample_time"]), track, profile,
                   friction_coefficient=float(params["vehicle.friction_coefficient"]),
                   gravity=float(params["vehicle.gravity"]))

    def reset(self) -> None:
        self._buf = deque(maxlen=self.window_steps)
        self._prev = None  # (yaw_rate, ay, dphi), filtered
        self._n = 0
        self._frenet.reset()
        self._alpha = 0.0
        self._transient = False
        self._rms = (0.0,) * len(VARIABLES)
        self._mem = (0.0,) * len(VARIABLES)

    def variables(self, m: Measurement) -> tuple[float, ...]:
        """Every variable at this step, :data:`VARIABLES` order: yaw acceleration, lateral jerk,
        dphi (11) and its rate (Table 1), then the candidates (module docstring)."""
        proj = self._frenet.project(m.x, m.y)
        dphi = self._frenet.heading_error(m.yaw, proj) + m.sideslip
        r, ay = m.yaw_rate, m.ay
        if self._prev is None:
            paper = (0.0, 0.0, dphi, 0.0)
        else:
            r0, ay0, dphi0 = self._prev
            if self._gain < 1.0:
                g = self._gain
                r, ay, dphi = r0 + g * (r - r0), ay0 + g * (ay - ay0), dphi0 + g * wrap_angle(dphi - dphi0)
            paper = ((r - r0) / self.ts, (ay - ay0) / self.ts, dphi, wrap_angle(dphi - dphi0) / self.ts)
        self._prev = (r, ay, dphi)
        kappa, slope = self.track.curvature_and_slope(proj.s + max(m.vx, 0.0) * self.p.preview_time)
        if self._plan is None:
            planned = math.nan
        elif self._lap_plan is not None:
            planned = self._lap_plan
        else:
            planned = _window_peak(self._plan, proj.s, proj.s + max(m.vx, 0.0) * self.p.plan_preview_time)
        return (*paper, abs(m.ay), math.hypot(m.ax, m.ay) / self.grip_acceleration, abs(kappa),
                abs(slope) * abs(m.vx), m.vx, planned)

    def update(self, m: Measurement) -> Condition:
        raw = self.variables(m)
        self._buf.append(raw)
        updated = self._n % self.update_steps == 0
        if updated:
            k = len(self._buf)
            self._rms = tuple(math.sqrt(sum(row[i] ** 2 for row in self._buf) / k)
                              for i in range(len(VARIABLES)))
            self._alpha, self._mem = condition_indicator(self._rms, self.p)
            self._transient = switch_decision(self._alpha, self._transient, self.p.transient_threshold,
                                              self.p.hysteresis)
        self._n += 1
        return Condition(m.stamp_ns, self._alpha, self._transient, self._rms, self._mem, raw, updated)
