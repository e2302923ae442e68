<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>orientation_controller</name>
  <version>0.6.0</version>
  <description>
    Orientation feedback controller for a rigid body using the angle-axis (log-map) law
    w = w_d + K eps, with eps = vee(log(R_d R^T)), together with a mock plant that integrates
    the commanded angular velocity and a launch-free test harness.
  </description>
  <maintainer email="maintainers@users.noreply.orientationcontroller.example">Orientationcontroller maintainers</maintainer>
  <license>Apache-2.0</license>

  <!-- Every module's imports, by rosdep key, also those that rclpy brings anyway. -->
  <exec_depend>rclpy</exec_depend>
  <exec_depend>ament_index_python</exec_depend>
  <exec_depend>builtin_interfaces</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>trajectory_msgs</exec_depend>
  <exec_depend>std_srvs</exec_depend>
  <exec_depend>nav_msgs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>lifecycle_msgs</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <!-- launch/closed_loop.launch.xml, for ros2 launch; no module of the package imports it. -->
  <exec_depend>ros2launch</exec_depend>

  <!-- What colcon test needs; rosdep install brings test_depend keys by default. -->
  <test_depend>ament_flake8</test_depend>
  <test_depend>ament_pep257</test_depend>
  <test_depend>python3-pytest</test_depend>
  <test_depend>python3-scipy</test_depend>
  <test_depend>python3-hypothesis</test_depend>
  <test_depend>python3-psutil</test_depend>
  <test_depend>python3-yaml</test_depend>
  <!-- The plots of make demo and make stability-map, and their tests; no executable that
       ros2 run starts imports it. -->
  <test_depend>python3-matplotlib</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
