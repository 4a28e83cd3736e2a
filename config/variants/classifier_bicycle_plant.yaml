# The condition classifier ptmpc calibrate derived for bicycle (issue 20), copied unchanged from
# the classifier.yaml of:
#   ptmpc calibrate --out DIR --plant bicycle --paths 3 --validation-paths 1 --no-table3 --gates 2
#   (re-run 2026-12-21 with the second stage of mpc.switch_weight_rate: the same classifier, w ramped at 2 1/s (training 0.961 against 0.962 stepped))
#   (re-run 2026-12-21 with each blend also tried with the curvature-rate ramp: the same choice, its limits the same to 1e-11; the best of those blends 1.217)
# (training roads seed 1, held-out roads seed 10001; the switching test set's roads are seed 500).
# Used by ptmpc experiment switching for this car; apply it with --params after the car's own file.
# ptmpc calibrate: the condition classifier derived from data (calibrate.md).
# chosen: 1 x grip_utilization-@split + 0.5 x velocity_heading_error+@split, h 0.2, w rate 2 1/s
# training roads (seed 1, 3 paths): mean switched / min(beta, beta_ss) RMS 0.961, within 1.02 x on 9 of 9 laps
# held-out roads (1 paths, never trained on): mean 1.017, within 1.02 x on 2 of 3 laps, below 0.95 x on 0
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
      - 0.00020708170212756336
      - 0.000285093114803483
      velocity_heading_error_rate_limits:
      - 0.03
      - 0.08
      lateral_acceleration_limits:
      - 4.0
      - 8.0
      grip_utilization_limits:
      - 0.7560910301233702
      - 0.853882503720711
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
      - 0.537
      - 0.697
      weights:
      - 0.0
      - 0.0
      - 0.5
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
      planned_grip_utilization_direction: 1
      transient_threshold: 0.5
      hysteresis: 0.2
      gate_variable: none
      gate_law: and
      plan_window: preview
    mpc:
      switch_law: hard
      blend_weight_scale: 1.0
      switch_weight_rate: 2.0
