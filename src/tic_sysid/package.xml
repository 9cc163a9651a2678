<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>tic_sysid</name>
  <version>0.1.0</version>
  <description>Identification of the simulator constants from recorded rollouts (maximum likelihood, Laplace).</description>
  <maintainer email="maintainers@tic-hand.org">TIC hand maintainers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>tic_objects</exec_depend>
  <exec_depend>tic_hand_driver</exec_depend>
  <exec_depend>tic_recording</exec_depend>
  <exec_depend>tic_reactive</exec_depend>
  <exec_depend>tic_pilco</exec_depend>
  <exec_depend>tic_bringup</exec_depend>
  <exec_depend>rclpy</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
