<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>clutch_foxglove</name>
  <version>0.1.0</version>
  <description>Live view of the clutch rig in Foxglove: a WebSocket bridge (foxglove-sdk) that serves the rig's topics as raw CDR and the nodes' parameters, and a Foxglove layout.</description>
  <maintainer email="maintainers@clutch-rig.invalid">clutch rig maintainers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>ament_index_python</exec_depend>
  <exec_depend>clutch_msgs_config</exec_depend>
  <exec_depend>clutch_bag</exec_depend>
  <!-- foxglove-sdk (PyPI) has no rosdep key: installed from requirements.txt -->
  <exec_depend>python3-foxglove-sdk-pip</exec_depend>

  <test_depend>python3-pytest</test_depend>
  <test_depend>python3-websockets</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
