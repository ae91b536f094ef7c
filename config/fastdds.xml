<?xml version="1.0" encoding="UTF-8" ?>
<!--
  Fast DDS profile loaded by every process of the lab (tentacle_ros.dds.configure_environment sets
  FASTDDS_DEFAULT_PROFILES_FILE to this file unless the user set one).

  Why: with the default transports a best-effort camera frame (640x480 or 1280x720 bgr8, 0.9-2.8 MB)
  is split into ~64 kB fragments; the default shared-memory segment (512 kB) and UDP socket buffers
  overflow within one frame and a best-effort sample with one fragment lost is dropped whole, so
  0-1 of 40 frames arrived across processes. Here:
    * shared memory (same host) with a 64 MB segment: many whole frames fit in flight;
    * UDPv4 kept (other hosts, and discovery) with 8 MB socket buffers;
  Both are user transports replacing the builtin ones.

  A service's (and an action's) reply is sent only once its DataWriter has matched the client's reply
  reader, and rmw_fastrtps waits for that match no longer than the writer's max_blocking_time
  (100 ms by default) before dropping the reply ("client will not receive response"). The client
  counts the server ready once *its* readers have matched, which can be seconds before the server has
  matched them on a loaded machine, so a goal sent then got no answer at all. Replies here wait up to
  5 s (the profile named "service", which rmw_fastrtps reads for every service's reply writer); they
  wait only while a client that is still there has not matched yet.
-->
<dds xmlns="http://www.eprosima.com">
  <profiles>
    <transport_descriptors>
      <transport_descriptor>
        <transport_id>tentacle_shm</transport_id>
        <type>SHM</type>
        <segment_size>67108864</segment_size>
        <port_queue_capacity>4096</port_queue_capacity>
      </transport_descriptor>
      <transport_descriptor>
        <transport_id>tentacle_udp</transport_id>
        <type>UDPv4</type>
        <sendBufferSize>8388608</sendBufferSize>
        <receiveBufferSize>8388608</receiveBufferSize>
      </transport_descriptor>
    </transport_descriptors>
    <data_writer profile_name="service">
      <qos>
        <reliability>
          <max_blocking_time>
            <sec>5</sec>
          </max_blocking_time>
        </reliability>
      </qos>
    </data_writer>
    <participant profile_name="tentacle_lab_participant" is_default_profile="true">
      <rtps>
        <userTransports>
          <transport_id>tentacle_shm</transport_id>
          <transport_id>tentacle_udp</transport_id>
        </userTransports>
        <useBuiltinTransports>false</useBuiltinTransports>
      </rtps>
    </participant>
  </profiles>
</dds>
