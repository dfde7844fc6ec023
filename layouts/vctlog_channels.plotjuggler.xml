<?xml version='1.0' encoding='UTF-8'?>
<root>
 <tabbed_widget name="Main Window" parent="main_window">
  <Tab tab_name="inlet" containers="1">
   <Container>
    <DockSplitter orientation="-" sizes="0.333333;0.333333;0.333333" count="3">
     <DockArea name="position vs reference">
      <plot mode="TimeSeries" style="Lines" flip_x="false" flip_y="false">
       <limitY />
       <curve name="/vct/inlet/position_deg" color="#1f77b4" />
       <curve name="/vct/inlet/reference_deg" color="#d62728" />
       <curve name="/vct/inlet/measured_deg" color="#8c8c8c" />
      </plot>
     </DockArea>
     <DockArea name="velocity ±2σ">
      <plot mode="TimeSeries" style="Lines" flip_x="false" flip_y="false">
       <limitY />
       <curve name="/vct/inlet/velocity_deg_s" color="#1f77b4" />
       <curve name="/vct/inlet/velocity_lo" color="#8c8c8c" />
       <curve name="/vct/inlet/velocity_hi" color="#8c8c8c" />
      </plot>
     </DockArea>
     <DockArea name="duty">
      <plot mode="TimeSeries" style="Lines" flip_x="false" flip_y="false">
       <limitY />
       <curve name="/vct/inlet/duty" color="#2ca02c" />
      </plot>
     </DockArea>
    </DockSplitter>
   </Container>
  </Tab>
  <Tab tab_name="exhaust" containers="1">
   <Container>
    <DockSplitter orientation="-" sizes="0.333333;0.333333;0.333333" count="3">
     <DockArea name="position vs reference">
      <plot mode="TimeSeries" style="Lines" flip_x="false" flip_y="false">
       <limitY />
       <curve name="/vct/exhaust/position_deg" color="#1f77b4" />
       <curve name="/vct/exhaust/reference_deg" color="#d62728" />
       <curve name="/vct/exhaust/measured_deg" color="#8c8c8c" />
      </plot>
     </DockArea>
     <DockArea name="velocity ±2σ">
      <plot mode="TimeSeries" style="Lines" flip_x="false" flip_y="false">
       <limitY />
       <curve name="/vct/exhaust/velocity_deg_s" color="#1f77b4" />
       <curve name="/vct/exhaust/velocity_lo" color="#8c8c8c" />
       <curve name="/vct/exhaust/velocity_hi" color="#8c8c8c" />
      </plot>
     </DockArea>
     <DockArea name="duty">
      <plot mode="TimeSeries" style="Lines" flip_x="false" flip_y="false">
       <limitY />
       <curve name="/vct/exhaust/duty" color="#2ca02c" />
      </plot>
     </DockArea>
    </DockSplitter>
   </Container>
  </Tab>
  <Tab tab_name="engine" containers="1">
   <Container>
    <DockSplitter orientation="-" sizes="0.333333;0.333333;0.333333" count="3">
     <DockArea name="engine speed (rpm)">
      <plot mode="TimeSeries" style="Lines" flip_x="false" flip_y="false">
       <limitY />
       <curve name="/engine/engine_speed_rpm" color="#1f77b4" />
      </plot>
     </DockArea>
     <DockArea name="manifold pressure (kPa)">
      <plot mode="TimeSeries" style="Lines" flip_x="false" flip_y="false">
       <limitY />
       <curve name="/engine/map_kpa" color="#1f77b4" />
      </plot>
     </DockArea>
     <DockArea name="oil temperature (°C)">
      <plot mode="TimeSeries" style="Lines" flip_x="false" flip_y="false">
       <limitY />
       <curve name="/engine/oil_temp_c" color="#1f77b4" />
      </plot>
     </DockArea>
    </DockSplitter>
   </Container>
  </Tab>
  <currentTabIndex index="0" />
 </tabbed_widget>
 <use_relative_time_offset enabled="1" />
 <Plugins>
  <plugin ID="DataLoad MCAP" />
 </Plugins>
 <customMathEquations>
  <snippet name="/vct/inlet/velocity_lo">
   <global />
   <function>return value - 2 * v1</function>
   <linked_source>/vct/inlet/velocity_deg_s</linked_source>
   <additional_sources>
    <v1>/vct/inlet/velocity_std_deg_s</v1>
   </additional_sources>
  </snippet>
  <snippet name="/vct/inlet/velocity_hi">
   <global />
   <function>return value + 2 * v1</function>
   <linked_source>/vct/inlet/velocity_deg_s</linked_source>
   <additional_sources>
    <v1>/vct/inlet/velocity_std_deg_s</v1>
   </additional_sources>
  </snippet>
  <snippet name="/vct/exhaust/velocity_lo">
   <global />
   <function>return value - 2 * v1</function>
   <linked_source>/vct/exhaust/velocity_deg_s</linked_source>
   <additional_sources>
    <v1>/vct/exhaust/velocity_std_deg_s</v1>
   </additional_sources>
  </snippet>
  <snippet name="/vct/exhaust/velocity_hi">
   <global />
   <function>return value + 2 * v1</function>
   <linked_source>/vct/exhaust/velocity_deg_s</linked_source>
   <additional_sources>
    <v1>/vct/exhaust/velocity_std_deg_s</v1>
   </additional_sources>
  </snippet>
 </customMathEquations>
</root>
