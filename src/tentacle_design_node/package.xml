<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>tentacle_design_node</name>
  <version>0.2.0</version>
  <description>The design service node: inverse statics of magnetic soft tentacles over ROS.</description>
  <maintainer email="maintainers@tentacle-lab.example">Tentacle lab maintainers</maintainer>
  <license>Apache-2.0</license>
  <exec_depend>rclpy</exec_depend>
  <exec_depend>tentacle_msgs</exec_depend>
  <exec_depend>tentacle_core</exec_depend>
  <exec_depend>tentacle_ros</exec_depend>
  <test_depend>python3-pytest</test_depend>
  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
