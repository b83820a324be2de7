<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>slip_domain</name>
  <version>0.1.0</version>
  <description>The domain model the simulator and the robot side share: the MAXXII's geometry, terrain maps and smooth friction fields, and slip from measurements (seed eq. 11-16). Pure Python.</description>
  <maintainer email="maintainers@slipfleet.org">slip-fleet maintainers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
