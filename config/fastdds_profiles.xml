<?xml version="1.0" encoding="UTF-8" ?>
<!--
  Fast DDS profiles for the runs of this suite (exo_experiment and the tests set
  FASTRTPS_DEFAULT_PROFILES_FILE to this file unless you set it yourself; on a robot, export it
  for every node: docs/deployment.md). ROS QoS (history, depth, reliability, durability) still
  comes from the nodes; these settings change only how fast the protocol converges:

  - heartbeatPeriod 50 ms (Fast DDS default 3 s): a reliable reader acknowledges on the writer's
    heartbeat, so "everything delivered" (wait_for_all_acked: the plant's last state, the
    controller's final zero torque) is known within 50 ms instead of up to 3 s, and a sample
    lost under load is repaired as fast. Cost: 20 heartbeats/s per reliable writer.
  - initialAnnouncements 10 x 50 ms (default 5 x 100 ms): new participants find each other
    sooner on ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST, where discovery is unicast.
-->
<dds xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <profiles>
    <participant profile_name="exo_participant" is_default_profile="true">
      <rtps>
        <builtin>
          <discovery_config>
            <initialAnnouncements>
              <count>10</count>
              <period><sec>0</sec><nanosec>50000000</nanosec></period>
            </initialAnnouncements>
          </discovery_config>
        </builtin>
      </rtps>
    </participant>
    <data_writer profile_name="exo_writer" is_default_profile="true">
      <times>
        <heartbeatPeriod><sec>0</sec><nanosec>50000000</nanosec></heartbeatPeriod>
      </times>
    </data_writer>
  </profiles>
</dds>
