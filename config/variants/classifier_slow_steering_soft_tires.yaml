# The condition classifier ptmpc calibrate derived for slow_steering_soft_tires (issue 20), copied unchanged from
# the classifier.yaml of:
#   ptmpc calibrate --out DIR --params config/variants/slow_steering_soft_tires.yaml --paths 3 --validation-paths 1 --no-table3 --gates 2
#   (re-run 2026-12-21 with the second stage of mpc.switch_weight_rate: the same choice at rate 0 (its gate closed on every lap, so no rate changes a lap))
#   (re-run 2026-12-21 with each blend also tried with the curvature-rate ramp: the same choice, its limits the same to 1e-14)
# (training roads seed 1, held-out roads seed 10001; the switching test set's roads are seed 500).
# Used by ptmpc experiment switching for this car; apply it with --params after the car's own file.
# ptmpc calibrate: the condition classifier derived from data (calibrate.md).
# chosen: 1 x grip_utilization-@span_0.1_0.5, blend x 1, gate planned_grip_utilization-@lap_level
# training roads (seed 1, 3 paths): mean switched / min(beta, beta_ss) RMS 1.000, within 1.02 x on 9 of 9 laps
# held-out roads (1 paths, never trained on): mean 1.000, within 1.02 x on 3 of 3 laps, below 0.95 x on 0
#   ptmpc experiment table3 --out DIR --params <this file>
/**:
  ros__parameters:
    classifier:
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
      lateral_acceleration_limits:
      - 4.0
      - 8.0
      grip_utilization_limits:
      - 0.2705956802695649
      - 0.5310296243342083
      preview_curvature_limits:
      - 0.005
      - 0.02
      curvature_rate_limits:
      - 0.003
      - 0.012
      speed_limits:
      - 15.0
      - 30.0
      planned_grip_utilization_limits:
      - 0.0
      - 0.5365094693921348
      weights:
      - 0.0
      - 0.0
      - 0.0
      - 0.0
      directions:
      - 1
      - 1
      - 1
      - 1
      lateral_acceleration_weight: 0.0
      lateral_acceleration_direction: 1
      grip_utilization_weight: 1.0
      grip_utilization_direction: -1
      preview_curvature_weight: 0.0
      preview_curvature_direction: 1
      curvature_rate_weight: 0.0
      curvature_rate_direction: 1
      speed_weight: 0.0
      speed_direction: 1
      planned_grip_utilization_weight: 0.0
      planned_grip_utilization_direction: -1
      transient_threshold: 0.5
      hysteresis: 0.0
      gate_variable: planned_grip_utilization
      gate_law: and
      plan_window: lap
    mpc:
      switch_law: blend
      blend_weight_scale: 1.0
      switch_weight_rate: 0.0
