# The excitation manoeuvre of `ptmpc excite` (mpc.mode: excitation, path_tracking_mpc/excitation.py):
# steering events at a few constant speeds on a 2 km straight, recorded for `ptmpc identify`.
# `ptmpc excite` sets initial_speed to the first of mpc.excitation_speeds and duration to the
# script's length; these values serve a plain `ptmpc launch --scenario excite --controller excitation`.
/**:
  ros__parameters:
    scenario:
      name: excite
      track_file: tracks/straight.csv
      window: [0.0, -1.0]             # whole table
      track_sample_spacing: 0.5
      point_track_smoothing: 0.05     # m, RMS noise of an x-y point track (x_m,y_m CSV) for its smoothing spline
      combined_acceleration_limit: 5.0
      longitudinal_acceleration_limit: 3.0
      longitudinal_deceleration_limit: 5.0
      jerk_limit: 5.0
      max_speed: 30.0
      speed_scale: 1.0                # the speed references are the script's (mpc.excitation_speeds)
      closed: false                   # an open straight
      laps: 1
      initial_speed: 8.0              # m/s, the first of mpc.excitation_speeds
      constant_speed: true            # the profile is unused: the script sets the speed
      initial_lateral_offset: 0.0
      initial_heading_offset: 0.0
      duration: 51.0                  # s, the shipped script: 3 speeds x (5 + 3 x (4 x 0.5 + 2)) s
      abort_lateral_deviation: 8.0
