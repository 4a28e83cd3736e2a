"""The public controller: a measurement in, a steering angle and an acceleration out.

:class:`PathTrackingController` projects the measured pose on the path (s, e, dpsi), previews
the curvature over the horizon, picks the tracking error of its mode (``switched`` asks the
classifier's :class:`~path_tracking_mpc.classifier.Condition`), solves the MPC and maps F_yf to
steering through (6); the PID speed loop tracks the speed profile. With a baseline ``mpc.mode``
(:mod:`~path_tracking_mpc.baselines`) a steering law replaces the MPC and the speed loop is the
same. The ``mpc_controller`` node and the in-process runner both call
:meth:`PathTrackingController.step`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from .baselines import BASELINES, kapania_steering, pure_pursuit_steering, stanley_steering
from .classifier import Condition, ConditionClassifier
from .config import ClassifierParams, MpcParams, Params, SpeedControllerParams, VehicleParams, as_params
from .drive_limits import DriveLimits
from .excitation import ExcitationScript, path_keeping_steering
from .measurement import Measurement
from .mpc import BLEND, MpcSolution, PathTrackingMPC
from .speed_controller import SpeedController
from .track import FrenetTracker

MODES = ("original", "beta", "beta_ss", "switched")
#: ``mpc.mode`` of the identification manoeuvre (:mod:`.excitation`, ``ptmpc excite``)
EXCITATION = "excitation"
#: every value of ``mpc.mode``: the paper's four MPCs, the baselines (:mod:`.baselines`) and the
#: excitation manoeuvre
CONTROLLERS = MODES + BASELINES + (EXCITATION,)
LOW_SPEED = "low_speed"  # status and law of the steps the low-speed law answers


@dataclass(frozen=True)
class ControlCommand:
    stamp_ns: int              # stamp of the measurement this command answers
    steering_angle: float      # rad, road-wheel angle request
    acceleration: float        # m/s^2, longitudinal acceleration request
    front_force: float         # N, F_yf* of one front tire
    tracking_error: str        # original | beta | beta_ss, the one used at this step
    station: float             # s on the path (m)
    lateral_error: float       # e (m), left positive
    heading_error: float       # dpsi (rad)
    speed_reference: float     # m/s
    alpha: float               # condition indicator used (nan when not switched)
    solution: MpcSolution
    law: str = "mpc"           # mpc | low_speed | safe_stop | kapania | pure_pursuit | stanley | excitation
    beta_ss_weight: float = math.nan  # w of switched (0: y2, 1: y3, between: the blend); nan otherwise


def tracking_error_for(mode: str, condition: Condition | None, switch_law: str = "hard") -> str:
    """original -> y1, beta -> y2, beta_ss -> y3; switched -> y3 when transient, else y2 (IV-B),
    or with ``switch_law`` ``blend`` the mix of both by alpha (:data:`~path_tracking_mpc.mpc.BLEND`)."""
    if mode == "switched":
        if condition is None:
            raise ValueError("switched mode needs the classifier's condition")
        if switch_law == "blend":
            return BLEND
        return "beta_ss" if condition.transient else "beta"
    if mode not in CONTROLLERS:
        raise ValueError(f"unknown controller mode {mode!r}; expected one of {CONTROLLERS}")
    return mode


class SwitchWeight:
    """The beta_ss weight w of switched: the target w is the flag (hard: 0 or 1, IV-B) or
    ``blend_weight_scale`` x alpha (blend); with ``mpc.switch_weight_rate`` > 0, w moves toward it
    by at most that rate x Ts per step (not in the paper: a bumpless transfer). Why: y2 and y3
    differ by beta - beta_ss, which near the grip limit is 0.02-0.05 rad; a step of w is a step
    of that size in the heading-type error Q[0,0] = 1000 weighs, and the MPC answers it with a
    steering kick at the moment the car is least able to take one. Rate 0 keeps the step."""

    def __init__(self, params: MpcParams):
        self.params = params
        self.weight: float | None = None   # w of the last step; None: no step yet

    def reset(self) -> None:
        self.weight = None

    def update(self, condition: Condition) -> tuple[str, float | None]:
        """The tracking error of this step and, for the blend, its w."""
        p = self.params
        if p.switch_law == "blend":
            target = min(1.0, max(0.0, p.blend_weight_scale * condition.alpha))
        else:
            target = 1.0 if condition.transient else 0.0
        w = target
        if p.switch_weight_rate > 0.0 and self.weight is not None:
            step = p.switch_weight_rate * p.sample_time
            if abs(target - self.weight) > step * (1.0 + 1e-9):   # else w lands on the target exactly
                w = self.weight + math.copysign(step, target - self.weight)
        self.weight = w
        # at its target: the law's own error (IV-B's flag, or the blend); on a ramp: the blend
        tracking_error = tracking_error_for("switched", condition, p.switch_law) if w == target else BLEND
        return tracking_error, (w if tracking_error == BLEND else None)


class PathTrackingController:
    """MPC steering + PID speed for one track and speed profile."""

    def __init__(self, vehicle: VehicleParams, mpc_params: MpcParams,
                 speed_params: SpeedControllerParams, track, profile,
                 classifier_params: ClassifierParams | None = None, drive_limits: DriveLimits | None = None):
        # the mode has one way in: mpc.mode of the parameters
        self.mode = mpc_params.mode
        if self.mode not in CONTROLLERS:
            raise ValueError(f"unknown controller mode {self.mode!r}; expected one of {CONTROLLERS}")
        self.vehicle = vehicle
        self.params = mpc_params
        self.track = track
        self.profile = profile
        self.mpc = PathTrackingMPC(vehicle, mpc_params)
        self.switch_weight = SwitchWeight(mpc_params)
        # The speed loop's drive budget: the car's limits the profile was planned with.
        budget = None
        if drive_limits is not None:
            v_top = max(float(np.max(profile.speed)) * 1.5, 10.0)
            budget = drive_limits.table(v_top, 2.0 * vehicle.friction_coefficient * vehicle.gravity)
        self.speed = SpeedController(speed_params, mpc_params.sample_time, budget)
        # Used only when step() gets no condition in switched mode (the standalone API).
        self.own_classifier = (ConditionClassifier(classifier_params, mpc_params.sample_time, track, profile,
                                                   friction_coefficient=vehicle.friction_coefficient,
                                                   gravity=vehicle.gravity)
                               if classifier_params is not None else None)
        self._horizon_steps = np.arange(mpc_params.prediction_horizon + 1) * mpc_params.sample_time
        self._frenet = FrenetTracker(track)
        self._frenet_front = FrenetTracker(track)  # stanley: the front axle's foot point
        self._frame_cache = None  # (measurement, projection and previews) of _frame
        self.consecutive_fallbacks = 0  # unsolved QPs in a row
        self.safe_stops = 0             # safe commands sent after max_consecutive_fallbacks
        self.steering_limited = 0       # commands clamped to vehicle.steering_angle_limit
        self.safe_stop_latched = False  # braking to a stop until a QP solves again
        self._ff_preview = speed_params.feedforward_preview_time
        self.excitation = None       # mpc.mode excitation: the script, its clock from the first step
        self._excitation_t0 = None
        if self.mode == EXCITATION:
            self.excitation = ExcitationScript(vehicle, mpc_params)

    @classmethod
    def from_params(cls, params, track, profile) -> "PathTrackingController":
        """Build from the parameters (:func:`path_tracking_mpc.config.load_params`); the mode is
        ``mpc.mode`` (``params.with_overrides({"mpc.mode": "beta"})`` for another)."""
        p = as_params(params)
        limits = DriveLimits.from_params(p) if p.speed_profile.drive_limits_enabled else None
        return cls(p.vehicle, p.mpc, p.speed_controller, track, profile, p.classifier, limits)

    def retune(self, p: Params) -> None:
        """Live tuning: the MPC weights (:meth:`~path_tracking_mpc.mpc.PathTrackingMPC.retune`), the
        speed loop's gains and the classifier's limits, weights and threshold of ``params`` apply
        from the next :meth:`step` on; the state (warm start, PID integral) is kept."""
        self._frame_cache = None
        self.mpc.retune(p.mpc)
        self.params = p.mpc
        self.switch_weight.params = p.mpc
        self.speed.p = p.speed_controller
        if self.own_classifier is not None:
            self.own_classifier.p = p.classifier

    def reset(self) -> None:
        self._frame_cache = None
        self.mpc.reset()
        self.switch_weight.reset()
        self.speed.reset()
        self._frenet.reset()
        self._frenet_front.reset()
        self.consecutive_fallbacks = 0
        self.safe_stop_latched = False
        self._excitation_t0 = None
        if self.own_classifier is not None:
            self.own_classifier.reset()

    def step(self, m: Measurement, condition: Condition | None = None) -> ControlCommand:
        """The command for ``m``; its steering angle within +-``vehicle.steering_angle_limit``.

        Why the clamp: (6) maps the planned F_yf to an angle with no regard to the actuator,
        and a law outside the MPC (low speed, safe stop, a baseline) can ask for more than full
        lock; the car's actuator stops there anyway (the plant clamps the same way, so what is
        applied is unchanged), and the command on /control/command now says what the car can
        do. ``steering_limited`` counts the steps that needed it."""
        cmd = self._command(m, condition)
        lim = self.vehicle.steering_angle_limit
        if abs(cmd.steering_angle) > lim:
            self.steering_limited += 1
            cmd = replace(cmd, steering_angle=math.copysign(lim, cmd.steering_angle))
        return cmd

    def _command(self, m: Measurement, condition: Condition | None) -> ControlCommand:
        bad = m.implausible_field()
        if bad is not None:
            raise ValueError(f"non-finite or implausible measurement at t={m.time:.3f} s ({bad}): {m}")
        if self.mode == "switched" and condition is None:
            if self.own_classifier is None:
                raise ValueError("switched mode needs a condition or classifier parameters")
            condition = self.own_classifier.update(m)
        weight, used_weight = None, math.nan   # w for the QP (blend only); w as published
        if self.mode == "switched":
            tracking_error, weight = self.switch_weight.update(condition)
            used_weight = self.switch_weight.weight
        else:
            tracking_error = tracking_error_for(self.mode, condition, self.params.switch_law)
        proj, dpsi, ux, stations, kappa, v_ref, a_ref = self._frame(m)
        alpha = condition.alpha if (condition is not None and self.mode == "switched") else float("nan")
        if self.mode in BASELINES:
            return self._baseline(m, proj, dpsi, ux, float(kappa[0]), v_ref, a_ref)
        if self.mode == EXCITATION:
            return self._excite(m, proj, dpsi, float(kappa[0]))
        low_speed = m.vx < self.params.low_speed_threshold
        if low_speed and not self.safe_stop_latched:
            return self._low_speed(m, proj, dpsi, float(kappa[0]), tracking_error, v_ref, a_ref, alpha,
                                   used_weight)
        speed_preview = (self.profile.speed_at(stations) if tracking_error in ("beta_ss", BLEND)
                         and self.params.beta_ss_source == "profile_preview" else None)
        sol = self.mpc.solve(m.sideslip, m.yaw_rate, dpsi, proj.lateral_error, ux, kappa, tracking_error,
                             speed_preview=speed_preview, lateral_acceleration=m.ay, beta_ss_weight=weight)
        self.consecutive_fallbacks = 0 if sol.solved else self.consecutive_fallbacks + 1
        if sol.solved:
            self.safe_stop_latched = False   # the QP works again: the MPC steers again
        elif self.consecutive_fallbacks >= self.params.max_consecutive_fallbacks:
            self.safe_stop_latched = True
        if self.safe_stop_latched:
            # the QP failed N times in a row: brake at safe_stop_deceleration down to a standstill
            # (latched: the low-speed law does not drive off again while the QP fails), steered by
            # the kinematic law of _low_speed, which needs no QP: the measurement and the path are
            # fine, only the optimizer is not. Measured on the normal lap (QP failing from t = 10 s
            # at 22 m/s): the steering held instead let |e| grow 1.6 m before the car stood still.
            self.safe_stops += 1
            steer = self._kinematic_steering(m, proj.lateral_error, dpsi, float(kappa[0]))
            return ControlCommand(m.stamp_ns, steer, -self.params.safe_stop_deceleration,
                                  sol.front_force, tracking_error, proj.s, proj.lateral_error, dpsi, v_ref,
                                  alpha, sol, law="safe_stop", beta_ss_weight=used_weight)
        if low_speed:  # recovered while nearly standing: the low-speed law again
            return self._low_speed(m, proj, dpsi, float(kappa[0]), tracking_error, v_ref, a_ref, alpha,
                                   used_weight)
        accel = self.speed.update(v_ref, m.vx, a_ref, m.ay)
        return ControlCommand(m.stamp_ns, sol.steering_angle, accel, sol.front_force, tracking_error,
                              proj.s, proj.lateral_error, dpsi, v_ref, alpha, sol, beta_ss_weight=used_weight)

    def prepare(self, m: Measurement) -> None:
        """The part of :meth:`step` that does not need the condition: the projection, the
        previews and :meth:`~path_tracking_mpc.mpc.PathTrackingMPC.prepare`. A node calls it when
        the measurement arrives, while the classifier is still working; ``step(m, condition)``
        then reuses it. Without it step computes the same floats itself."""
        if m.implausible_field() is not None:
            return
        proj, dpsi, ux, _, kappa, _, _ = self._frame(m)
        if m.vx >= self.params.low_speed_threshold:
            self.mpc.prepare(m.sideslip, m.yaw_rate, dpsi, proj.lateral_error, ux, kappa)

    def _frame(self, m: Measurement):
        """Projection, heading error, Ux and the previews of ``m`` (computed once per measurement)."""
        cache = self._frame_cache
        if cache is not None and (cache[0] is m or cache[0] == m):
            return cache[1]
        proj = self._frenet.project(m.x, m.y)
        dpsi = self._frenet.heading_error(m.yaw, proj)
        ux = max(m.vx, self.params.min_speed)
        # Curvature previewed at the stations the car reaches at constant Ux (section II-A).
        stations = proj.s + ux * self._horizon_steps
        kappa = self.track.curvature(stations)
        v_ref = float(self.profile.speed_at(proj.s))
        a_ref = float(self.profile.acceleration_at(proj.s + max(m.vx, 0.0) * self._ff_preview))
        out = (proj, dpsi, ux, stations, kappa, v_ref, a_ref)
        self._frame_cache = (m, out)
        return out

    def _steered_without_qp(self, m: Measurement, delta: float, dpsi: float, lateral_error: float,
                            tracking_error: str, status: str) -> MpcSolution:
        """The MpcSolution of a step that a law other than the QP steered (a baseline, the
        excitation script, the low-speed law): no force, the state x = [beta, r, dpsi, e] held over
        the horizon as its prediction, zero slack; counted under ``status``."""
        npred = self.params.prediction_horizon
        x0 = np.array([m.sideslip if m.vx > 0.1 else 0.0, m.yaw_rate, dpsi, lateral_error])
        self.mpc.status_counts[status] = self.mpc.status_counts.get(status, 0) + 1
        return MpcSolution(front_force=0.0, steering_angle=delta, tracking_error=tracking_error,
                           status=status, solved=True, solve_time=0.0, iterations=0,
                           predicted_states=np.tile(x0, (npred + 1, 1)), predicted_forces=np.zeros(npred),
                           slack=np.zeros(4))

    def _baseline(self, m: Measurement, proj, dpsi: float, ux: float, kappa: float, v_ref: float,
                  a_ref: float) -> ControlCommand:
        """A baseline steering law (:mod:`.baselines`) and the same speed loop; no QP."""
        v, p = self.vehicle, self.params
        if self.mode == "kapania":
            delta = kapania_steering(v, p, ux, kappa, proj.lateral_error, dpsi)
        elif self.mode == "pure_pursuit":
            delta = pure_pursuit_steering(v, p, m, self.track, proj.s)
        else:
            delta = stanley_steering(v, p, m, self._frenet_front)
        sol = self._steered_without_qp(m, delta, dpsi, proj.lateral_error, self.mode, self.mode)
        accel = self.speed.update(v_ref, m.vx, a_ref, m.ay)
        return ControlCommand(m.stamp_ns, delta, accel, 0.0, self.mode, proj.s, proj.lateral_error, dpsi,
                              v_ref, float("nan"), sol, law=self.mode)

    def _excite(self, m: Measurement, proj, dpsi: float, kappa: float) -> ControlCommand:
        """The excitation manoeuvre (:mod:`.excitation`): scripted steering + gentle path keeping,
        the script's speed through the same speed loop; no QP. Its clock starts at this first step."""
        if self._excitation_t0 is None:
            self._excitation_t0 = m.time
        t = m.time - self._excitation_t0
        script = self.excitation
        delta = script.steering(t) + path_keeping_steering(self.vehicle, self.params, m.vx, kappa,
                                                           proj.lateral_error, dpsi)
        v_ref, a_ref = script.speed(t)
        sol = self._steered_without_qp(m, delta, dpsi, proj.lateral_error, EXCITATION, EXCITATION)
        accel = self.speed.update(v_ref, m.vx, a_ref, m.ay)
        return ControlCommand(m.stamp_ns, delta, accel, 0.0, EXCITATION, proj.s, proj.lateral_error, dpsi,
                              v_ref, float("nan"), sol, law=EXCITATION)

    def _kinematic_steering(self, m: Measurement, lateral_error: float, dpsi: float, kappa: float) -> float:
        """delta = atan(L kappa) - dpsi - atan(k e / (v + 1 m/s)): path curvature feedforward,
        heading and Stanley lateral feedback, defined at any speed (no model, no QP)."""
        v = max(m.vx, 0.0)
        return (math.atan(self.vehicle.wheelbase * kappa) - dpsi
                - math.atan(self.params.low_speed_lateral_gain * lateral_error / (v + 1.0)))

    def _low_speed(self, m: Measurement, proj, dpsi: float, kappa: float, tracking_error: str, v_ref: float,
                   a_ref: float, alpha: float, beta_ss_weight: float = math.nan) -> ControlCommand:
        """Near standstill (16) divides by Ux ~ 0: a kinematic law steers instead,
        delta = atan(L kappa) - dpsi - atan(k e / (v + 1 m/s)) (path curvature feedforward, heading
        and Stanley lateral feedback; well defined at v = 0). The speed loop runs as usual."""
        e = proj.lateral_error
        delta = self._kinematic_steering(m, e, dpsi, kappa)
        sol = self._steered_without_qp(m, delta, dpsi, e, tracking_error, LOW_SPEED)
        self.mpc.reset_plan()
        accel = self.speed.update(v_ref, m.vx, a_ref, m.ay)
        return ControlCommand(m.stamp_ns, delta, accel, 0.0, tracking_error, proj.s, e, dpsi, v_ref, alpha,
                              sol, law=LOW_SPEED, beta_ss_weight=beta_ss_weight)
