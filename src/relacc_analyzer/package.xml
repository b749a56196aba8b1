<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>relacc_analyzer</name>
  <version>0.1.0</version>
  <description>Navigation errors against a reference, recorded into MCAP; Allan deviations, impact ratios (eq. 20), RMSE tables and figures</description>
  <maintainer email="maintainers@relacc.dev">relacc maintainers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>gnss_ins_ekf</exec_depend>
  <exec_depend>graft_imu</exec_depend>
  <exec_depend>rclpy</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>nav_msgs</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
