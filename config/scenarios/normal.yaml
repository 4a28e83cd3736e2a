# Normal lap of the 1.5 km racing road (Fig. 10-13, Table 3), a_c = 5 m/s^2.
/**:
  ros__parameters:
    scenario:
      name: normal
      track_file: tracks/thunderhill_race_clothoids.csv   # relative to the config directory
      window: [1990.0, 3490.0]        # m of the table; the paper's 1.5 km road
      track_sample_spacing: 0.5       # m between stored samples of the integrated clothoids
      point_track_smoothing: 0.05     # m, RMS noise of an x-y point track (x_m,y_m CSV) for its smoothing spline
      combined_acceleration_limit: 5.0   # a_c of (34), m/s^2
      longitudinal_acceleration_limit: 3.0  # m/s^2, drive side (power-limited car)
      longitudinal_deceleration_limit: 5.0  # m/s^2, brake side (paper: peak -a_c)
      jerk_limit: 5.0                 # m/s^3, longitudinal
      max_speed: 30.0                 # m/s
      speed_scale: 1.0                # multiplies the planned speed U_xd(s) (a_x by its square) and an explicit
                                      # initial_speed: 1 = as planned; ptmpc sweep --speed-scale varies it
      closed: false                   # true: the track is a closed circuit (end meets start), driven `laps` times
      laps: 1                         # laps of a closed circuit (--laps N sets both)
      initial_speed: -1.0             # m/s; < 0 starts at the profile's speed
      constant_speed: false           # true holds initial_speed (Fig. 4)
      initial_lateral_offset: 0.0     # m
      initial_heading_offset: 0.0     # rad
      duration: 0.0                   # s; 0 runs until the end of the track
      abort_lateral_deviation: 8.0    # m; beyond this the run stops, completed = false
