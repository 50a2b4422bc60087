<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>pneumatic_cascade</name>
  <version>0.1.0</version>
  <description>
    Servo-pneumatic linear axis (double-acting cylinder, 5/3 proportional valve) positioned by the
    variable-structure cascade controller (Slotine-Li mechanical law + sliding-mode pneumatic law):
    plant simulator, 1 kHz controller, trajectory generator and MCAP recorder nodes, plus a ROS-free core.
  </description>
  <maintainer email="team@pneumatic-cascade.invalid">pneumatic_cascade team</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>lifecycle_msgs</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>builtin_interfaces</exec_depend>
  <exec_depend>ament_index_python</exec_depend>
  <exec_depend>launch</exec_depend>
  <exec_depend>launch_ros</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <!-- The MCAP bag code is our own (pneumatic_cascade/bag); its chunk compression needs the pip
       packages zstandard and lz4 (requirements.txt), which have no rosdep key on every distro. -->

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
