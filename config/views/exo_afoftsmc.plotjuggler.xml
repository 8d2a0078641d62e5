<?xml version='1.0' encoding='UTF-8'?>
<root>
 <tabbed_widget name="Main Window" parent="main_window">
  <Tab tab_name="Fig 3 tracking" containers="1">
   <Container>
    <DockSplitter orientation="-" count="2" sizes="0.500000;0.500000">
     <DockArea name="hip_flexion_r [rad]">
      <plot mode="TimeSeries" flip_x="false" flip_y="false" style="Lines">
       <range left="0" right="1" top="1" bottom="-1" />
       <limitY />
       <curve name="/joint_states/hip_flexion_r/position" color="#1f77b4" />
       <curve name="/exo_controller/internals/q_d/hip_flexion_r/position" color="#d62728" />
      </plot>
     </DockArea>
     <DockArea name="knee_flexion_r [rad]">
      <plot mode="TimeSeries" flip_x="false" flip_y="false" style="Lines">
       <range left="0" right="1" top="1" bottom="-1" />
       <limitY />
       <curve name="/joint_states/knee_flexion_r/position" color="#1f77b4" />
       <curve name="/exo_controller/internals/q_d/knee_flexion_r/position" color="#d62728" />
      </plot>
     </DockArea>
    </DockSplitter>
   </Container>
  </Tab>
  <Tab tab_name="Fig 4 control inputs" containers="1">
   <Container>
    <DockSplitter orientation="-" count="2" sizes="0.500000;0.500000">
     <DockArea name="hip_flexion_r [N·m]">
      <plot mode="TimeSeries" flip_x="false" flip_y="false" style="Lines">
       <range left="0" right="1" top="1" bottom="-1" />
       <limitY />
       <curve name="/exo_controller/effort_command/hip_flexion_r/effort" color="#1f77b4" />
      </plot>
     </DockArea>
     <DockArea name="knee_flexion_r [N·m]">
      <plot mode="TimeSeries" flip_x="false" flip_y="false" style="Lines">
       <range left="0" right="1" top="1" bottom="-1" />
       <limitY />
       <curve name="/exo_controller/effort_command/knee_flexion_r/effort" color="#1f77b4" />
      </plot>
     </DockArea>
    </DockSplitter>
   </Container>
  </Tab>
  <Tab tab_name="Fig 5 tracking errors" containers="1">
   <Container>
    <DockSplitter orientation="-" count="2" sizes="0.500000;0.500000">
     <DockArea name="hip_flexion_r [rad]">
      <plot mode="TimeSeries" flip_x="false" flip_y="false" style="Lines">
       <range left="0" right="1" top="1" bottom="-1" />
       <limitY />
       <curve name="/exo_controller/internals/e1/hip_flexion_r/position" color="#1f77b4" />
      </plot>
     </DockArea>
     <DockArea name="knee_flexion_r [rad]">
      <plot mode="TimeSeries" flip_x="false" flip_y="false" style="Lines">
       <range left="0" right="1" top="1" bottom="-1" />
       <limitY />
       <curve name="/exo_controller/internals/e1/knee_flexion_r/position" color="#1f77b4" />
      </plot>
     </DockArea>
    </DockSplitter>
   </Container>
  </Tab>
  <Tab tab_name="Fig 6 sliding variables" containers="1">
   <Container>
    <DockSplitter orientation="-" count="2" sizes="0.500000;0.500000">
     <DockArea name="hip_flexion_r [rad/s]">
      <plot mode="TimeSeries" flip_x="false" flip_y="false" style="Lines">
       <range left="0" right="1" top="1" bottom="-1" />
       <limitY />
       <curve name="/exo_controller/internals/s/hip_flexion_r/position" color="#1f77b4" />
      </plot>
     </DockArea>
     <DockArea name="knee_flexion_r [rad/s]">
      <plot mode="TimeSeries" flip_x="false" flip_y="false" style="Lines">
       <range left="0" right="1" top="1" bottom="-1" />
       <limitY />
       <curve name="/exo_controller/internals/s/knee_flexion_r/position" color="#1f77b4" />
      </plot>
     </DockArea>
    </DockSplitter>
   </Container>
  </Tab>
  <Tab tab_name="Adaptive gain P" containers="1">
   <Container>
    <DockSplitter orientation="-" count="2" sizes="0.500000;0.500000">
     <DockArea name="hip_flexion_r [1]">
      <plot mode="TimeSeries" flip_x="false" flip_y="false" style="Lines">
       <range left="0" right="1" top="1" bottom="-1" />
       <limitY />
       <curve name="/exo_controller/internals/P/hip_flexion_r/position" color="#1f77b4" />
      </plot>
     </DockArea>
     <DockArea name="knee_flexion_r [1]">
      <plot mode="TimeSeries" flip_x="false" flip_y="false" style="Lines">
       <range left="0" right="1" top="1" bottom="-1" />
       <limitY />
       <curve name="/exo_controller/internals/P/knee_flexion_r/position" color="#1f77b4" />
      </plot>
     </DockArea>
    </DockSplitter>
   </Container>
  </Tab>
  <Tab tab_name="Session and loop" containers="1">
   <Container>
    <DockSplitter orientation="-" count="2" sizes="0.500000;0.500000">
     <DockArea name="session factors">
      <plot mode="TimeSeries" flip_x="false" flip_y="false" style="Lines">
       <range left="0" right="1" top="1" bottom="-1" />
       <limitY />
       <curve name="/exo_reference/mode/exo_afoftsmc/exo_reference: session/cadence" color="#1f77b4" />
       <curve name="/exo_reference/mode/exo_afoftsmc/exo_reference: session/rom" color="#d62728" />
       <curve name="/exo_reference/mode/exo_afoftsmc/exo_reference: session/step_height" color="#2ca02c" />
      </plot>
     </DockArea>
     <DockArea name="loop p99 [us]">
      <plot mode="TimeSeries" flip_x="false" flip_y="false" style="Lines">
       <range left="0" right="1" top="1" bottom="-1" />
       <limitY />
       <curve name="/diagnostics/exo_afoftsmc/exo_controller: loop/compute_us_p99" color="#1f77b4" />
       <curve name="/diagnostics/exo_afoftsmc/exo_plant_sim: loop/latency_us_p99" color="#d62728" />
      </plot>
     </DockArea>
    </DockSplitter>
   </Container>
  </Tab>
  <currentTabIndex index="0" />
 </tabbed_widget>
 <use_relative_time_offset enabled="1" />
 <customMathEquations />
 <snippets />
</root>
