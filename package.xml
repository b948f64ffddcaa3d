<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>ipss_ros</name>
  <version>0.1.0</version>
  <description>
    Integrated Panoramic Sun Sensor (IPSS) of the Q-SAT satellite for ROS 2 Jazzy: a numpy-only
    cell model and sun-vector estimators, and the ipss_driver node that turns the 16 cell
    voltages into a body-frame sun vector with quality and diagnostics.
  </description>
  <maintainer email="ipss-ros@example.com">ipss_ros maintainers</maintainer>
  <license>Apache-2.0</license>

  <!-- ROS packages (import name == package name). -->
  <exec_depend>rclpy</exec_depend>
  <exec_depend>ament_index_python</exec_depend>
  <exec_depend>builtin_interfaces</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>nav_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>

  <!-- Python libraries with a system rosdep key. -->
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-threadpoolctl</exec_depend>
  <exec_depend>python3-numba</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-lz4</exec_depend>
  <exec_depend>python3-zstandard</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <exec_depend>python3-tqdm</exec_depend>

  <!-- Python libraries without a system rosdep key: pip keys (python3-<pypi name>-pip). -->
  <exec_depend>python3-skyfield-pip</exec_depend>
  <exec_depend>python3-skyfield-data-pip</exec_depend>
  <exec_depend>python3-sgp4-pip</exec_depend>
  <exec_depend>python3-ppigrf-pip</exec_depend>
  <exec_depend>python3-rosbags-pip</exec_depend>
  <exec_depend>python3-mcap-pip</exec_depend>
  <exec_depend>python3-mcap-ros2-support-pip</exec_depend>
  <exec_depend>python3-dask-pip</exec_depend>
  <exec_depend>python3-distributed-pip</exec_depend>

  <test_depend>python3-pytest</test_depend>
  <test_depend>python3-pytest-timeout</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
