"""load_robot refuses bad models at load time (issue 18 item 4): a RobotModelError naming the
file and the element, for hand-edited copies of CoCoA's files and of the stock Panda's."""

from __future__ import annotations

import re
import shutil
from pathlib import Path

import pytest

from cocoa_db.errors import RobotModelError
from cocoa_db.robot import DEFAULT_SRDF, DEFAULT_URDF, load_robot
from cocoa_db.robot.model_checks import MAX_LINKS

def _erd() -> Path:
    """example-robot-data's robots folder (the test extra), or a skip."""
    try:
        from cocoa_db.robot.stock import robots_dir

        return Path(robots_dir())
    except RobotModelError as exc:
        pytest.skip(f"example-robot-data is needed: {exc}")


def _copy(tmp_path, robot: str):
    """Copies of a robot's URDF and SRDF in ``tmp_path``: ``(urdf, srdf, load)``."""
    if robot == "cocoa":
        urdf, srdf, extra = DEFAULT_URDF, DEFAULT_SRDF, {}
    else:
        erd = _erd()
        urdf, srdf = erd / "panda_description/urdf/panda.urdf", erd / "panda_description/srdf/panda.srdf"
        extra = {"collision_meshes": False}   # the copy is away from its package's meshes
    u, s = tmp_path / f"{robot}.urdf", tmp_path / f"{robot}.srdf"
    shutil.copy(urdf, u)
    shutil.copy(srdf, s)
    return u, s, lambda: load_robot(u, s, **extra)


def _edit(path: Path, old: str, new: str) -> None:
    text = path.read_text()
    assert text.count(old) >= 1, f"{old!r} not in {path}"
    path.write_text(text.replace(old, new, 1))


# (robot, file, old text, new text, what the message must say); each edit is on one element
URDF_CASES = {
    "inverted": ("cocoa", 'lower="-2.35619449" upper="0.785398163"', 'lower="0.9" upper="0.785398163"',
                 r"<joint name='left_elbow'> <limit>: lower=0.9 is above upper=0.785398"),
    "nan-limit": ("cocoa", 'lower="-2.35619449" upper="0.785398163"', 'lower="nan" upper="0.785398163"',
                  r"<joint name='left_elbow'> <limit>: lower='nan' must be a finite number"),
    "inf-limit": ("cocoa", 'lower="-2.35619449" upper="0.785398163"', 'lower="-2.35619449" upper="inf"',
                  r"<joint name='left_elbow'> <limit>: upper='inf' must be a finite number"),
    "text-limit": ("cocoa", 'lower="-2.35619449" upper="0.785398163"', 'lower="low" upper="0.785398163"',
                   r"<joint name='left_elbow'> <limit>: lower='low' is not a number"),
    "nan-velocity": ("cocoa", 'effort="12" velocity="2"/>\n  </joint>\n  <link name="left_elbow_link">',
                     'effort="12" velocity="nan"/>\n  </joint>\n  <link name="left_elbow_link">',
                     r"<joint name='left_elbow'> <limit>: velocity='nan' must be a finite number"),
    "zero-axis": ("cocoa", '<child link="left_elbow_link"/>\n    <origin xyz="0.552 0 0" rpy="0 0 0"/>\n    <axis xyz="0 1 0"/>',
                  '<child link="left_elbow_link"/>\n    <origin xyz="0.552 0 0" rpy="0 0 0"/>\n    <axis xyz="0 0 0"/>',
                  r"<joint name='left_elbow'> <axis xyz='0 0 0'> must be 3 finite numbers, not all zero"),
    "nan-axis": ("cocoa", '<child link="left_elbow_link"/>\n    <origin xyz="0.552 0 0" rpy="0 0 0"/>\n    <axis xyz="0 1 0"/>',
                 '<child link="left_elbow_link"/>\n    <origin xyz="0.552 0 0" rpy="0 0 0"/>\n    <axis xyz="0 nan 0"/>',
                 r"<joint name='left_elbow'> <axis xyz='0 nan 0'>"),
    "panda-inverted": ("panda", '<limit effort="87.0" lower="-3.0718" upper="-0.0698" velocity="2.175"/>',
                       '<limit effort="87.0" lower="-0.0698" upper="-3.0718" velocity="2.175"/>',
                       r"<joint name='panda_joint4'> <limit>: lower=-0.0698 is above upper=-3.0718"),
    "panda-zero-axis": ("panda", '<child link="panda_link4"/>\n        <axis xyz="0 0 1"/>',
                        '<child link="panda_link4"/>\n        <axis xyz="0 0 0"/>', r"<joint name='panda_joint4'> <axis"),
    "panda-bad-mimic": ("panda", '<mimic joint="panda_finger_joint1"', '<mimic joint="no_such_joint"',
                        r"<mimic joint='no_such_joint'> names no joint"),
}

SRDF_CASES = {
    "state-outside": ("cocoa", '<joint name="left_shoulder_pitch" value="1"/>', '<joint name="left_shoulder_pitch" value="9"/>',
                      r"<group_state name='home' group='left_arm'>: 'left_shoulder_pitch' = 9 is outside its URDF limits"),
    "state-nan": ("cocoa", '<joint name="left_shoulder_pitch" value="1"/>', '<joint name="left_shoulder_pitch" value="nan"/>',
                  r"<group_state name='home' group='left_arm'>: 'left_shoulder_pitch' = nan must be a finite number"),
    "state-unknown-joint": ("cocoa", '<joint name="left_shoulder_pitch" value="1"/>', '<joint name="left_shoulder_pitchh" value="1"/>',
                            r"<group_state name='home' group='left_arm'> <joint> names the joint 'left_shoulder_pitchh'"),
    "state-unknown-group": ("cocoa", '<group_state name="home" group="left_arm">', '<group_state name="home" group="left_armm">',
                            r"<group_state name='home' group='left_armm'> names the group 'left_armm'"),
    "ee-link": ("cocoa", 'parent_link="left_palm_link"', 'parent_link="left_palm"',
                r"<end_effector name='left_gripper'> parent_link names the link 'left_palm'"),
    "ee-group": ("cocoa", 'parent_link="left_palm_link" group="left_gripper"', 'parent_link="left_palm_link" group="left_hand"',
                 r"<end_effector name='left_gripper'> group names the group 'left_hand'"),
    "ee-parent-group": ("cocoa", 'parent_group="left_arm"', 'parent_group="left_limb"',
                        r"<end_effector name='left_gripper'> parent_group names the group 'left_limb'"),
    "panda-state-outside": ("panda", '<joint name="panda_joint2" value="-0.785398"/>', '<joint name="panda_joint2" value="-2.5"/>',
                            r"<group_state name='default' group='arm_and_hand'>: 'panda_joint2' = -2.5 is outside"),
    "panda-group-joint": ("panda", '<joint name="panda_joint1"/>', '<joint name="panda_joint11"/>',
                          r"<group name='arm'> <joint> names the joint 'panda_joint11'"),
    "chain-link": ("cocoa", 'tip_link="left_tool"', 'tip_link="left_tooll"',
                   r"<group name='left_arm'> <chain tip_link> names the link 'left_tooll'"),
    "chain-base": ("cocoa", 'base_link="left_arm_mount"', 'base_link="left_mount"',
                   r"<group name='left_arm'> <chain base_link> names the link 'left_mount'"),
    "group-link": ("cocoa", '<link name="left_finger_1_link"/>', '<link name="left_finger_3_link"/>',
                   r"<group name='left_gripper'> <link> names the link 'left_finger_3_link'"),
    "panda-disabled-pair": ("panda", 'link1="panda_hand" link2="panda_leftfinger"', 'link1="panda_hand" link2="panda_lefttfinger"',
                            r"<disable_collisions link1='panda_hand' link2='panda_lefttfinger'> names the link 'panda_lefttfinger'"),
}


@pytest.mark.parametrize("case", sorted(URDF_CASES))
def test_a_bad_urdf_is_refused_naming_the_file_and_the_element(case, tmp_path):
    robot, old, new, message = URDF_CASES[case]
    u, s, load = _copy(tmp_path, robot)
    _edit(u, old, new)
    with pytest.raises(RobotModelError) as info:
        load()
    assert f"urdf {str(u)!r}" in str(info.value)
    assert re.search(message, str(info.value)), str(info.value)


@pytest.mark.parametrize("case", sorted(SRDF_CASES))
def test_a_bad_srdf_is_refused_naming_the_file_and_the_element(case, tmp_path):
    robot, old, new, message = SRDF_CASES[case]
    if robot == "panda":
        text = (_erd() / "panda_description/srdf/panda.srdf").read_text()
        if old not in text:
            pytest.skip(f"this example-robot-data's panda.srdf has no {old!r}")
    u, s, load = _copy(tmp_path, robot)
    _edit(s, old, new)
    with pytest.raises(RobotModelError) as info:
        load()
    assert f"srdf {str(s)!r}" in str(info.value)
    assert re.search(message, str(info.value)), str(info.value)


def test_a_passive_joint_or_a_virtual_child_link_that_does_not_exist_is_refused(tmp_path):
    u, s, load = _copy(tmp_path, "cocoa")
    _edit(s, "</robot>", '  <passive_joint name="no_such_joint"/>\n</robot>')
    with pytest.raises(RobotModelError, match=r"<passive_joint> names the joint 'no_such_joint'"):
        load()
    u, s, load = _copy(tmp_path, "cocoa")
    _edit(s, "</robot>", '  <virtual_joint name="odom" type="planar" parent_frame="odom" child_link="base_linkk"/>\n</robot>')
    with pytest.raises(RobotModelError, match=r"<virtual_joint name='odom'> names the link 'base_linkk'"):
        load()


def test_what_moveit_srdfs_legitimately_hold_still_loads(tmp_path):
    # a virtual joint named in a group and a state, a passive joint naming it, a disabled pair of
    # links without collision geometry, a state at a limit, a joint whose lower == upper
    u, s, load = _copy(tmp_path, "cocoa")
    root_link = load_robot().model.frames[1].name
    _edit(s, "</robot>", f'''  <virtual_joint name="odom" type="planar" parent_frame="odom" child_link="{root_link}"/>
  <group name="odom_group"><joint name="odom"/></group>
  <group_state name="origin" group="odom_group"><joint name="odom" value="0 0 0"/></group_state>
  <passive_joint name="odom"/>
  <disable_collisions link1="{root_link}" link2="left_elbow_link" reason="Never"/>
</robot>''')
    _edit(s, '<joint name="left_shoulder_pitch" value="1"/>', '<joint name="left_shoulder_pitch" value="1.0000000001"/>')
    _edit(u, 'lower="-3.14159265" upper="3.14159265" effort="10"', 'lower="0.5" upper="0.5" effort="10"')  # wheel_fl_steer
    r = load()
    k = r.active_joint_names.index("wheel_fl_steer")
    assert r.lower[k] == r.upper[k] == 0.5 and r.mobile_base and "odom" in r.srdf.passive_joints


def test_a_chain_over_the_size_limit_is_refused_before_pinocchio_builds_it(tmp_path, monkeypatch):
    import pinocchio

    def never(*a, **k):
        raise AssertionError("pinocchio was asked to build an oversized model")

    monkeypatch.setattr(pinocchio, "buildModelFromXML", never)
    n = MAX_LINKS + 1
    links = "".join(f'<link name="l{i}"/>' for i in range(n))
    joints = "".join(f'<joint name="j{i}" type="revolute"><parent link="l{i}"/><child link="l{i + 1}"/>'
                     f'<axis xyz="0 0 1"/><limit lower="-1" upper="1" effort="1" velocity="1"/></joint>'
                     for i in range(n - 1))
    u, s = tmp_path / "long.urdf", tmp_path / "long.srdf"
    u.write_text(f'<robot name="long">{links}{joints}</robot>')
    s.write_text('<robot name="long"><group name="arm"><chain base_link="l0" tip_link="l5"/></group></robot>')
    with pytest.raises(RobotModelError, match=rf"urdf {re.escape(repr(str(u)))} has {n} <link> elements; at most "
                                               rf"{MAX_LINKS} are supported .*MAX_LINKS"):
        load_robot(u, s)


@pytest.mark.parametrize("name", ["cocoa", "panda", "ur5", "pr2"])
def test_the_stock_robots_and_cocoa_still_load(name, tmp_path):
    if name == "cocoa":
        r = load_robot()
        assert r.nv == 25 and set(r.manipulator_names) == {"left_arm", "right_arm"}
        return
    erd = _erd()
    files = {"panda": ("panda_description/urdf/panda.urdf", "panda_description/srdf/panda.srdf"),
             "ur5": ("ur_description/urdf/ur5_robot.urdf", "ur_description/srdf/ur5.srdf"),
             "pr2": ("pr2_description/urdf/pr2.urdf", "pr2_description/srdf/pr2.srdf")}[name]
    r = load_robot(erd / files[0], erd / files[1])
    assert r.nv == {"panda": 8, "ur5": 6, "pr2": 20}[name]
