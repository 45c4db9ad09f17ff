<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>clutch_analysis</name>
  <version>0.1.0</version>
  <description>Launch metrics and run reports (text, PNG, HTML) of the clutch rig's bags.</description>
  <maintainer email="maintainers@clutch-rig.invalid">clutch rig maintainers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>clutch_msgs_config</exec_depend>
  <exec_depend>clutch_bag</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-numba</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <exec_depend>python3-plotly-pip</exec_depend>
  <exec_depend>python3-tqdm</exec_depend>
  <exec_depend>python3-dask</exec_depend>

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
