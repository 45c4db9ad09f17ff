<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>clutch_can</name>
  <version>0.1.0</version>
  <description>The clutch rig on a CAN bus: the rig's DBC with AUTOSAR E2E profile 2 protection, a bridge node between the rig's topics and a bench's frames (python-can, cantools), a rig emulator behind the same DBC, and export/import of runs as MDF4 (asammdf) and Vector CAN logs.</description>
  <maintainer email="maintainers@clutch-rig.invalid">clutch rig maintainers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <exec_depend>clutch_msgs_config</exec_depend>
  <exec_depend>clutch_plant</exec_depend>
  <exec_depend>clutch_bag</exec_depend>
  <exec_depend>python3-can-pip</exec_depend>
  <exec_depend>python3-cantools-pip</exec_depend>
  <exec_depend>python3-asammdf-pip</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
