<?xml version="1.0" encoding="UTF-8" ?>
<!--
  Fast DDS profile for discovery through ROS_STATIC_PEERS (networks without multicast;
  docs/multihost.md). scripts/env.sh points FASTRTPS_DEFAULT_PROFILES_FILE here instead
  of config/fastdds.xml when ROS_STATIC_PEERS is set and you have set no profile of your own.

  Why: a static peer is an address without a port, and Fast DDS then announces a participant to
  the discovery ports of the first maxInitialPeersRange participants of that host only: 4 by
  default (TransportInterface.h, s_maximumInitialPeersRange). A fleet host runs one participant per
  process (a robots part with 3 robots: 13), so with the default only the first 4 processes of
  each host were ever found, and the consensus nodes never matched their ring neighbours across
  hosts (checked with emulated hosts: READY never came). 32, as rmw_fastrtps itself uses for
  localhost discovery, covers 7 robots per host.

  The transports are Fast DDS's default pair (shared memory, used only between processes of one
  host, and UDPv4), declared here because maxInitialPeersRange is a transport setting; the rest
  is config/fastdds.xml's (keep the two in step).
-->
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <transport_descriptors>
    <transport_descriptor>
      <transport_id>slip_shm</transport_id>
      <type>SHM</type>
    </transport_descriptor>
    <transport_descriptor>
      <transport_id>slip_udp</transport_id>
      <type>UDPv4</type>
      <maxInitialPeersRange>32</maxInitialPeersRange>
    </transport_descriptor>
  </transport_descriptors>
  <participant profile_name="slip_static_peers_participant" is_default_profile="true">
    <rtps>
      <userTransports>
        <transport_id>slip_shm</transport_id>
        <transport_id>slip_udp</transport_id>
      </userTransports>
      <useBuiltinTransports>false</useBuiltinTransports>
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
