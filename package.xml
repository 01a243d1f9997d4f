<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>uam_impedance</name>
  <version>0.1.0</version>
  <description>
    Impedance control of a cable-driven 3-link arm on a hovering quadrotor
    (FONTSM with a nonlinear disturbance observer, FONTSM and PD-LESO baselines),
    after Ding et al., Fractal Fract. 2024, 8, 579: ROS-free core, thin rclpy
    nodes (plant, planner, observer, controller, recorder), a case launcher,
    MCAP recording, replay and analysis.
  </description>
  <!-- The e-mail must be syntactically valid: with an invalid one colcon-ros
       silently treats the package as plain Python instead of ament_python. -->
  <maintainer email="uam-impedance@example.com">uam_impedance maintainers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>trajectory_msgs</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
