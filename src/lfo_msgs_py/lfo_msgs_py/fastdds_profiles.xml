<?xml version="1.0" encoding="UTF-8" ?>
<!--
  lfo's Fast DDS defaults (lfo_msgs_py.dds explains why and when they apply; a profiles file of your own wins).
  Only two timings change; every QoS a ROS node sets stays as the node sets it.
-->
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <participant profile_name="lfo_participant" is_default_profile="true">
    <rtps>
      <builtin>
        <discovery_config>
          <!-- participant announcements every 0.5 s (Fast DDS: 3 s): a participant that missed another's
               first announcements learns of it within 0.5 s, not 3 s -->
          <leaseAnnouncement>
            <sec>0</sec>
            <nanosec>500000000</nanosec>
          </leaseAnnouncement>
        </discovery_config>
      </builtin>
    </rtps>
  </participant>
  <data_writer profile_name="lfo_data_writer" is_default_profile="true">
    <times>
      <!-- reliable writers repair a sample a reader missed within 0.1 s (Fast DDS: 3 s) -->
      <heartbeatPeriod>
        <sec>0</sec>
        <nanosec>100000000</nanosec>
      </heartbeatPeriod>
    </times>
  </data_writer>
</profiles>
