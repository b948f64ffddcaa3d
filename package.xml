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

  <!-- ROS packages (import name == package name), released in Jazzy. -->
  <exec_depend>rclpy</exec_depend>
  <exec_depend>builtin_interfaces</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>lifecycle_msgs</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>nav_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>

  <!-- Python libraries with a rosdep key (ros/rosdistro rosdep/python.yaml; checked by
       test/test_rosdep.py against test/data/rosdep_extract.yaml). -->
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-numba</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <exec_depend>python3-tqdm</exec_depend>
  <exec_depend>python3-rosbags-pip</exec_depend>

  <!-- pip only: these Python libraries have no rosdep key (neither a system package nor a
       "-pip" key in rosdep/python.yaml), so they are not declared here; `pip install -r
       requirements.txt` installs them (exact pins there). README "rosdep" lists them:
       lz4, zstandard, skyfield, skyfield-data, sgp4, ppigrf, pymsis, mcap, dask, distributed. -->

  <test_depend>python3-pytest</test_depend>
  <test_depend>python3-pytest-timeout</test_depend>
  <test_depend>mcap-ros2-support</test_depend>
  <test_depend>ament_index_python</test_depend>
  <test_depend>python3-hypothesis</test_depend>
  <!-- the ament_python template's linter tests (test_flake8.py, test_pep257.py); the copyright
       check is test_copyright.py's own (ament_copyright is not on the registries used here) -->
  <test_depend>ament_flake8</test_depend>
  <test_depend>ament_pep257</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
