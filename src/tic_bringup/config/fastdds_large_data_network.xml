<?xml version="1.0" encoding="UTF-8" ?>
<!--
  The same large-data transports as fastdds_large_data.xml, for a graph spread over two machines
  (learner on a workstation, hand_driver on the robot PC): no interface allow-list, default
  discovery (multicast on the LAN). Selected by scripts/env.sh with TIC_DDS_SCOPE=network on both
  machines, with the same ROS_DOMAIN_ID; see docs/hardware.md ("Two machines").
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
    </transport_descriptor>
  </transport_descriptors>
  <participant profile_name="tic_large_data_network" is_default_profile="true">
    <rtps>
      <userTransports>
        <transport_id>tic_shm_large</transport_id>
        <transport_id>tic_udp_large</transport_id>
      </userTransports>
      <useBuiltinTransports>false</useBuiltinTransports>
    </rtps>
  </participant>
</profiles>
