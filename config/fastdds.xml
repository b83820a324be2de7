<?xml version="1.0" encoding="UTF-8" ?>
<!--
  Fast DDS participant profile for this project; scripts/env.sh points FASTRTPS_DEFAULT_PROFILES_FILE
  here unless you have set a profile of your own.

  Why: with ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST (the tests, soak and CI) a new participant
  was found by the others at once, but it found them only on their next periodic announcement,
  every 3 s by default: measured here, a `ros2 node list` waited 2.5-3.0 s for a running node in
  most calls, so a 3 s discovery wait sometimes showed an empty graph. Announcing every 0.5 s bounds
  that wait by 0.5 s; 22 idle participants then used 3.9 % of one core instead of 1 %.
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
</profiles>
