<?xml version="1.0" encoding="UTF-8" ?>
<!--
  The Fast DDS profile of coverage run's processes with ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST
  (rmw_fastrtps applies the discovery range itself; this file sets no participant).

  Reliable writers send a HEARTBEAT every 0.1 s while a reader has not acknowledged a sample
  (Fast DDS' default is 3 s). A reader acknowledges what it got in answer to a HEARTBEAT, so
  with the default a writer's wait for its readers' acknowledgements (the simulator's, after
  its last tick) took up to 3 s; a sample lost in transit is repaired as late. A writer whose
  samples are all acknowledged sends no periodic HEARTBEAT. localhost_many.xml and the host
  profiles of a multi-host run (coverage_sim/hosts.py) carry the same <data_writer> element.
-->
<dds xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <profiles>
    <data_writer profile_name="coverage_writer" is_default_profile="true">
      <times>
        <heartbeatPeriod>
          <sec>0</sec>
          <nanosec>100000000</nanosec>
        </heartbeatPeriod>
      </times>
    </data_writer>
  </profiles>
</dds>
