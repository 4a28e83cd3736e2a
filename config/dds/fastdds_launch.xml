<?xml version="1.0" encoding="UTF-8" ?>
<!--
  Fast DDS participant profile that `ptmpc launch` gives its own participant and every node it
  starts (FASTRTPS_DEFAULT_PROFILES_FILE, unless the environment already names a file).

  Why: a participant that joins after another one has sent its 5 initial announcements (100 ms
  apart) was only matched at that participant's next periodic announcement, 3 s later; measured,
  0.6-3.6 s of start-up in 6 of 16 trials. 40 initial announcements (4 s at 100 ms) cover the
  whole start-up of the stack; after that the default 3 s period applies again.
  Nothing else differs from rmw_fastrtps_cpp's defaults (transports, localhost-only discovery).
-->
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <participant profile_name="ptmpc_launch" is_default_profile="true">
    <rtps>
      <builtin>
        <discovery_config>
          <initialAnnouncements>
            <count>40</count>
            <period>
              <sec>0</sec>
              <nanosec>100000000</nanosec>
            </period>
          </initialAnnouncements>
        </discovery_config>
      </builtin>
    </rtps>
  </participant>
</profiles>
