<?xml version="1.0" encoding="UTF-8" ?>
<!--
  Localhost discovery for more than 32 processes on one host (coverage run uses it when a run
  has more ROS processes than ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST finds).

  With LOCALHOST, rmw_fastrtps (Jazzy) announces each participant to the localhost ports of
  participant ids 0..31 only (maxInitialPeersRange 32), so a 33rd process is never found.
  This profile does the same as localhost.xml (UDP on 127.0.0.1, no shared memory: see there
  why) with a range of 100 participants per domain. Use it with
  ROS_AUTOMATIC_DISCOVERY_RANGE=SYSTEM_DEFAULT (so that rmw_fastrtps keeps the profile's
  transports) and FASTRTPS_DEFAULT_PROFILES_FILE=<this file>.
  100 keeps every participant's ports (7400 + 250 domain + 10..11 + 2 id) inside its
  domain's block of 250 ports, so runs in neighbouring domains never meet.
-->
<dds xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <profiles>
    <transport_descriptors>
      <transport_descriptor>
        <transport_id>coverage_udp_localhost</transport_id>
        <type>UDPv4</type>
        <maxInitialPeersRange>100</maxInitialPeersRange>
        <interfaceWhiteList>
          <address>127.0.0.1</address>
        </interfaceWhiteList>
      </transport_descriptor>
    </transport_descriptors>
    <participant profile_name="coverage_localhost_many" is_default_profile="true">
      <rtps>
        <userTransports>
          <transport_id>coverage_udp_localhost</transport_id>
        </userTransports>
        <useBuiltinTransports>false</useBuiltinTransports>
        <builtin>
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
    <!-- as in localhost.xml: a HEARTBEAT every 0.1 s while a sample is unacknowledged -->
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
