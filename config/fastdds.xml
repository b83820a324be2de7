<?xml version="1.0" encoding="UTF-8" ?>
<!--
  Fast DDS participant profile for this project; scripts/env.sh points FASTRTPS_DEFAULT_PROFILES_FILE
  here unless you have set a profile of your own.

  Why: with ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST (the tests, soak and CI) a new participant
  was found by the others at once, but it found them only on their next periodic announcement,
  every 3 s by default: measured here, a `ros2 node list` waited 2.5-3.0 s for a running node in
  most calls, so a 3 s discovery wait sometimes showed an empty graph. Announcing every 0.5 s bounds
  that wait by 0.5 s; 22 idle participants then used 3.9 % of one core instead of 1 %.

  Reliable writers send their periodic heartbeat every 0.1 s instead of 3 s. A reliable sample that
  a transport dropped (a burst that fills a busy reader's shared-memory queue, a UDP buffer) is
  re-sent only after the reader answers a heartbeat, so with 3 s a loaded machine delivered it up
  to 3 s late: the recorder, which closes its bag after 1 s without messages on SIGINT/SIGTERM,
  lost the tail of a burst (test_recorder, under load: 2 runs in 8 lost 160-240 of 900 messages;
  with 0.1 s none in 12). Writers with everything acknowledged send no periodic heartbeat.
  Everything else is Fast DDS's default (lease duration 20 s).
-->
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <participant profile_name="slip_default_participant" is_default_profile="true">
    <rtps>
      <builtin>
        <discovery_config>
          <leaseAnnouncement><sec>0</sec><nanosec>500000000</nanosec></leaseAnnouncement>
        </discovery_config>
      </builtin>
    </rtps>
  </participant>
  <data_writer profile_name="slip_default_writer" is_default_profile="true">
    <times>
      <heartbeatPeriod><sec>0</sec><nanosec>100000000</nanosec></heartbeatPeriod>
    </times>
  </data_writer>
</profiles>
