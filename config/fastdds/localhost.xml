<?xml version="1.0" encoding="UTF-8" ?>
<!--
  The Fast DDS profile of coverage run's processes on one host (up to 32 of them; beyond,
  localhost_many.xml). Use it with ROS_AUTOMATIC_DISCOVERY_RANGE=SYSTEM_DEFAULT, so that
  rmw_fastrtps keeps the profile's transports, and FASTRTPS_DEFAULT_PROFILES_FILE=<this file>
  (coverage run and `coverage params` do both).

  Transports: UDPv4 on 127.0.0.1 only, no shared memory. This is what
  ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST gives (rmw_fastrtps then sets UDP on 127.0.0.1 and
  32 participant ids of initial peers itself) without its shared-memory transport: Fast DDS
  guards each shared-memory port with a process-shared mutex that a process killed abruptly
  (SIGKILL, a crash) can leave held, and every writer to the port then blocks. After a SIGKILL
  of the simulator every agent was found blocked in publish() (their stacks on SIGUSR1); after
  one of an agent, the runner's node heard nothing more (lockstep N = 20). Over UDP a dead
  reader costs its writers nothing.

  A participant announces itself 30 times, 0.2 s apart, when it starts (Fast DDS' default:
  5 times 0.1 s apart, then every 3 s). The runner's node is up seconds before the processes
  it starts, and while those start (two cores busy importing Python) a newcomer often learnt
  of it only at its next 3 s announcement: the simulator waited 1.2-2.4 s for it in 7 of 12
  runs (5 and 20 robots); 0.04-0.74 s with this. The burst costs nothing once it is over.

  Reliable writers send a HEARTBEAT every 0.1 s while a reader has not acknowledged a sample
  (Fast DDS' default is 3 s). A reader acknowledges what it got in answer to a HEARTBEAT, so
  with the default a writer's wait for its readers' acknowledgements (the simulator's, after
  its last tick) took up to 3 s; a sample lost in transit is repaired as late. A writer whose
  samples are all acknowledged sends no periodic HEARTBEAT. localhost_many.xml and the host
  profiles of a multi-host run (coverage_sim/tools/hosts.py) carry the same <data_writer> element.
-->
<dds xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <profiles>
    <transport_descriptors>
      <transport_descriptor>
        <transport_id>coverage_udp_localhost</transport_id>
        <type>UDPv4</type>
        <maxInitialPeersRange>32</maxInitialPeersRange>
        <interfaceWhiteList>
          <address>127.0.0.1</address>
        </interfaceWhiteList>
      </transport_descriptor>
    </transport_descriptors>
    <participant profile_name="coverage_participant" is_default_profile="true">
      <rtps>
        <userTransports>
          <transport_id>coverage_udp_localhost</transport_id>
        </userTransports>
        <useBuiltinTransports>false</useBuiltinTransports>
        <builtin>
          <discovery_config>
            <initialAnnouncements>
              <count>30</count>
              <period>
                <sec>0</sec>
                <nanosec>200000000</nanosec>
              </period>
            </initialAnnouncements>
          </discovery_config>
          <initialPeersList>
            <locator>
              <udpv4>
                <address>127.0.0.1</address>
              </udpv4>
            </locator>
          </initialPeersList>
        </builtin>
      </rtps>
    </participant>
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
