<?xml version="1.0"?>
<!-- A small 6-DoF arm with offsets (a non-spherical wrist), for tests of the generic loader and numeric IK. -->
<robot name="small_arm">
  <link name="world_link"><collision><origin xyz="0 0 0.05"/><geometry><box size="0.3 0.3 0.1"/></geometry></collision></link>
  <joint name="mount" type="fixed"><parent link="world_link"/><child link="arm_base"/><origin xyz="0 0 0.1"/></joint>
  <link name="arm_base"/>
  <joint name="j1" type="revolute"><parent link="arm_base"/><child link="l1"/><origin xyz="0 0 0.1"/><axis xyz="0 0 1"/><limit lower="-3.1" upper="3.1" effort="10" velocity="2"/></joint>
  <link name="l1"><collision><origin xyz="0 0 0.05"/><geometry><cylinder radius="0.04" length="0.1"/></geometry></collision></link>
  <joint name="j2" type="revolute"><parent link="l1"/><child link="l2"/><origin xyz="0 0.08 0.1"/><axis xyz="0 1 0"/><limit lower="-2.0" upper="2.0" effort="10" velocity="2"/></joint>
  <link name="l2"><collision><origin xyz="0.15 0 0" rpy="0 1.5708 0"/><geometry><cylinder radius="0.03" length="0.25"/></geometry></collision></link>
  <joint name="j3" type="revolute"><parent link="l2"/><child link="l3"/><origin xyz="0.3 -0.06 0"/><axis xyz="0 1 0"/><limit lower="-2.5" upper="2.5" effort="10" velocity="2"/></joint>
  <link name="l3"><collision><origin xyz="0.125 0 0" rpy="0 1.5708 0"/><geometry><cylinder radius="0.025" length="0.2"/></geometry></collision></link>
  <joint name="j4" type="revolute"><parent link="l3"/><child link="l4"/><origin xyz="0.25 0 0"/><axis xyz="0 1 0"/><limit lower="-3.1" upper="3.1" effort="5" velocity="2"/></joint>
  <link name="l4"/>
  <joint name="j5" type="revolute"><parent link="l4"/><child link="l5"/><origin xyz="0 0.05 0"/><axis xyz="0 0 1"/><limit lower="-3.1" upper="3.1" effort="5" velocity="2"/></joint>
  <link name="l5"/>
  <joint name="j6" type="revolute"><parent link="l5"/><child link="l6"/><origin xyz="0 0 -0.05"/><axis xyz="0 1 0"/><limit lower="-3.1" upper="3.1" effort="5" velocity="2"/></joint>
  <link name="l6"/>
  <joint name="flange" type="fixed"><parent link="l6"/><child link="tool"/><origin xyz="0.06 0 0"/></joint>
  <link name="tool"/>
</robot>
