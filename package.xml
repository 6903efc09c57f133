<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>afsmc_pendulum</name>
  <version>0.1.0</version>
  <description>
    Adaptive fuzzy sliding mode control (AFSMC) of a chaotic pendulum: a simulated plant
    (RK4 of Eq. 1 of Bessa, de Paula and Savi), the AFSMC controller, orbit references and
    an offline UPO planner, with MCAP recording and reports.
  </description>
  <maintainer email="maintainers@afsmc-pendulum.org">afsmc_pendulum maintainers</maintainer>
  <license>Apache-2.0</license>

  <!-- rosdep keys; the ones ending in -pip are on PyPI only (pip install -r requirements.txt) -->
  <exec_depend>rclpy</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>trajectory_msgs</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <exec_depend>builtin_interfaces</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>std_srvs</exec_depend>
  <exec_depend>lifecycle_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>ament_index_python</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <!-- PyPI mcap (>= 1.2): the bags' MCAP reader and writer -->
  <exec_depend>python3-mcap-pip</exec_depend>
  <!-- PyPI rosbags: the CDR reader of bags (decode_joint_state); the tests' independent rosbag2/MCAP reader -->
  <exec_depend>python3-rosbags-pip</exec_depend>
  <!-- PyPI foxglove-sdk (0.30.x): the live view's WebSocket server -->
  <exec_depend>python3-foxglove-sdk-pip</exec_depend>
  <!-- ensemble: progress bar; members on a dask.distributed cluster (Debian/Ubuntu's package
       python3-distributed; rosdep's base python.yaml has no key for it yet, pip installs it from
       requirements.txt) -->
  <exec_depend>python3-tqdm</exec_depend>
  <exec_depend>python3-distributed</exec_depend>
  <!-- the launch file (launch/afsmc.launch.py) -->
  <exec_depend>launch</exec_depend>
  <exec_depend>launch_ros</exec_depend>

  <test_depend>python3-pytest</test_depend>
  <test_depend>python3-pytest-timeout</test_depend>
  <test_depend>python3-hypothesis</test_depend>
  <!-- PyPI websockets: the tests' independent Foxglove client -->
  <test_depend>python3-websockets</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
