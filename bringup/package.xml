<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>piano_bringup</name>
  <version>0.1.0</version>
  <description>Bringup of the piano mover: the piano command line, the node graph runner and launcher, fault handling and recording.</description>
  <maintainer email="piano-mover@example.com">Piano mover developers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>ament_index_python</exec_depend>
  <exec_depend>piano_contract</exec_depend>
  <exec_depend>piano_interfaces</exec_depend>
  <exec_depend>piano_sim</exec_depend>
  <exec_depend>learning_agents</exec_depend>
  <exec_depend>training_agent</exec_depend>
  <exec_depend>intermediate_agent</exec_depend>
  <exec_depend>piano_recorder</exec_depend>
  <exec_depend>piano_training</exec_depend>
  <exec_depend>piano_gym</exec_depend>
  <exec_depend>std_srvs</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-mcap-ros2-support</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <exec_depend>python3-tqdm</exec_depend>

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
