# ptmpc sweep (path_tracking_mpc/sweep.py): what a robustness sweep varies by default, the
# ranges its seeded random sampling draws from, the base set of the noise axis and the rules
# that name a run's failure. Not a ROS parameter file: only `ptmpc sweep` reads it
# (`ptmpc sweep --sweep-config FILE` reads another one).
#
# Each axis changes the car as it truly is (plant.*) or the demand (scenario.*); the controller
# and the speed planner keep believing vehicle.* (see the README, "Robustness sweep"):
#   friction       the road's true mu: plant.friction_scale = friction / vehicle.friction_coefficient
#   mass_scale     plant.mass_scale, and plant.yaw_inertia_scale by the same factor (the added or
#                  missing mass keeps the car's radius of gyration)
#   dead_time      plant.steering_dead_time (s)
#   steering_lag   plant.steering_time_constant (s)
#   steering_rate  plant.steering_rate_limit (rad/s)
#   noise          sensor noise: plant.noise_enabled = noise > 0, each plant.noise_*_std = noise x
#                  noise_base below (seed plant.noise_seed)
#   ac             a_c of (34): scenario.combined_acceleration_limit (m/s^2)
#   speed_scale    scenario.speed_scale: the planned speed profile times this
scenario: aggressive
controllers: [original, beta, beta_ss, switched, kapania, pure_pursuit, stanley]
# a grid sweep given no axis
default_grid:
  friction: [0.5, 0.6, 0.7, 0.8, 0.9, 0.95, 1.0, 1.1]   # 0.95: the shipped vehicle.friction_coefficient
  dead_time: [0.0, 0.025, 0.05, 0.075, 0.1]
# --samples N: each axis named on the command line is drawn uniformly between the smallest and
# the largest value given (one value: held); no axis named: every axis from these ranges
random_ranges:
  friction: [0.5, 1.1]
  mass_scale: [0.8, 1.2]
  dead_time: [0.0, 0.1]
  steering_lag: [0.02, 0.12]
  steering_rate: [0.4, 1.2]
  noise: [0.0, 2.0]
  ac: [4.0, 9.0]
  speed_scale: [0.9, 1.1]
random_decimals: 4            # drawn values are rounded to this many decimals (the CSV shows them exactly)
# noise = 1: the "realistic" set of the README's classifier note (a_y 0.1 m/s^2, r 0.005 rad/s)
noise_base:
  position: 0.02              # m
  yaw: 0.002                  # rad
  velocity: 0.05              # m/s
  yaw_rate: 0.005             # rad/s
  acceleration: 0.1           # m/s^2
# Failure classes, checked on the measured trace at speeds above check_min_speed (beta and the
# envelope mean nothing near standstill), in this order of severity:
failure:
  check_min_speed: 5.0        # m/s
  # spin-out: |beta| beyond this (rad; about twice the nominal aggressive lap's peak, 0.107) ...
  spin_sideslip: 0.2
  # ... or the heading error |dpsi| beyond this (rad, ~29 deg: the car points off the path)
  spin_heading_error: 0.5
  # lap not completed: the scenario's end rule says deviation or timeout (not completed)
  # envelope violation: the stability envelope (20)-(22) of the TRUE car (the plant's mu, mass and
  # rear stiffness) exceeded, |r| > g mu / Ux or |beta - b r / Ux| > alpha_r,sat, by more than
  # envelope_tolerance (share) for at least envelope_min_time (s) in a row
  envelope_tolerance: 0.1
  envelope_min_time: 0.2
