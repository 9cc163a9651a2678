<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>tic_bringup</name>
  <version>0.1.0</version>
  <description>The TIC hand graph: launch, command line, rollout executor, learner node and the episodic learning loop they share (the experiment runner: tic_experiment).</description>
  <maintainer email="maintainers@tic-hand.org">TIC hand maintainers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>action_msgs</exec_depend>
  <exec_depend>tic_common</exec_depend>
  <exec_depend>tic_msgs</exec_depend>
  <exec_depend>tic_hand_driver</exec_depend>
  <exec_depend>tic_tracker</exec_depend>
  <exec_depend>tic_reactive</exec_depend>
  <exec_depend>tic_pilco</exec_depend>
  <exec_depend>tic_recording</exec_depend>
  <exec_depend>tic_objects</exec_depend>
  <exec_depend>python3-numpy</exec_depend>

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
