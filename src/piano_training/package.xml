<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>piano_training</name>
  <version>0.1.0</version>
  <description>The piano mover's training library, without ROS: the run options, the in-process trainer and its fused compiled loops, the tables format, experiments, the OMPL yardstick and pictures.</description>
  <maintainer email="piano-mover@example.com">Piano mover developers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>piano_contract</exec_depend>
  <exec_depend>piano_sim</exec_depend>
  <exec_depend>learning_agents</exec_depend>
  <exec_depend>training_agent</exec_depend>
  <exec_depend>intermediate_agent</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-numba</exec_depend>
  <exec_depend>python3-ompl</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <exec_depend>python3-tqdm</exec_depend>
  <exec_depend>python3-ray</exec_depend>

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
