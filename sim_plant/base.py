"""Common machinery of the plant simulators: zero-order hold, fixed-step RK4 driver, sensors.

A plant stands in for CarSim in the paper's validation (Section V): it receives the road-wheel
steering command ``delta`` (rad) and a longitudinal acceleration command (m/s^2, turned into a
drive/brake force request ``m a_cmd``), holds both constant over ``duration`` (zero-order hold,
as a sampled controller does) and integrates its own equations of motion with a fixed-step
classical RK4 at ``plant.integration_step``. Fixed step, not adaptive: runs are bit-reproducible
and the step count per control period is an integer.

The body states shared by every plant are the pose X, Y, psi of the CG in the map and the
body-frame velocities vx, vy and yaw rate r at the CG (the states of (1)-(2) with
beta = atan(vy / vx)). :meth:`Plant.measure` reports them as
:class:`~path_tracking_mpc.measurement.Measurement`, plus what an IMU at the CG reads:
``ax = dvx/dt - r vy`` and ``ay = dvy/dt + r vx`` (the sum of external forces over m, gravity
removed), evaluated at the current state with the held inputs, and the actual road-wheel angle.
Optional Gaussian noise is drawn from a numpy Generator seeded with ``plant.noise_seed``
(re-seeded by :meth:`Plant.reset`, so a run from a reset is reproducible); with noise disabled
the true values are returned exactly and no random numbers are drawn.
"""

from __future__ import annotations

import math
import warnings
from abc import ABC, abstractmethod

import numpy as np

from path_tracking_mpc.config import PlantParams, VehicleParams
from path_tracking_mpc.measurement import Measurement, wrap_angle

NS_PER_S = 1_000_000_000


class Plant(ABC):
    """A simulated vehicle: ``reset``, then ``step`` (ZOH + RK4) and ``measure`` alternately."""

    #: name used by :func:`sim_plant.make_plant` (``plant.model``)
    model_name = ""

    def __init__(self, vehicle: VehicleParams, plant: PlantParams):
        self.vehicle = vehicle
        self.params = plant
        self.integration_step = float(plant.integration_step)
        #: True when the RK4 loop runs compiled (``plant.compiled`` and numba importable)
        self.compiled = self._want_compiled()
        self._rng = None
        # body states common to all plants
        self._X = self._Y = self._psi = 0.0
        self._vx = self._vy = self._r = 0.0
        self._delta = 0.0
        # held (zero-order hold) inputs
        self._steer_cmd = 0.0
        self._accel_cmd = 0.0
        self._stamp_ns = 0
        self._setup()
        self.reset(0.0, 0.0, 0.0, 0.0)

    # --- public API ------------------------------------------------------------------------

    def reset(self, x: float, y: float, yaw: float, vx: float, vy: float = 0.0,
              yaw_rate: float = 0.0, steering_angle: float = 0.0, stamp_ns: int = 0) -> None:
        """Place the car; the held commands become ``steering_angle`` and zero acceleration."""
        values = (x, y, yaw, vx, vy, yaw_rate, steering_angle)
        if not all(math.isfinite(float(v)) for v in values):
            raise ValueError(f"reset state must be finite, got {values}")
        self._X, self._Y, self._psi = float(x), float(y), float(yaw)
        self._vx, self._vy, self._r = float(vx), float(vy), float(yaw_rate)
        self._delta = self._clamp_steer(float(steering_angle))
        self._steer_cmd = self._delta
        self._accel_cmd = 0.0
        self._stamp_ns = int(stamp_ns)
        self._rng = np.random.default_rng(self.params.noise_seed)
        self._reset_extra()

    def step(self, steering_command: float, acceleration_command: float, duration: float) -> None:
        """Hold both commands for ``duration`` (s, a multiple of the integration step) and integrate.

        ``steering_command``: desired road-wheel angle (rad); ``acceleration_command``: desired
        longitudinal acceleration (m/s^2), requested from the powertrain/brakes as ``m a_cmd``.
        ``duration = 0`` only latches the commands (they then count as the held inputs of
        :meth:`measure`); the stamp advances by ``round(duration * 1e9)`` ns.
        """
        steering_command = float(steering_command)
        acceleration_command = float(acceleration_command)
        duration = float(duration)
        if not (math.isfinite(steering_command) and math.isfinite(acceleration_command)):
            raise ValueError(f"commands must be finite, got {steering_command}, {acceleration_command}")
        if not math.isfinite(duration) or duration < 0.0:
            raise ValueError(f"duration must be finite and >= 0, got {duration}")
        h = self.integration_step
        n = round(duration / h)
        if abs(n * h - duration) > 1e-6 * h:
            raise ValueError(f"duration {duration} s is not a multiple of the integration step {h} s")
        self._steer_cmd = steering_command
        self._accel_cmd = acceleration_command
        if n:
            self._integrate(n, steering_command, acceleration_command)
        self._stamp_ns += round(duration * 1e9)

    def measure(self) -> Measurement:
        """Sensor outputs now: pose, CG velocities, yaw rate, IMU ax/ay, road-wheel angle."""
        ax, ay = self._body_accelerations()
        x, y, yaw = self._X, self._Y, self._psi
        vx, vy, r = self._vx, self._vy, self._r
        p = self.params
        if p.noise_enabled:
            n = self._rng.standard_normal(8)
            x += p.noise_position_std * float(n[0])
            y += p.noise_position_std * float(n[1])
            yaw += p.noise_yaw_std * float(n[2])
            vx += p.noise_velocity_std * float(n[3])
            vy += p.noise_velocity_std * float(n[4])
            r += p.noise_yaw_rate_std * float(n[5])
            ax += p.noise_acceleration_std * float(n[6])
            ay += p.noise_acceleration_std * float(n[7])
        return Measurement(stamp_ns=self._stamp_ns, x=x, y=y, yaw=wrap_angle(yaw), vx=vx, vy=vy,
                           yaw_rate=r, ax=ax, ay=ay, steering_angle=self._delta)

    @property
    def true_state(self) -> dict:
        """Noise-free state (``yaw`` wrapped, ``yaw_continuous`` as integrated)."""
        ax, ay = self._body_accelerations()
        out = {
            "stamp_ns": self._stamp_ns, "time": self._stamp_ns / NS_PER_S,
            "x": self._X, "y": self._Y, "yaw": wrap_angle(self._psi), "yaw_continuous": self._psi,
            "vx": self._vx, "vy": self._vy, "yaw_rate": self._r, "ax": ax, "ay": ay,
            "steering_angle": self._delta, "sideslip": self.sideslip,
            "steering_command": self._steer_cmd, "acceleration_command": self._accel_cmd,
        }
        out.update(self._extra_state())
        return out

    def tire_utilization(self) -> tuple[float, float] | None:
        """(front, rear) share of the friction limit in use, for the metrics; None: not modelled."""
        return None

    @property
    def sideslip(self) -> float:
        """True beta = atan2(vy, vx) at the CG (the state beta of (1))."""
        return math.atan2(self._vy, self._vx)

    @property
    def stamp_ns(self) -> int:
        return self._stamp_ns

    @property
    def time(self) -> float:
        return self._stamp_ns / NS_PER_S

    @property
    def steering_angle(self) -> float:
        """Actual road-wheel angle (rad)."""
        return self._delta

    # --- for subclasses --------------------------------------------------------------------

    def _want_compiled(self) -> bool:
        """``plant.compiled``, unless numba is missing: then warn and use the pure-Python loop."""
        if not self.params.compiled:
            return False
        from . import _kernels  # optional numba (extra "fast"): without it the plain-Python RK4 runs

        if not _kernels.AVAILABLE:
            warnings.warn(f"plant.compiled is true but numba is not importable ({_kernels.IMPORT_ERROR}): "
                          f"the {self.model_name} plant runs its pure-Python RK4 (same results, "
                          "~10x slower); `pip install numba` (extra \"fast\") to compile it",
                          RuntimeWarning, stacklevel=3)
            return False
        return True

    def _clamp_steer(self, delta: float) -> float:
        lim = self.vehicle.steering_angle_limit
        return min(lim, max(-lim, delta))

    def _setup(self) -> None:
        """Precompute model constants (called once by ``__init__``, before the first reset)."""

    def _reset_extra(self) -> None:
        """Reset model-specific states (called at the end of :meth:`reset`)."""

    def _extra_state(self) -> dict:
        return {}

    @abstractmethod
    def _integrate(self, n_steps: int, steering_command: float, acceleration_command: float) -> None:
        """Advance ``n_steps`` RK4 steps of ``integration_step`` with the commands held."""

    @abstractmethod
    def _body_accelerations(self) -> tuple[float, float]:
        """(ax, ay) an IMU at the CG reads, at the current state and held inputs."""
