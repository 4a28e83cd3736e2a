# Controller, classifier and speed-loop tuning (ROS 2 parameter-file format).
/**:
  ros__parameters:
    mpc:
      mode: switched                 # original (y1) | beta (y2) | beta_ss (y3) | switched (y2/y3)
      # Not in the paper: how switched uses alpha. hard: y3 while transient, else y2 (IV-B);
      # blend: [dpsi + (1 - w) beta + w beta_ss, e], w = blend_weight_scale x alpha.
      # Shipped: the gated blend ptmpc calibrate chose for this car (README, "The switch"); the
      # paper's hard switch with Table 1: config/variants/paper_table1_classifier.yaml.
      switch_law: blend
      blend_weight_scale: 1.0
      # Not in the paper: w (0 = y2, 1 = y3) moves at most this fast, a bumpless transfer between
      # the two errors (controller.SwitchWeight). 0: w steps, as the paper's switch does. 0 is
      # calibrate's choice for this car: 1 and 2 1/s tie with it on the training roads (0.988).
      switch_weight_rate: 0.0        # 1/s
      sample_time: 0.02              # s, Ts of (31)
      control_horizon: 15            # Nc of (31)
      prediction_horizon: 50         # Np of (31)
      weight_heading: 1000.0         # Q[0,0] of (31), on the heading-type error (rad)
      weight_lateral: 5.0            # Q[1,1] of (31), on e (m)
      weight_force_rate: 10.0        # R of (31), on delta F_yf in force_unit
      weight_slack: [10.0, 10.0, 10.0, 10.0]  # W of (31), one per envelope row of (26)
      # (31) is balanced only with forces in kN: with R = 10 on N^2 a 100 N step would cost
      # 1e5, a million times a 0.1 m deviation, and the controller would never steer.
      force_unit: 1000.0             # N per QP force unit
      # Slew limit of (28) from the actuator: C_f * steering_rate_limit * Ts per tire. A plan
      # faster than the steering can follow is not drivable (growing yaw oscillation at speed).
      steering_rate_limit: 0.8       # rad/s, road-wheel rate the controller may plan with
      # F_yf,max of (30): mu * Fz_f per tire times this factor.
      front_force_limit_factor: 1.0  # -
      envelope_enabled: true         # stability envelope (20)-(23), (26)
      envelope_horizon: 15           # steps; (26) constrains i = k..k+Nc-1
      slack_quadratic_weight: 10000.0 # extra quadratic slack cost; keeps the QP strictly convex
      linearization_slip_epsilon: 1.0e-4  # rad; below this |alpha_ss - alpha| (8) uses the tangent
      # beta_ss of (13) for y3's offset d3 of (17). step = from kappa and Ux at step k, constant
      # over the horizon (the paper: "known at each sampling instant ... a priori", d3 constant in
      # (17)); curvature_preview = at the curvature previewed for each horizon step;
      # profile_preview = at the previewed curvature and the profile's speed there;
      # measured_lateral_acceleration = F_yr^ss of (7) from the measured a_y. README: y3 readings.
      beta_ss_source: step
      # Not in the paper: the steering actuator's lag (plant.steering_time_constant) is a delay the
      # 4-state model does not have; the horizon starts from x0 predicted over this delay with
      # the forces already sent (as Autoware's MPC does). 0 gives the paper's controller exactly.
      input_delay: 0.04              # s
      min_speed: 3.0                 # m/s, model (16) divides by Ux; below this Ux is clamped
      # Not in the paper: at and near standstill (16) is not defined; below this speed a kinematic
      # law steers instead: delta = atan(L kappa) - dpsi - atan(k e / (v + 1 m/s)) (Stanley-like),
      # reported as law "low_speed" (and counted in qp_status_counts).
      low_speed_threshold: 1.0       # m/s
      low_speed_lateral_gain: 1.0    # 1/s, k of that law
      # Not in the paper: after this many unsolved QPs in a row (each applies the shifted previous
      # plan, counted as "fallback: <reason>") the controller sends the safe command: braking at
      # safe_stop_deceleration, steered by the low-speed kinematic law (no QP needed), latched down
      # to a standstill until a QP solves again (law "safe_stop"). A bad measurement is answered
      # with steering held at the last command and the same braking. 8.4 m/s^2 = 0.9 mu g of the
      # shipped car: an emergency stop that leaves the tires some lateral grip. Measured on the
      # normal lap with every QP failing from t = 10 s (22.5 m/s), at rest after / |e| growth:
      # 8.0 -> 3.2 s / 0.08 m, 8.4 -> 2.98 s / 0.08 m, 9.0 -> the car slid, 6.5 s / 1.7 m. The
      # stop takes v / a plus ~0.3 s (brake lag 0.15 s, brakes fade below 1 m/s): from above
      # ~22 m/s no deceleration within the tires' grip stops the car inside 3 s.
      max_consecutive_fallbacks: 5
      safe_stop_deceleration: 8.4    # m/s^2
      # Baselines, not in the paper (mpc.mode kapania | pure_pursuit | stanley; baselines.py):
      # the same speed loop, no QP. Gains from their sources, not tuned for this car:
      # Kapania & Gerdes (2015), VSD 53(12), on an Audi TTS: k_p 0.053 rad/m, x_la 14.2 m.
      kapania_gain: 0.053            # rad/m
      kapania_lookahead: 14.2        # m
      # Pure pursuit (Coulter 1992) with the speed-scaled lookahead of Snider (2009,
      # CMU-RI-TR-09-08): Ld = k Ux, at least Ld_min. Snider tunes k per vehicle; 1 s and 5 m are
      # our choice, not tuned on the laps.
      pure_pursuit_lookahead_time: 1.0   # s
      pure_pursuit_min_lookahead: 5.0    # m
      # Stanley, Hoffmann et al. (2007), ACC: k = 2.5 1/s; the softening k_soft 1 m/s is ours.
      stanley_gain: 2.5              # 1/s
      stanley_softening: 1.0         # m/s
      # mpc.mode excitation (path_tracking_mpc/excitation.py; `ptmpc excite`): not a path tracker
      # but the manoeuvre that records a bag for `ptmpc identify`. At each speed in turn the car
      # settles, then drives one "1-2-1" steering event per lateral acceleration below: +A for T,
      # -A for 2T, +A for T (heading and lateral offset return to ~0 by themselves), then rests.
      # A = a_y (L + K U^2) / U^2, the steady steer for that a_y at the segment's speed (K the
      # understeer gradient of vehicle.*), at most excitation_max_steering. The steps of 2A are
      # what ask the steering for more than its rate: at 8 m/s, 3 m/s^2 gives A = 0.12 rad, a
      # 0.24 rad step. A gentle path-keeping feedback (-k_psi dpsi - atan(k e / (v + 1))) is added
      # throughout; gentle so that the scripted steps dominate the command. The speeds are held by
      # the same PID speed loop, ramping between them at the acceleration below.
      excitation_speeds: [8.0, 14.0, 20.0]             # m/s
      excitation_speed_change_acceleration: 1.5        # m/s^2
      excitation_settle_time: 5.0                      # s at each speed before its events (incl. the ramp)
      excitation_lateral_accelerations: [1.5, 3.0, 4.5]  # m/s^2: below half of mu g, the tires' linear range
      excitation_max_steering: 0.15                    # rad road wheel
      excitation_hold_time: 0.5                        # s, T of +A (T), -A (2T), +A (T)
      excitation_rest_time: 2.0                        # s after each event
      excitation_heading_gain: 0.3                     # -
      excitation_lateral_gain: 0.2                     # 1/s
      # QP backend (path_tracking_mpc/qp_solvers.py). daqp = dense dual active set, the exact
      # optimum of the 19-variable QP in ~0.04 ms (`ptmpc bench`); osqp = ADMM, the design card's
      # solver (~0.5 ms, ~130 iterations). Both stop at an iteration bound, never on wall time.
      qp_solver: daqp
      daqp_max_iter: 1000            # active-set iterations (one constraint added/removed each)
      daqp_primal_tol: 1.0e-6        # DAQP primal feasibility tolerance (QP units)
      daqp_dual_tol: 1.0e-12         # DAQP dual feasibility tolerance
      osqp_eps_abs: 1.0e-6
      osqp_eps_rel: 1.0e-6
      osqp_max_iter: 4000
      # Not in the paper: the per-step prediction (18) and QP fill (25)-(28) compiled with numba
      # (path_tracking_mpc/mpc_kernels.py; pip extra "fast"). false or numba missing: the numpy
      # references, the same QP to ~1e-13 and ~0.1 ms slower per step (`ptmpc bench`).
      compiled: true
    classifier:
      buffer_time: 0.2               # s, Tb: alpha is recomputed every Tb and held between
      rms_window: 0.2                # s, window of the RMS of each variable
      # Table 1: L1, L2 of each variable. Its weights [0.2, 0.2, 0.3, 0.3] are the paper's
      # (config/variants/paper_table1_classifier.yaml); the calibrated classifier shipped here
      # gives them 0 and reads grip_utilization and curvature_rate (below).
      yaw_acceleration_limits: [0.25, 1.0]          # rad/s^2
      lateral_jerk_limits: [3.33, 10.0]             # m/s^3
      velocity_heading_error_limits: [0.013, 0.04]  # rad
      velocity_heading_error_rate_limits: [0.03, 0.08]  # rad/s
      weights: [0.0, 0.0, 0.0, 0.0]
      directions: [1, 1, 1, 1]       # not in the paper: -1 inverts a membership (1 - mu)
      transient_threshold: 0.5       # alpha >= this is transient (switch flag 1)
      hysteresis: 0.0                # not in the paper: band around the threshold (0: the paper's test)
      # Not in the paper: first-order low-pass (s) of r, a_y and dphi before the finite
      # differences, for noisy sensors. 0 = the paper's classifier on raw signals.
      measurement_filter_time_constant: 0.0
      # Not in the paper: candidate variables beside Table 1's, for a classifier learned from data
      # (docs/paper_notes.md, "Classifier variables beyond Table 1"). Each is computed every step
      # and published on /classifier/condition; its RMS over rms_window goes through Fig. 8's
      # membership with its own [L1, L2], inverted (1 - mu) with direction -1 (a high value meaning
      # y2), and enters alpha of Fig. 9 with its weight beside Table 1's. Weight 0: no part in
      # alpha. grip_utilization, curvature_rate and the gate by planned_grip_utilization are ptmpc
      # calibrate's choice for this car (`ptmpc calibrate --out DIR --no-table3 --gates 2`, seed 1:
      # alpha the mean of the grip ramp, falling between the 10 % and 90 % quantiles of its RMS on
      # the training roads, and the curvature-rate ramp, rising from 0 to its 90 % quantile (y3 in
      # curvature transitions); the gate between the planned peak grip use of the highest a_y level
      # whose laps y3 wins most (5 m/s^2) and of the next (6.5), where y2 begins to win; rounded to
      # 3 significant digits). The other limits are round placeholders, not calibrated.
      preview_time: 0.5              # s, the path read at s + vx * this by the two below
      lateral_acceleration_limits: [4.0, 8.0]     # m/s^2, |a_y| (IMU)
      lateral_acceleration_weight: 0.0
      lateral_acceleration_direction: 1
      grip_utilization_limits: [0.271, 0.823]     # -, sqrt(a_x^2 + a_y^2) / (mu g), mu g of vehicle.*
      grip_utilization_weight: 1.0
      grip_utilization_direction: -1              # a high grip use means y2 (the measured beta)
      preview_curvature_limits: [0.005, 0.02]     # 1/m, |kappa| of the path at s + vx * preview_time
      preview_curvature_weight: 0.0
      preview_curvature_direction: 1
      curvature_rate_limits: [0.0, 0.0236]        # 1/(m s), |dkappa/ds| vx there
      curvature_rate_weight: 1.0                  # with grip_utilization's: alpha their mean
      curvature_rate_direction: 1
      speed_limits: [15.0, 30.0]                  # m/s, vx
      speed_weight: 0.0
      speed_direction: 1
      # the plan's grip use: the peak of U_xd^2 |kappa| / (mu g) of the speed profile over the next
      # plan_preview_time of driving (classifier.py). 2 s: a corner is seen before its braking zone.
      plan_preview_time: 2.0                      # s
      # not in the paper: preview (the peak above) or lap (the peak of the whole profile, one value
      # per lap: the reading calibrate's lap-level gate is derived at). lap: calibrate's choice for
      # this car's lap-level gate (read over the preview, its limits opened the gate on every
      # straight of the aggressive lap: 11.8 switches per training lap, 5.3 with lap)
      plan_window: lap
      planned_grip_utilization_limits: [0.537, 0.697]  # -, of the speed profile ahead
      planned_grip_utilization_weight: 0.0
      planned_grip_utilization_direction: -1      # a lap planned near the grip limit closes the switch
      # not in the paper: none, or the candidate whose membership g meets alpha by gate_law:
      # here the plan closes the blend to y2 where the lap is driven near the grip limit
      gate_variable: planned_grip_utilization
      # not in the paper: and = alpha g (the gate can only close the switch toward y2), or =
      # alpha + g - alpha g (it can only open it toward y3: a car whose y3 wins every lap planned
      # far from the limit, e.g. config/variants/sports_car.yaml). and: this car's calibrated choice
      gate_law: and
    speed_controller:
      kp: 1.0                        # 1/s on speed error
      ki: 0.2                        # 1/s^2
      kd: 0.0                        # -
      integral_limit: 5.0            # m/s, clamp on the integral of speed error
      # m/s^2 command saturation; the upper one is further held to the drive budget of
      # drive_limits.py when speed_profile.drive_limits_enabled, and the integral is frozen
      # whenever the command is held at a limit (conditional integration: no windup)
      acceleration_limits: [-10.0, 6.0]
      feedforward: true              # add a_ref(s) of the speed profile
      # Not in the paper: a_ref read at s + v * this, the powertrain's force build-up time
      # (a car's data: ~0.15 s), so the car does not fall behind each acceleration ramp.
      feedforward_preview_time: 0.15 # s
      # Not in the paper: add drag + rolling + cornering resistance of the drive model
      # (drive_limits.py); the integral then corrects only model error.
      resistance_feedforward: true
    speed_profile:
      # Not in the paper (README, "A speed demand the car can drive"): the profile's a_x is bounded
      # by the powertrain and the driven wheels' friction ellipse (drive_limits.py, from vehicle.*),
      # and the speed loop's command by the same budget. false = the paper's a_c-only profile.
      drive_limits_enabled: true
      friction_utilization: 0.9      # share of mu Fz at a driven wheel the planner may budget
      power_utilization: 0.9         # share of vehicle.max_drive_power the planner may budget
    identify:
      # `ptmpc identify` (path_tracking_mpc/identify.py), read by no node: the car's steering
      # actuator and tires from a recorded run. README: "Identify a car".
      min_speed: 5.0                 # m/s; slower samples are left out of the tire fit (slip angles ill-defined)
      # When the run shows no bend of the tire curve (mu not determined), the stiffness is fitted
      # with mu of vehicle.* on the samples with |a_y| <= this share of mu g only.
      linear_region_share: 0.5
      # m/s^2: tire fit only where the car held its speed. Braking and driving in corners shift
      # load and use friction for F_x, which the single-track model has not. Measured on the
      # variant's laps: front stiffness -11 % (aggressive) and -4 % (normal) from all samples,
      # -6 % and +1 % with this.
      max_longitudinal_acceleration: 0.5
      max_dead_time: 0.3             # s, actuator search range of the dead time ...
      max_time_constant: 0.5         # s, ... of the first-order lag ...
      rate_limit_bounds: [0.05, 5.0] # rad/s, ... and of the rate limit (log-spaced)
      grid_points: 12                # per axis of the first actuator grid (12^3 actuators simulated at once)
      refine_iterations: 8           # zoomed grids around the best point (each halves the spacing)
      min_rate_limited_time: 0.3     # s at the rate limit in the fitted actuator before the rate counts as identified
      # An estimate enters identified.yaml only if its uncertainty (the larger of the standard
      # error, inflated for correlated residuals, and half the split-half difference) is at most
      # this share of its value; otherwise identify.md says it is not identifiable, and why.
      max_relative_uncertainty: 0.1
      friction_min_utilization: 0.9  # mu only where an axle used this share of its fitted mu Fz
      split_block_time: 2.0          # s, the split-half check: even vs odd blocks of this length
      # The tire model check: the Fiala fit's stiffness against the slope at zero slip of a curve of
      # no assumed shape (F = -(c1 t + c2 |t| t + c3 t^3), t = tan(alpha)) on the samples with
      # |F| <= linear_region_share mu Fz. Their gap always widens the stiffness uncertainty; when the
      # lack-of-fit F test of the Fiala curve against the general one (residual sums of squares,
      # samples discounted for autocorrelation) rejects at this level, the report warns that the
      # tires do not fit the Fiala model.
      model_misfit_significance: 0.001
      # s, tire fit: one zero-phase first-order low-pass of vx, vy, r, a_y and delta before dr/dt,
      # for noisy sensors (noise in dr/dt biases I_zz low); 0 = the raw signals (the simulator)
      signal_filter_time_constant: 0.0
