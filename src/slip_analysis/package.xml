<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>slip_analysis</name>
  <version>0.1.0</version>
  <description>Analysis of recorded fleet runs without ROS: run data from the bag, metrics, the seed's figures, the report, and the comparison of strategies.</description>
  <maintainer email="maintainers@slipfleet.org">slip-fleet maintainers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>slip_bringup</exec_depend>
  <exec_depend>slip_common</exec_depend>
  <exec_depend>slip_controller</exec_depend>
  <exec_depend>slip_domain</exec_depend>
  <exec_depend>slip_estimator</exec_depend>
  <exec_depend>slip_offline</exec_depend>
  <exec_depend>slip_recording</exec_depend>
  <exec_depend>slip_sim</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
