<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>tic_experiment</name>
  <version>0.1.0</version>
  <description>The paper's experiment, run above the graph (tic_bringup): trial plan, runner and its backends, statistics, report, sensitivity band, slip calibration, gain sweep.</description>
  <maintainer email="maintainers@tic-hand.org">TIC hand maintainers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>tic_bringup</exec_depend>
  <exec_depend>tic_common</exec_depend>
  <exec_depend>tic_msgs</exec_depend>
  <exec_depend>tic_hand_driver</exec_depend>
  <exec_depend>tic_tracker</exec_depend>
  <exec_depend>tic_reactive</exec_depend>
  <exec_depend>tic_objects</exec_depend>
  <exec_depend>tic_recording</exec_depend>
  <exec_depend>tic_pilco</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
