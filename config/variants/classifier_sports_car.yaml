# The condition classifier ptmpc calibrate derived for sports_car (issue 20), copied unchanged from
# the classifier.yaml of:
#   ptmpc calibrate --out DIR --params config/variants/sports_car.yaml --paths 3 --validation-paths 1 --no-table3 --gates 2
#   (re-run 2026-12-21 with each blend also tried with the curvature-rate ramp: the grip ramp q10-q90 plus the curvature rate, OR-gated by the plan's grip use over the preview (training 0.991; the OR-gated grip blend that shipped before 0.995))
# (training roads seed 1, held-out roads seed 10001; the switching test set's roads are seed 500).
# Used by ptmpc experiment switching for this car; apply it with --params after the car's own file.
# ptmpc calibrate: the condition classifier derived from data (calibrate.md).
# chosen: 1 x grip_utilization-@span_0.1_0.9 + 1 x curvature_rate+@span_0_0.9, blend x 1, or gate planned_grip_utilization-@paper_70
# training roads (seed 1, 3 paths): mean switched / min(beta, beta_ss) RMS 0.991, within 1.02 x on 9 of 9 laps
# held-out roads (1 paths, never trained on): mean 0.998, within 1.02 x on 3 of 3 laps, below 0.95 x on 0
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
      - 0.29154511524569954
      - 0.7334801168974072
      preview_curvature_limits:
      - 0.005
      - 0.02
      curvature_rate_limits:
      - 0.0
      - 0.021017809993009375
      speed_limits:
      - 15.0
      - 30.0
      planned_grip_utilization_limits:
      - 0.5189509776665739
      - 0.6672226855713095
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
      curvature_rate_weight: 1.0
      curvature_rate_direction: 1
      speed_weight: 0.0
      speed_direction: 1
      planned_grip_utilization_weight: 0.0
      planned_grip_utilization_direction: -1
      transient_threshold: 0.5
      hysteresis: 0.0
      gate_variable: planned_grip_utilization
      gate_law: or
      plan_window: preview
    mpc:
      switch_law: blend
      blend_weight_scale: 1.0
      switch_weight_rate: 0.0
