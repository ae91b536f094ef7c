cmake_minimum_required(VERSION 3.16)
project(tentacle_msgs)

find_package(ament_cmake REQUIRED)
find_package(rosidl_default_generators REQUIRED)
find_package(std_msgs REQUIRED)

rosidl_generate_interfaces(${PROJECT_NAME}
  "msg/SegmentDeflections.msg"
  "msg/TentacleDesign.msg"
  "msg/CoilState.msg"
  "msg/TentacleShape.msg"
  "msg/TrialEvent.msg"
  "srv/DesignTentacle.srv"
  "srv/PredictShape.srv"
  "action/RampField.action"
  DEPENDENCIES std_msgs
)

ament_export_dependencies(rosidl_default_runtime)
ament_package()
