<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>reach_ca</name>
  <version>0.1.0</version>
  <description>
    Reachability-based collision avoidance for a quadrotor UAV: from the ego state and the
    intruder tracks (with their covariance) it computes, over a short horizon, a tube of control
    sets that keep the ego's reachable set clear of every intruder's, and publishes it for a
    downstream controller (MPC) to choose from. Nodes: avoider, sim, mpc.
  </description>
  <maintainer email="maintainer@example.com">reach_ca maintainers</maintainer>
  <license>Apache-2.0</license>

  <!-- ament_python packages have no buildtool_depend: colcon builds them with setup.py. -->

  <exec_depend>rclpy</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>ament_index_python</exec_depend>
  <exec_depend>builtin_interfaces</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>lifecycle_msgs</exec_depend>
  <exec_depend>nav_msgs</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>trajectory_msgs</exec_depend>
  <exec_depend>visualization_msgs</exec_depend>

  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <!-- cvxpy is not packaged for Ubuntu 24.04; rosdep's python3-cvxpy-pip key installs it with
       pip. clarabel has no rosdep key: it comes from pip as a dependency of cvxpy (>= 1.4), or
       `pip install clarabel`. Both must be importable by the interpreter in the console scripts'
       shebang (/usr/bin/python3 on a system ROS install). -->
  <exec_depend>python3-cvxpy-pip</exec_depend>
  <!-- Recording and replay of flights (`reach-ca demo` with its record option, `reach-ca replay`)
       need rosbags, which has no rosdep key: `pip install rosbags` (setup.py's extra `record`).
       The nodes do not need it. -->

  <test_depend>python3-pytest</test_depend>
  <test_depend>python3-hypothesis</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
