# Vehicle and plant parameters (ROS 2 parameter-file format).
# Read by every node (--ros-args --params-file config/vehicle.yaml) and by the in-process
# experiments (path_tracking_mpc.config.load_params). This file is the one source of truth.
/**:
  ros__parameters:
    vehicle:
      # Table 2 of the paper.
      mass: 1230.0                       # kg
      yaw_inertia: 1343.1                # kg m^2
      cg_to_front_axle: 1.04             # m (a)
      cg_to_rear_axle: 1.56              # m (b)
      front_cornering_stiffness: 48840.0 # N/rad
      rear_cornering_stiffness: 32887.0  # N/rad
      friction_coefficient: 0.95         # -
      gravity: 9.81                      # m/s^2
      # Table 2's stiffness is read as PER TIRE: the "2 C_r" and "2 F_yf" in (16) sum two
      # tires per axle, and per tire C/Fz is 13.5 1/rad front and 13.6 1/rad rear (a plausible
      # normalized stiffness); per axle it would be 6.7 1/rad, softer than any road tire.
      # per_axle divides both values by two.
      cornering_stiffness_convention: per_tire
      # Beyond Table 2: what is known of the car (a data sheet). The speed planner and the speed
      # loop bound the longitudinal demand with these (path_tracking_mpc/drive_limits.py); the
      # double_track plant is built from the same values. Values of a 1230 kg FWD compact car.
      cg_height: 0.50                    # m, compact sedan
      # Full lock, road-wheel angle: the car's, so the planner and the path publisher refuse a curvature
      # it cannot turn (tan(delta_max) / L) and the plant's actuator stops there.
      steering_angle_limit: 0.55         # rad
      track_width_front: 1.48            # m
      track_width_rear: 1.46             # m
      roll_stiffness_front_share: 0.55   # -, front anti-roll bias of a mildly understeering car
      max_drive_power: 120000.0          # W, caps traction force at speed
      drive_front_share: 1.0             # -, front-wheel drive: 60 % of the weight on the front axle is a front-engined FWD compact
      brake_front_share: 0.75            # -, above the dynamic front load share at 0.8 g (74 %): proportioning keeps the rear from saturating first
      drag_area: 0.70                    # m^2, Cd*A = 0.30 * 2.3 m^2
      air_density: 1.2                   # kg/m^3
      rolling_resistance: 0.012          # -, passenger tire on asphalt
    plant:
      # Plant-only parameters: the simulator's own physics and actuators, which the controller
      # and the planner never read (load-sensitivity shape, lags, brake system, noise).
      model: double_track                # double_track (default) | bicycle (the MPC's own model)
      integration_step: 0.001            # s, fixed-step RK4; 20x finer than control
      compiled: true                     # RK4 compiled with numba (pip extra "fast"); false or numba missing: pure Python, same results to 1e-9
      load_transfer_time_constant: 0.05  # s, lag of load transfer: a lumped stand-in for roll/pitch dynamics
      stiffness_load_peak: 2.0           # Fz/Fz_static where cornering stiffness peaks (degressive, Magic-Formula shape)
      steering_time_constant: 0.04       # s, first-order lag of an EPS position loop
      steering_rate_limit: 0.8           # rad/s road-wheel angle (~46 deg/s, EPS limit)
      steering_dead_time: 0.0            # s, extra transport delay (0 = none)
      # Real time (lockstep waits instead): with no valid command for this long (sim time) the
      # plant holds the steering and brakes to a stop, and says so on /plant/status and
      # /diagnostics, whoever started the nodes (the car-side safety a real drive-by-wire has).
      command_timeout: 0.1               # s
      # m/s^2: 20 m/s to a standstill in about 2.9 s. Not harder: the watchdog holds the steering
      # (the car knows no path), and measured at 9 m/s^2 in a curve of the normal lap the rear
      # slid and |e| grew 1.5 m; at 8 m/s^2 it grew 0.4 m.
      watchdog_deceleration: 8.0
      # s of sim time: a command answering a measurement older than this (a stalled controller's
      # backlog) is ignored: it neither steers nor releases the watchdog. Above the loop's worst
      # legitimate age (~0.17 s with 50 ms on every hop, ptmpc faults link_delay_50ms).
      max_command_age: 0.5
      drive_time_constant: 0.15          # s, powertrain/brake force build-up
      max_brake_deceleration: 10.0       # m/s^2, brake system capability (tires limit first)
      wheel_radius: 0.31                 # m, 205/55 R16
      noise_enabled: false               # seeded Gaussian sensor noise
      noise_seed: 1
      noise_position_std: 0.0            # m
      noise_yaw_std: 0.0                 # rad
      noise_velocity_std: 0.0            # m/s
      noise_yaw_rate_std: 0.0            # rad/s
      noise_acceleration_std: 0.0        # m/s^2
      # The car as it truly is, against vehicle.* above (which the controller and the planner
      # are told): each scales the vehicle value in the plant only. 1 = the car is as described.
      # Robustness sweeps (ptmpc sweep) and identification tests (ptmpc identify) change them.
      mass_scale: 1.0
      yaw_inertia_scale: 1.0
      front_stiffness_scale: 1.0
      rear_stiffness_scale: 1.0
      friction_scale: 1.0
