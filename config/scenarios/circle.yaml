# Fig. 4: constant curvature 0.02 1/m at a_y = 6 m/s^2 (17.32 m/s), e0 = 0.5 m, dpsi0 = 0.
/**:
  ros__parameters:
    scenario:
      name: circle
      track_file: tracks/circle_kappa_0p02.csv
      window: [0.0, -1.0]             # whole table
      track_sample_spacing: 0.5
      point_track_smoothing: 0.05     # m, RMS noise of an x-y point track (x_m,y_m CSV) for its smoothing spline
      combined_acceleration_limit: 6.0
      longitudinal_acceleration_limit: 3.0
      longitudinal_deceleration_limit: 6.0
      jerk_limit: 5.0
      max_speed: 17.320508075688775   # sqrt(a_y / kappa)
      speed_scale: 1.0                # multiplies the planned speed U_xd(s) (a_x by its square) and an explicit
                                      # initial_speed: 1 = as planned; ptmpc sweep --speed-scale varies it
      closed: false                   # true: the track is a closed circuit (end meets start), driven `laps` times
      laps: 1                         # laps of a closed circuit (--laps N sets both)
      initial_speed: 17.320508075688775
      constant_speed: true
      initial_lateral_offset: 0.5
      initial_heading_offset: 0.0
      duration: 15.0                  # s; long enough for every controller to settle
      abort_lateral_deviation: 8.0
