<?xml version='1.0' encoding='UTF-8'?>
<!-- softgrip_ros: the dashboard's views for PlotJuggler (docs/DASHBOARD.md). Load a trial bag's
     metadata.yaml with File > Load Data, then this layout. Series names follow PlotJuggler's ROS 2
     parser: JointState entries as /topic/<name>/position, roll/pitch/yaw (rad) beside a quaternion;
     test/nodes/test_dashboard.py checks every name against a recorded trial bag. -->
<root version="2.3.8">
 <tabbed_widget name="Main Window" parent="main_window">
  <Tab tab_name="softgrip" containers="1">
   <Container>
    <DockSplitter orientation="-" count="4" sizes="0.25;0.25;0.25;0.25">
     <DockSplitter orientation="|" count="2" sizes="0.5;0.5">
      <DockArea name="Grasp force (N)">
       <plot mode="TimeSeries" style="Lines" flip_x="false" flip_y="false">
        <range left="0" right="1" top="1" bottom="0"/>
        <limitY/>
        <curve name="/grasp_load_cell/force/wrench/force/x" color="#1f77b4"/>
        <curve name="/grasp_force_controller/state/setpoint/position" color="#7f7f7f"/>
       </plot>
      </DockArea>
      <DockArea name="F1, the external force (N)">
       <plot mode="TimeSeries" style="Lines" flip_x="false" flip_y="false">
        <range left="0" right="1" top="1" bottom="0"/>
        <limitY/>
        <curve name="/push_load_cell/force/wrench/force/x" color="#ff7f0e"/>
        <curve name="/push_force_controller/state/setpoint/position" color="#7f7f7f"/>
       </plot>
      </DockArea>
     </DockSplitter>
     <DockSplitter orientation="|" count="2" sizes="0.5;0.5">
      <DockArea name="F1 inferred (object x = -F1, N) against applied">
       <plot mode="TimeSeries" style="Lines" flip_x="false" flip_y="false">
        <range left="0" right="1" top="1" bottom="0"/>
        <limitY/>
        <curve name="/push_load_cell/force/wrench/force/x" color="#ff7f0e"/>
        <curve name="/stiffness_estimator/inferred_external_force/wrench/force/x" color="#9467bd"/>
       </plot>
      </DockArea>
      <DockArea name="Motor commands (N)">
       <plot mode="TimeSeries" style="Lines" flip_x="false" flip_y="false">
        <range left="0" right="1" top="1" bottom="0"/>
        <limitY/>
        <curve name="/grasp_force_controller/state/command/position" color="#1f77b4"/>
        <curve name="/push_force_controller/state/command/position" color="#ff7f0e"/>
       </plot>
      </DockArea>
     </DockSplitter>
     <DockSplitter orientation="|" count="2" sizes="0.5;0.5">
      <DockArea name="IMU angles (rad)">
       <plot mode="TimeSeries" style="Lines" flip_x="false" flip_y="false">
        <range left="0" right="1" top="1" bottom="0"/>
        <limitY/>
        <curve name="/imu/data/orientation/roll" color="#d62728"/>
        <curve name="/imu/data/orientation/pitch" color="#2ca02c"/>
        <curve name="/imu/data/orientation/yaw" color="#1f77b4"/>
       </plot>
      </DockArea>
      <DockArea name="Turn since the reference, measured and predicted (rad)">
       <plot mode="TimeSeries" style="Lines" flip_x="false" flip_y="false">
        <range left="0" right="1" top="1" bottom="0"/>
        <limitY/>
        <curve name="/stiffness_estimator/measured_rotation/vector/x" color="#d62728"/>
        <curve name="/stiffness_estimator/measured_rotation/vector/y" color="#2ca02c"/>
        <curve name="/stiffness_estimator/measured_rotation/vector/z" color="#1f77b4"/>
        <curve name="/stiffness_estimator/displacement/twist/angular/x" color="#ff9896"/>
        <curve name="/stiffness_estimator/displacement/twist/angular/y" color="#98df8a"/>
        <curve name="/stiffness_estimator/displacement/twist/angular/z" color="#aec7e8"/>
       </plot>
      </DockArea>
     </DockSplitter>
     <DockSplitter orientation="|" count="2" sizes="0.5;0.5">
      <DockArea name="Predicted translation (m)">
       <plot mode="TimeSeries" style="Lines" flip_x="false" flip_y="false">
        <range left="0" right="1" top="1" bottom="0"/>
        <limitY/>
        <curve name="/stiffness_estimator/displacement/twist/linear/x" color="#d62728"/>
        <curve name="/stiffness_estimator/displacement/twist/linear/y" color="#2ca02c"/>
        <curve name="/stiffness_estimator/displacement/twist/linear/z" color="#1f77b4"/>
       </plot>
      </DockArea>
      <DockArea name="Grasp stiffness K_G, diagonal (N/m, N*m/rad)">
       <plot mode="TimeSeries" style="Lines" flip_x="false" flip_y="false">
        <range left="0" right="1" top="1" bottom="0"/>
        <limitY/>
        <curve name="/stiffness_estimator/grasp_stiffness/data[0]" color="#d62728"/>
        <curve name="/stiffness_estimator/grasp_stiffness/data[7]" color="#2ca02c"/>
        <curve name="/stiffness_estimator/grasp_stiffness/data[14]" color="#1f77b4"/>
        <curve name="/stiffness_estimator/grasp_stiffness/data[21]" color="#ff9896"/>
        <curve name="/stiffness_estimator/grasp_stiffness/data[28]" color="#98df8a"/>
        <curve name="/stiffness_estimator/grasp_stiffness/data[35]" color="#aec7e8"/>
       </plot>
      </DockArea>
     </DockSplitter>
    </DockSplitter>
   </Container>
  </Tab>
  <currentTabIndex index="0"/>
 </tabbed_widget>
 <use_relative_time_offset enabled="1"/>
 <Plugins>
  <plugin ID="DataLoad ROS2 bags">
   <use_header_stamp value="true"/>
   <discard_large_arrays value="true"/>
   <max_array_size value="100"/>
   <boolean_strings_to_number value="true"/>
   <remove_suffix_from_strings value="true"/>
  </plugin>
 </Plugins>
 <previouslyLoaded_Datafiles/>
 <customMathEquations/>
 <snippets/>
</root>
