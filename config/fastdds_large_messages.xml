<?xml version="1.0" encoding="UTF-8" ?>
<!--
  Fast DDS (2.14, ROS 2 Jazzy) profile for large messages: 640x480 rgb8 images (0.9 MB)
  and 50k-point clouds (0.8 MB) at 30 Hz without loss or extra delay.

  With the defaults, the shared-memory segment (0.5 MB) cannot hold one such sample and
  the UDP socket buffers are small, so best-effort samples get lost and reliable ones get
  delayed by repairs. This profile gives each participant a 32 MB shared-memory segment
  (loopback traffic between processes on one machine goes through it) and 16 MB UDP
  buffers for the network path.

  bodyfit_ros nodes select it through FASTRTPS_DEFAULT_PROFILES_FILE unless the user set
  that variable (bodyfit_ros.ros.fastdds). Other processes can use it the same way:
    export FASTRTPS_DEFAULT_PROFILES_FILE=$(ros2 pkg prefix bodyfit_ros)/share/bodyfit_ros/config/fastdds_large_messages.xml
-->
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <transport_descriptors>
    <transport_descriptor>
      <transport_id>bodyfit_shm</transport_id>
      <type>SHM</type>
      <segment_size>33554432</segment_size>
      <port_queue_capacity>512</port_queue_capacity>
    </transport_descriptor>
    <transport_descriptor>
      <transport_id>bodyfit_udp</transport_id>
      <type>UDPv4</type>
      <sendBufferSize>16777216</sendBufferSize>
      <receiveBufferSize>16777216</receiveBufferSize>
    </transport_descriptor>
  </transport_descriptors>

  <participant profile_name="bodyfit_large_messages" is_default_profile="true">
    <rtps>
      <userTransports>
        <transport_id>bodyfit_shm</transport_id>
        <transport_id>bodyfit_udp</transport_id>
      </userTransports>
      <useBuiltinTransports>false</useBuiltinTransports>
      <sendSocketBufferSize>16777216</sendSocketBufferSize>
      <listenSocketBufferSize>16777216</listenSocketBufferSize>
    </rtps>
  </participant>
</profiles>
