<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>wam_msgs</name>
  <version>0.0.1</version>
  <description>The one message of Barrett Technology's ROS 2 WAM driver (barrett-ros2-pkg, package wam_msgs) that the
    Temporal Policy bridge publishes: wam_msgs/msg/RTJointPositions on /wam/RTJointPositionCMD. Written from the
    driver's documented interface so the bridge builds without Barrett's workspace; skip it (COLCON_IGNORE) when
    Barrett's own wam_msgs is built in the same workspace.</description>
  <maintainer email="dev@tp-robotics.invalid">TP Robotics</maintainer>
  <license>Apache-2.0</license>

  <buildtool_depend>ament_cmake</buildtool_depend>
  <buildtool_depend>rosidl_default_generators</buildtool_depend>

  <depend>std_msgs</depend>

  <exec_depend>rosidl_default_runtime</exec_depend>

  <member_of_group>rosidl_interface_packages</member_of_group>

  <export>
    <build_type>ament_cmake</build_type>
  </export>
</package>
