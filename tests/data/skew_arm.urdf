<?xml version="1.0"?>
<!-- A 6R arm with skewed axes and offsets: no two consecutive axes meet or are parallel, no spherical wrist, no three parallel axes, so no closed-form family of cocoa_db.ik.structure covers it (the numeric solver's test chain, issue 15). -->
<robot name="skew_arm">
  <link name="world_link"/>
  <joint name="mount" type="fixed"><parent link="world_link"/><child link="arm_base"/><origin xyz="0 0 0.05"/></joint>
  <link name="arm_base"/>
  <joint name="j1" type="revolute"><parent link="arm_base"/><child link="s1"/><origin xyz="0 0 0.12" rpy="0.1 0.0 -0.07"/><axis xyz="0.000000000 0.000000000 1.000000000"/><limit lower="-3.0" upper="3.0" effort="10" velocity="2"/></joint>
  <link name="s1"/>
  <joint name="j2" type="revolute"><parent link="s1"/><child link="s2"/><origin xyz="0.03 0.07 0.11" rpy="0.1 0.05 -0.07"/><axis xyz="0.147620349 0.984135663 0.098413566"/><limit lower="-2.0" upper="2.0" effort="10" velocity="2"/></joint>
  <link name="s2"/>
  <joint name="j3" type="revolute"><parent link="s2"/><child link="s3"/><origin xyz="0.32 -0.05 0.02" rpy="0.1 0.1 -0.07"/><axis xyz="0.099875234 0.948814722 -0.299625702"/><limit lower="-2.6" upper="2.6" effort="10" velocity="2"/></joint>
  <link name="s3"/>
  <joint name="j4" type="revolute"><parent link="s3"/><child link="s4"/><origin xyz="0.12 0.04 0.03" rpy="0.1 0.15000000000000002 -0.07"/><axis xyz="0.952380952 0.190476190 0.238095238"/><limit lower="-3.0" upper="3.0" effort="10" velocity="2"/></joint>
  <link name="s4"/>
  <joint name="j5" type="revolute"><parent link="s4"/><child link="s5"/><origin xyz="0.16 0.03 -0.02" rpy="0.1 0.2 -0.07"/><axis xyz="0.093968197 0.939681971 0.328888690"/><limit lower="-2.2" upper="2.2" effort="10" velocity="2"/></joint>
  <link name="s5"/>
  <joint name="j6" type="revolute"><parent link="s5"/><child link="s6"/><origin xyz="0.02 0.09 0.05" rpy="0.1 0.25 -0.07"/><axis xyz="0.284427278 0.142213639 0.948090926"/><limit lower="-3.0" upper="3.0" effort="10" velocity="2"/></joint>
  <link name="s6"/>
  <joint name="flange" type="fixed"><parent link="s6"/><child link="tool"/><origin xyz="0.07 0.01 0.04"/></joint>
  <link name="tool"/>
</robot>
