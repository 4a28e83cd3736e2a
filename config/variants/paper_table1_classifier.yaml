# The paper's condition classifier and switch exactly (sections IV-A, IV-B): the hard switch,
# Table 1's four variables with its L1/L2 and weights, alpha recomputed every Tb = 0.2 s over the samples since the last update (IV-B),
# transient at alpha >= 0.5, raw signals, and no candidate variable taking part in alpha (each
# classifier.<name>_weight 0; their limits and directions then change nothing). It equals the
# shipped config/controller.yaml, so Table 3 with it is the README's Table 3 to the digit; it stays
# the paper's classifier whatever the shipped one becomes:
#   ptmpc experiment table3 --out DIR --params config/variants/paper_table1_classifier.yaml
/**:
  ros__parameters:
    mpc:
      switch_law: hard               # IV-B: y3 while transient, else y2
      switch_weight_rate: 0.0        # IV-B: the switch is a step of the tracking error
    classifier:
      buffer_time: 0.2
      rms_window: 0.2
      yaw_acceleration_limits: [0.25, 1.0]              # rad/s^2
      lateral_jerk_limits: [3.33, 10.0]                 # m/s^3
      velocity_heading_error_limits: [0.013, 0.04]      # rad
      velocity_heading_error_rate_limits: [0.03, 0.08]  # rad/s
      weights: [0.2, 0.2, 0.3, 0.3]
      directions: [1, 1, 1, 1]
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
