<?xml version="1.0" encoding="UTF-8" ?>
<!--
  Fast DDS participant profile that `ptmpc launch` gives its own participant and every node it
  starts (FASTRTPS_DEFAULT_PROFILES_FILE, unless the environment already names a file).

  Why: a participant that joins after another one has sent its 5 initial announcements (100 ms
  apart) was only matched at that participant's next periodic announcement, 3 s later; measured,
  0.6-3.6 s of start-up in 6 of 16 trials. 40 initial announcements (4 s at 100 ms) cover the
  whole start-up of the stack; after that the default 3 s period applies again.
  Writers heartbeat every 50 ms instead of every 3 s. Why: a reader that falls behind (the
  recorder, briefly starved of CPU on 2 cores) has samples discarded at its full shared-memory
  port; a reliable writer repairs them only after its next heartbeat, and at 10x real time its
  history (ros.interface.DATA_DEPTH samples) covered 2 s, less than 3 s: measured, blocks of
  26-300 samples per topic were missing from demo bags, and the last ~0.4 s of a run when the
  writers exited before repairing. The heartbeat costs a few small messages per second.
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
  <data_writer profile_name="ptmpc_writer" is_default_profile="true">
    <times>
      <heartbeatPeriod>
        <sec>0</sec>
        <nanosec>50000000</nanosec>
      </heartbeatPeriod>
    </times>
  </data_writer>
</profiles>
