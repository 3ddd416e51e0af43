<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>piano_gym</name>
  <version>0.1.0</version>
  <description>Gymnasium and PettingZoo environments of the piano mover's simulator core, for other learners.</description>
  <maintainer email="piano-mover@example.com">Piano mover developers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>piano_contract</exec_depend>
  <exec_depend>piano_sim</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-numba</exec_depend>
  <exec_depend>python3-pil</exec_depend>
  <!-- pip only (requirements.txt pins them), named like the project's other pip-only keys (python3-ray) -->
  <exec_depend>python3-gymnasium</exec_depend>
  <exec_depend>python3-pettingzoo</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <!-- the deep-RL extra (requirements-rl.txt): only `piano baseline-rl` trains with them -->
  <exec_depend>python3-torch</exec_depend>
  <exec_depend>python3-stable-baselines3</exec_depend>

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
