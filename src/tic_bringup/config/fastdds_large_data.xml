<?xml version="1.0" encoding="UTF-8" ?>
<!--
  Fast DDS (rmw_fastrtps_cpp, Jazzy = Fast DDS 2.14) participant profile for the TIC hand graph on one
  machine: camera frames of 0.9 MB at 30 Hz. With the built-in transports (512 kB shared-memory
  segments, the kernel's default 208 kB socket buffers) a best-effort 640x480 image is fragmented
  and, under CPU load, whole frames and the small best-effort messages sent next to them
  (camera_info) are lost: bench/bench_recording.py measures it. Larger shared-memory segments and
  socket buffers remove those drops.

  Use it for every process of the graph (publisher and subscriber sides both need it):
      export FASTRTPS_DEFAULT_PROFILES_FILE=<share/tic_bringup>/config/fastdds_large_data.xml
  The socket buffers are capped by net.core.rmem_max / wmem_max (4 MB here).

  Loopback only (issue 14): the UDP transport is allowed on 127.0.0.1 alone (interfaceWhiteList),
  discovery is unicast to 127.0.0.1 (no multicast locators, so no socket on 0.0.0.0), and the
  built-in transports are off. ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST alone still bound UDP on
  0.0.0.0 and on the external interface. maxInitialPeersRange: unicast discovery reaches the
  participants whose id is below it; a graph plus tests runs a dozen participants per domain.
  Two machines (learner on a workstation, driver on the robot PC): scripts/env.sh with
  TIC_DDS_SCOPE=network selects fastdds_large_data_network.xml instead (docs/hardware.md).
-->
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <transport_descriptors>
    <transport_descriptor>
      <transport_id>tic_shm_large</transport_id>
      <type>SHM</type>
      <segment_size>16777216</segment_size>       <!-- 16 MB: ~17 frames in flight per writer -->
      <port_queue_capacity>1024</port_queue_capacity>
    </transport_descriptor>
    <transport_descriptor>
      <transport_id>tic_udp_large</transport_id>
      <type>UDPv4</type>
      <sendBufferSize>4194304</sendBufferSize>
      <receiveBufferSize>4194304</receiveBufferSize>
      <maxInitialPeersRange>64</maxInitialPeersRange>
      <interfaceWhiteList>
        <address>127.0.0.1</address>
      </interfaceWhiteList>
    </transport_descriptor>
  </transport_descriptors>
  <participant profile_name="tic_large_data" is_default_profile="true">
    <rtps>
      <userTransports>
        <transport_id>tic_shm_large</transport_id>
        <transport_id>tic_udp_large</transport_id>
      </userTransports>
      <useBuiltinTransports>false</useBuiltinTransports>
      <builtin>
        <metatrafficUnicastLocatorList>
          <locator><udpv4><address>127.0.0.1</address></udpv4></locator>
        </metatrafficUnicastLocatorList>
        <initialPeersList>
          <locator><udpv4><address>127.0.0.1</address></udpv4></locator>
        </initialPeersList>
      </builtin>
      <defaultUnicastLocatorList>
        <locator><udpv4><address>127.0.0.1</address></udpv4></locator>
      </defaultUnicastLocatorList>
    </rtps>
  </participant>
</profiles>
