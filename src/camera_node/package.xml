<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>camera_node</name>
  <version>0.2.0</version>
  <description>The lab camera as /camera/image_raw and /camera/camera_info: a V4L2 device, a video file, a folder of frames, or a Basler camera (pypylon).</description>
  <maintainer email="maintainers@tentacle-lab.example">Tentacle lab maintainers</maintainer>
  <license>Apache-2.0</license>
  <exec_depend>rclpy</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>tentacle_core</exec_depend>
  <exec_depend>tentacle_ros</exec_depend>
  <test_depend>python3-pytest</test_depend>
  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
