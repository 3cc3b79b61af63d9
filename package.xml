<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>softgrip_ros</name>
  <version>0.1.0</version>
  <description>
    ROS 2 node suite for a soft-fingertip grasping rig: MPU6050 IMU driver, HX711 load-cell
    readers, a PD linear-motor force controller, a contact-stiffness estimator after Ma et al.
    (Biomimetics 2023) and a fake rig that stands in for the hardware.
  </description>
  <maintainer email="softgrip@example.com">softgrip_ros developers</maintainer>
  <license>Apache-2.0</license>

  <!-- Runtime: each key here has a pinned twin in requirements.txt (test_package.py), and
       each resolves with rosdep for Jazzy on Ubuntu 24.04 (test_rosdep_keys.py). -->
  <exec_depend>rclpy</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>std_srvs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>ament_index_python</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-serial</exec_depend>
  <exec_depend>python3-smbus2</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <!-- rosbags is on PyPI only: rosdep installs it with pip (the -pip key). -->
  <exec_depend>python3-rosbags-pip</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>

  <test_depend>nav_msgs</test_depend>
  <test_depend>python3-pytest</test_depend>
  <test_depend>python3-hypothesis</test_depend>
  <!-- The dashboard's browser test also needs Debian's chromium and chromium-driver packages
       (.ci/run installs them); without them it is skipped outside CI, and fails in CI. -->
  <test_depend>python3-selenium</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
