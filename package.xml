<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>bd_ros</name>
  <version>0.1.0</version>
  <description>
    Simulator and heading controller for the buoyancy-driven dumbbell (BD) micro-robot of
    Vladimirov (J. Fluid Mech. 717, 2013), steered by elliptic fluid oscillations, with the
    corrected averaged model, a full (non-averaged) simulation, MCAP logging and replay.
  </description>
  <maintainer email="bd_ros@example.com">bd_ros developers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>nav_msgs</exec_depend>
  <exec_depend>visualization_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <exec_depend>trajectory_msgs</exec_depend>
  <exec_depend>builtin_interfaces</exec_depend>
  <exec_depend>std_srvs</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>ament_index_python</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <exec_depend>python3-tqdm</exec_depend>
  <!-- The mcap and mcap-ros2-support Python libraries are on PyPI only: where rosdep has no
       key for them, `rosdep install -r` and `pip install mcap mcap-ros2-support`. numba is the
       optional extra bd_ros[fast] of setup.py, not a dependency: with it the full model's
       kernels are compiled, without it the same code runs as plain Python. rosdep's
       python3-numba resolves on Debian, not on Ubuntu noble, so it is not listed here:
       `pip install numba` (or `pip install -e ".[fast]"` in a checkout). -->
  <exec_depend>python3-mcap</exec_depend>
  <exec_depend>python3-mcap-ros2-support</exec_depend>
  <!-- bd-sweep: Dask runs sweeps on a cluster (python3-dask, python3-distributed on Debian and
       Ubuntu); pyarrow writes its parquet tables and is on PyPI only where the distribution
       has no python3-pyarrow: `rosdep install -r` and `pip install pyarrow`. -->
  <exec_depend>python3-dask</exec_depend>
  <exec_depend>python3-distributed</exec_depend>
  <exec_depend>python3-pyarrow</exec_depend>

  <test_depend>python3-pytest</test_depend>
  <test_depend>python3-hypothesis</test_depend>
  <test_depend>python3-pytest-timeout</test_depend>
  <test_depend>python3-pytest-xdist</test_depend>
  <test_depend>python3-psutil</test_depend>
  <test_depend>python3-websockets</test_depend>
  <test_depend>python3-protobuf</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
