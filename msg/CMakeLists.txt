cmake_minimum_required(VERSION 3.16)
project(train_advisory_msgs)

find_package(ament_cmake REQUIRED)
find_package(rosidl_default_generators REQUIRED)
find_package(std_msgs REQUIRED)

rosidl_generate_interfaces(${PROJECT_NAME}
  "msg/TrainState.msg"
  "msg/EnergyMeter.msg"
  "msg/WindProfile.msg"
  "msg/RunInfo.msg"
  "msg/Journey.msg"
  "msg/AdvisoryPlan.msg"
  "msg/Advice.msg"
  DEPENDENCIES std_msgs
)

ament_export_dependencies(rosidl_default_runtime)
ament_package()
