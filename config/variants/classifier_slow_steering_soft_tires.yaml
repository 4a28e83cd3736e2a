# The condition classifier ptmpc calibrate derived for slow_steering_soft_tires (issue 20), copied unchanged from
# the classifier.yaml of:
#   ptmpc calibrate --out DIR --params config/variants/slow_steering_soft_tires.yaml --paths 3 --validation-paths 1 --no-table3
# (training roads seed 1, held-out roads seed 10001; the switching test set's roads are seed 500).
# Used by ptmpc experiment switching for this car; apply it with --params after the car's own file.
# ptmpc calibrate: the condition classifier derived from data (calibrate.md).
# chosen: paper Table 1
# training roads (seed 1, 3 paths): mean switched / min(beta, beta_ss) RMS 1.006, within 1.02 x on 8 of 9 laps
# held-out roads (1 paths, never trained on): mean 1.144, within 1.02 x on 2 of 3 laps, below 0.95 x on 0
#   ptmpc experiment table3 --out DIR --params <this file>
/**:
  ros__parameters:
    mpc:
      switch_law: hard
    classifier:
      buffer_time: 0.2
      rms_window: 0.2
      yaw_acceleration_limits:
      - 0.25
      - 1.0
      lateral_jerk_limits:
      - 3.33
      - 10.0
      velocity_heading_error_limits:
      - 0.013
      - 0.04
      velocity_heading_error_rate_limits:
      - 0.03
      - 0.08
      weights:
      - 0.2
      - 0.2
      - 0.3
      - 0.3
      directions:
      - 1.0
      - 1.0
      - 1.0
      - 1.0
      transient_threshold: 0.5
      hysteresis: 0.0
      measurement_filter_time_constant: 0.0
      lateral_acceleration_weight: 0.0
      grip_utilization_weight: 0.0
      preview_curvature_weight: 0.0
      curvature_rate_weight: 0.0
      speed_weight: 0.0
      planned_grip_utilization_weight: 0.0
      gate_variable: none               # no gate (Fig. 9 alone)
