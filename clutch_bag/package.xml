<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>clutch_bag</name>
  <version>0.1.0</version>
  <description>rosbag2-compatible MCAP recorder, player and bag repair for the clutch rig (no analysis dependencies).</description>
  <maintainer email="maintainers@clutch-rig.invalid">clutch rig maintainers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>clutch_msgs_config</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-rosbags-pip</exec_depend>
  <exec_depend>python3-mcap-pip</exec_depend>
  <!-- mcap's zstd chunk compression (the recorder's default) -->
  <exec_depend>python3-zstandard</exec_depend>
  <!-- mcap's lz4 chunk compression (the recorder option compression lz4) -->
  <exec_depend>python3-lz4</exec_depend>

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
