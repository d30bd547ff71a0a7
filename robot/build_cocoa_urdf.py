"""Write robot/cocoa.urdf and the group part of robot/cocoa.srdf from the numbers below.

Every number is named here once, with its source in the thesis (see robot/README.md).
Run ``python robot/build_cocoa_urdf.py`` then ``python robot/compute_disabled_collisions.py``
(which appends the computed ``disable_collisions`` pairs to the SRDF).
"""

from __future__ import annotations

import math
from pathlib import Path
from xml.sax.saxutils import quoteattr

HERE = Path(__file__).resolve().parent
DEG = math.pi / 180.0

# --- base (Sections 2.3.1-2.3.2) ---------------------------------------------------------
BASE_SIZE = 0.70            # m, square 700 x 700 mm (2.3.1)
BASE_HEIGHT = 0.25          # m, top of the base above the ground (2.3.1)
BASE_BODY_BOTTOM = 0.10     # m, choice: clearance under the body for the wheel modules
BASE_MASS = 60.0            # kg, choice (thesis silent)
WHEEL_OFFSET = 0.25         # m, steering axes at (+-0.25, +-0.25): choice, inside the corners
WHEEL_RADIUS = 0.075        # m, choice (thesis silent)
WHEEL_WIDTH = 0.05          # m, choice
STEER_LIMIT = math.pi       # rad, choice: +-180 deg covers q and q + pi
STEER_VELOCITY = 4.5        # rad/s: 7500 rpm motor / (74 * 7/3) (2.3.2, 2.1.2 motor)
DRIVE_VELOCITY = 20.0       # rad/s: 1.5 m/s at the wheel, motorised-wheelchair speed (choice)

# --- torso (Section 2.4) -----------------------------------------------------------------
TORSO_MIN = 0.53            # m, 530 mm <= d_torso (2.4)
TORSO_MAX = 0.93            # m, d_torso <= 930 mm (2.4); stroke 400 mm
TORSO_VELOCITY = 0.015      # m/s, 15 mm/s under maximal load (2.4)
TORSO_EFFORT = 2500.0       # N, 2.5 kN (2.4)
TORSO_MASS = 12.0           # kg, choice
SHOULDER_HALF_DISTANCE = 0.27  # m, 540 mm between the shoulders (2.4; see README for 700 mm)

# --- arms (eq. 2.1-2.3, Sections 2.1.2-2.1.3) --------------------------------------------
L1 = 0.260                  # m, |r_ON|: mount O to shoulder centre N, along the yaw axis
L3 = 0.552                  # m, |r_NM|: upper arm
L5 = 0.396                  # m, |r_ME|: forearm
L6 = 0.067                  # m, |r_PR|: forearm end to wrist centre
L7 = 0.042                  # m, |r_RS|: wrist centre to palm
L8 = 0.140                  # m, |r_ST|: palm to gripper tip T
ARM_VELOCITY = 2.0          # rad/s at each joint (2.1.2)
PIVOT_EFFORT = 12.0         # N m, Bowden pivoting joints (2.1.2)
ROTATE_EFFORT = 5.0         # N m, Bowden rotating joints (2.1.2)
WRIST_EFFORT = 2.5          # N m, wrist and gripper modules (2.1.2)
GRIPPER_VELOCITY = 5.76     # rad/s, 55 rpm (2.1.2)
ARM_MASSES = {              # kg; sum of the 5-DoF arm = 1.15 (Table 1 / 2.1.2)
    "shoulder_yaw_link": 0.15, "shoulder_pitch_link": 0.10, "upper_arm_link": 0.45, "forearm_link": 0.45,
}
WRIST_MASSES = {            # kg; wrist + gripper module = 0.40 (2.1.2)
    "wrist_pitch_link": 0.10, "wrist_yaw_link": 0.10, "palm_link": 0.10, "finger_1_link": 0.05, "finger_2_link": 0.05,
}
LINK_RADIUS = 0.035         # m, choice: aluminium tube + joint housing
HUB_HEIGHT = 0.05           # m, choice: shoulder-yaw turntable at O
FINGER_PIVOT = 0.040        # m, finger pivots at +-40 mm from the palm axis (choice)
FINGER_THICKNESS = 0.016    # m, choice
FINGER_LENGTH = L8          # m, the fingertips reach T

ARM_LIMITS = {  # (lower, upper) in degrees, eq. 2.1 and 2.3
    "shoulder_yaw": (-180, 180), "shoulder_pitch": (-90, 90), "shoulder_roll": (-180, 180),
    "elbow": (-135, 45), "forearm_roll": (-180, 180), "wrist_pitch": (-90, 90), "wrist_yaw": (-90, 90),
    "gripper": (-60, 60),
}
HOME = {"shoulder_yaw": 0.0, "shoulder_pitch": 1.0, "shoulder_roll": 0.0, "elbow": -1.0,
        "forearm_roll": 0.0, "wrist_pitch": 0.0, "wrist_yaw": 0.0, "gripper": 0.3}
# Navigation pose: both arms folded inside the base's 0.70 m footprint (the right arm mirrors
# the left about the x-z plane). Searched near the first tuck (-3.10, 1.16, -2.85, -1.67, -0.80,
# -1.52, 0.79), which cleared the shoulder by 3 mm only, so that a controller's tracking error of
# 0.03 rad in one joint touched it: this one keeps 14 mm between any two links, and 9 mm with any
# one joint 0.05 rad off.
TUCK_LEFT = (-3.09, 1.08, -2.81, -1.64, -0.76, -1.50, 0.72)
TUCK_MIRROR = (-1, 1, -1, 1, -1, 1, -1)


def fmt(*xs: float) -> str:
    return " ".join(f"{x:.6g}" for x in xs)


def inertial(mass: float, shape: str, dims, origin=(0, 0, 0), rpy=(0, 0, 0)) -> str:
    """Solid-body inertia of a box (dims x, y, z) or a cylinder (radius, length along z)."""
    if shape == "box":
        x, y, z = dims
        ixx, iyy, izz = mass * (y * y + z * z) / 12, mass * (x * x + z * z) / 12, mass * (x * x + y * y) / 12
    else:
        r, h = dims
        ixx = iyy = mass * (3 * r * r + h * h) / 12
        izz = mass * r * r / 2
    return (f'    <inertial><origin xyz="{fmt(*origin)}" rpy="{fmt(*rpy)}"/><mass value="{mass:.6g}"/>'
            f'<inertia ixx="{ixx:.6g}" ixy="0" ixz="0" iyy="{iyy:.6g}" iyz="0" izz="{izz:.6g}"/></inertial>\n')


def geometry(shape: str, dims) -> str:
    if shape == "box":
        return f'<box size="{fmt(*dims)}"/>'
    if shape == "sphere":
        return f'<sphere radius="{dims[0]:.6g}"/>'
    return f'<cylinder radius="{dims[0]:.6g}" length="{dims[1]:.6g}"/>'


def link(name: str, mass: float, shapes, inertia_shape=None) -> str:
    """A link whose visual and collision geometry are the same primitives.

    ``shapes``: list of (shape, dims, xyz, rpy). The inertia is that of the first shape.
    """
    out = f"  <link name={quoteattr(name)}>\n"
    if mass > 0 and shapes:
        shape, dims, xyz, rpy = inertia_shape or shapes[0]
        out += inertial(mass, "box" if shape == "box" else "cylinder",
                        dims if shape != "sphere" else (dims[0], 2 * dims[0]), xyz, rpy)
    for shape, dims, xyz, rpy in shapes:
        g = geometry(shape, dims)
        o = f'<origin xyz="{fmt(*xyz)}" rpy="{fmt(*rpy)}"/>'
        out += f"    <visual>{o}<geometry>{g}</geometry></visual>\n"
        out += f"    <collision>{o}<geometry>{g}</geometry></collision>\n"
    return out + "  </link>\n"


def joint(name, kind, parent, child, xyz=(0, 0, 0), rpy=(0, 0, 0), axis=None, limits=None, mimic=None) -> str:
    out = f'  <joint name={quoteattr(name)} type="{kind}">\n'
    out += f'    <parent link="{parent}"/><child link="{child}"/>\n'
    out += f'    <origin xyz="{fmt(*xyz)}" rpy="{fmt(*rpy)}"/>\n'
    if axis is not None:
        out += f'    <axis xyz="{fmt(*axis)}"/>\n'
    if limits is not None:
        lo, hi, effort, vel = limits
        lim = f'lower="{lo:.9g}" upper="{hi:.9g}" ' if lo is not None else ""
        out += f'    <limit {lim}effort="{effort:.6g}" velocity="{vel:.6g}"/>\n'
    if mimic is not None:
        out += f'    <mimic joint="{mimic[0]}" multiplier="{mimic[1]:.6g}" offset="0"/>\n'
    return out + "  </joint>\n"


CYL_X = (0, math.pi / 2, 0)   # rpy turning a z-cylinder onto the x axis
CYL_Y = (math.pi / 2, 0, 0)   # rpy turning a z-cylinder onto the y axis


def arm(side: str, y: float) -> str:
    p = f"{side}_"
    outboard = 1.0 if y > 0 else -1.0
    lim = {k: (v[0] * DEG, v[1] * DEG) for k, v in ARM_LIMITS.items()}
    r = LINK_RADIUS
    out = joint(f"{p}arm_mount_joint", "fixed", "torso_link", f"{p}arm_mount", xyz=(0, y, 0))
    out += link(f"{p}arm_mount", 0.0, [])
    # 1 shoulder yaw about z at O; link 1 carries N at l1 up the yaw axis: a turntable hub at O
    # and an outboard clevis plate beside the upper arm's pitch plane, so the arm can swing past it
    out += joint(f"{p}shoulder_yaw", "revolute", f"{p}arm_mount", f"{p}shoulder_yaw_link",
                 axis=(0, 0, 1), limits=(*lim["shoulder_yaw"], ROTATE_EFFORT, ARM_VELOCITY))
    plate_h = L1 + 0.03 - HUB_HEIGHT
    out += link(f"{p}shoulder_yaw_link", ARM_MASSES["shoulder_yaw_link"],
                [("box", (0.06, 0.015, plate_h), (0, outboard * 0.06, HUB_HEIGHT + plate_h / 2), (0, 0, 0)),
                 ("cylinder", (0.05, HUB_HEIGHT), (0, 0, HUB_HEIGHT / 2), (0, 0, 0))])
    # 2 shoulder pitch about y at N
    out += joint(f"{p}shoulder_pitch", "revolute", f"{p}shoulder_yaw_link", f"{p}shoulder_pitch_link",
                 xyz=(0, 0, L1), axis=(0, 1, 0), limits=(*lim["shoulder_pitch"], PIVOT_EFFORT, ARM_VELOCITY))
    out += link(f"{p}shoulder_pitch_link", ARM_MASSES["shoulder_pitch_link"],
                [("sphere", (r + 0.01,), (0, 0, 0), (0, 0, 0))])
    # 3 shoulder roll about x (the upper arm's own axis) at N
    out += joint(f"{p}shoulder_roll", "revolute", f"{p}shoulder_pitch_link", f"{p}upper_arm_link",
                 axis=(1, 0, 0), limits=(*lim["shoulder_roll"], ROTATE_EFFORT, ARM_VELOCITY))
    out += link(f"{p}upper_arm_link", ARM_MASSES["upper_arm_link"],
                [("cylinder", (r, L3 - 2 * r - 0.02), (L3 / 2, 0, 0), CYL_X)])
    # 4 elbow pitch about y at M
    out += joint(f"{p}elbow", "revolute", f"{p}upper_arm_link", f"{p}elbow_link",
                 xyz=(L3, 0, 0), axis=(0, 1, 0), limits=(*lim["elbow"], PIVOT_EFFORT, ARM_VELOCITY))
    out += link(f"{p}elbow_link", 0.0, [("sphere", (r + 0.005,), (0, 0, 0), (0, 0, 0))])
    # 5 forearm roll about x at M; the forearm runs M -> E -> P (l5) and P -> R (l6)
    out += joint(f"{p}forearm_roll", "revolute", f"{p}elbow_link", f"{p}forearm_link",
                 axis=(1, 0, 0), limits=(*lim["forearm_roll"], ROTATE_EFFORT, ARM_VELOCITY))
    fl = L5 + L6
    out += link(f"{p}forearm_link", ARM_MASSES["forearm_link"],
                [("cylinder", (r - 0.005, fl - 2 * r - 0.03), (fl / 2 - 0.005, 0, 0), CYL_X)])
    # 6 wrist pitch about y at R (the wrist centre); 7 wrist yaw about z at R: spherical wrist
    out += joint(f"{p}wrist_pitch", "revolute", f"{p}forearm_link", f"{p}wrist_pitch_link",
                 xyz=(fl, 0, 0), axis=(0, 1, 0), limits=(*lim["wrist_pitch"], WRIST_EFFORT, ARM_VELOCITY))
    out += link(f"{p}wrist_pitch_link", WRIST_MASSES["wrist_pitch_link"],
                [("sphere", (0.025,), (0, 0, 0), (0, 0, 0))])
    out += joint(f"{p}wrist_yaw", "revolute", f"{p}wrist_pitch_link", f"{p}wrist_yaw_link",
                 axis=(0, 0, 1), limits=(*lim["wrist_yaw"], WRIST_EFFORT, ARM_VELOCITY))
    out += link(f"{p}wrist_yaw_link", WRIST_MASSES["wrist_yaw_link"],
                [("cylinder", (0.025, 0.02), (0.02, 0, 0), CYL_X)])
    # palm at S, l7 from the wrist centre
    out += joint(f"{p}palm_joint", "fixed", f"{p}wrist_yaw_link", f"{p}palm_link", xyz=(L7, 0, 0))
    out += link(f"{p}palm_link", WRIST_MASSES["palm_link"],
                [("box", (0.02, 2 * FINGER_PIVOT + 0.03, 0.05), (0.005, 0, 0), (0, 0, 0))])
    # gripper: one DoF, finger 2 mimics finger 1 mirrored; +alpha opens (eq. 2.3)
    for i, (sy, mult) in enumerate(((1, None), (-1, -1.0)), start=1):
        out += joint(f"{p}gripper" if i == 1 else f"{p}gripper_mimic", "revolute", f"{p}palm_link",
                     f"{p}finger_{i}_link", xyz=(0.015, sy * FINGER_PIVOT, 0), axis=(0, 0, 1),
                     limits=(*lim["gripper"], WRIST_EFFORT, GRIPPER_VELOCITY),
                     mimic=None if mult is None else (f"{p}gripper", mult))
        out += link(f"{p}finger_{i}_link", WRIST_MASSES[f"finger_{i}_link"],
                    [("box", (FINGER_LENGTH - 0.015, FINGER_THICKNESS, 0.03),
                      ((FINGER_LENGTH - 0.015) / 2, -sy * FINGER_THICKNESS / 2, 0), (0, 0, 0))])
    # the tool frame T: between the fingertips, l8 from the palm
    out += joint(f"{p}tool_joint", "fixed", f"{p}palm_link", f"{p}tool", xyz=(L8, 0, 0))
    out += link(f"{p}tool", 0.0, [])
    return out


def base() -> str:
    body_h = BASE_HEIGHT - BASE_BODY_BOTTOM
    out = link("base_link", BASE_MASS,
               [("box", (BASE_SIZE, BASE_SIZE, body_h), (0, 0, BASE_BODY_BOTTOM + body_h / 2), (0, 0, 0))])
    for name, sx, sy in (("fl", 1, 1), ("fr", 1, -1), ("rl", -1, 1), ("rr", -1, -1)):
        out += joint(f"wheel_{name}_steer", "revolute", "base_link", f"wheel_{name}_steer_link",
                     xyz=(sx * WHEEL_OFFSET, sy * WHEEL_OFFSET, BASE_BODY_BOTTOM), axis=(0, 0, 1),
                     limits=(-STEER_LIMIT, STEER_LIMIT, 10.0, STEER_VELOCITY))
        out += link(f"wheel_{name}_steer_link", 1.0, [("box", (0.04, 0.08, 0.02), (0, 0, 0.0), (0, 0, 0))])
        out += joint(f"wheel_{name}_drive", "continuous", f"wheel_{name}_steer_link", f"wheel_{name}_wheel_link",
                     xyz=(0, 0, WHEEL_RADIUS - BASE_BODY_BOTTOM), axis=(0, 1, 0),
                     limits=(None, None, 20.0, DRIVE_VELOCITY))
        out += link(f"wheel_{name}_wheel_link", 1.5, [("cylinder", (WHEEL_RADIUS, WHEEL_WIDTH), (0, 0, 0), CYL_Y)])
    # torso: a fixed sleeve on the base and the telescopic pillar sliding in it (2.4)
    out += joint("torso_sleeve_joint", "fixed", "base_link", "torso_sleeve_link", xyz=(0, 0, BASE_HEIGHT))
    out += link("torso_sleeve_link", 5.0, [("cylinder", (0.09, 0.40), (0, 0, 0.20), (0, 0, 0))])
    out += joint("torso_lift", "prismatic", "base_link", "torso_link", xyz=(0, 0, BASE_HEIGHT), axis=(0, 0, 1),
                 limits=(TORSO_MIN, TORSO_MAX, TORSO_EFFORT, TORSO_VELOCITY))
    # the torso frame is the top of the pillar, where the arms mount (O)
    out += link("torso_link", TORSO_MASS,
                [("cylinder", (0.07, 0.45), (0, 0, -0.225 - 0.04), (0, 0, 0)),
                 ("box", (0.10, 2 * SHOULDER_HALF_DISTANCE - 2 * LINK_RADIUS - 0.02, 0.06), (0, 0, -0.035), (0, 0, 0))])
    return out


def write_urdf(path: Path) -> None:
    body = base() + arm("left", SHOULDER_HALF_DISTANCE) + arm("right", -SHOULDER_HALF_DISTANCE)
    path.write_text('<?xml version="1.0"?>\n<!-- generated by robot/build_cocoa_urdf.py: edit that, not this -->\n'
                    f'<robot name="cocoa">\n{body}</robot>\n')


ARM_JOINTS = ("shoulder_yaw", "shoulder_pitch", "shoulder_roll", "elbow", "forearm_roll", "wrist_pitch", "wrist_yaw")


def srdf_groups() -> str:
    """The SRDF without disable_collisions (compute_disabled_collisions.py adds those)."""
    wheels = [f"wheel_{n}_{k}" for n in ("fl", "fr", "rl", "rr") for k in ("steer", "drive")]
    out = '  <group name="base">\n' + "".join(f'    <joint name="{j}"/>\n' for j in wheels) + "  </group>\n"
    out += '  <group name="torso">\n    <joint name="torso_lift"/>\n  </group>\n'
    for side in ("left", "right"):
        out += f'  <group name="{side}_arm">\n    <chain base_link="{side}_arm_mount" tip_link="{side}_tool"/>\n  </group>\n'
        out += f'  <group name="{side}_gripper">\n    <joint name="{side}_gripper"/>\n    <link name="{side}_palm_link"/>\n'
        out += f'    <link name="{side}_finger_1_link"/>\n    <link name="{side}_finger_2_link"/>\n  </group>\n'
    for side in ("left", "right"):
        out += (f'  <end_effector name="{side}_gripper" parent_link="{side}_palm_link" group="{side}_gripper" '
                f'parent_group="{side}_arm"/>\n')
    for side in ("left", "right"):
        out += f'  <group_state name="home" group="{side}_arm">\n'
        out += "".join(f'    <joint name="{side}_{j}" value="{HOME[j]:.6g}"/>\n' for j in ARM_JOINTS)
        out += "  </group_state>\n"
        tuck = [v * (1 if side == "left" else m) for v, m in zip(TUCK_LEFT, TUCK_MIRROR)]
        out += f'  <group_state name="tuck" group="{side}_arm">\n'
        out += "".join(f'    <joint name="{side}_{j}" value="{v:.6g}"/>\n' for j, v in zip(ARM_JOINTS, tuck))
        out += "  </group_state>\n"
        out += f'  <group_state name="open" group="{side}_gripper">\n    <joint name="{side}_gripper" value="{HOME["gripper"]:.6g}"/>\n  </group_state>\n'
    out += f'  <group_state name="home" group="torso">\n    <joint name="torso_lift" value="{TORSO_MIN:.6g}"/>\n  </group_state>\n'
    return out


if __name__ == "__main__":
    write_urdf(HERE / "cocoa.urdf")
    (HERE / "cocoa.srdf").write_text('<?xml version="1.0"?>\n<robot name="cocoa">\n' + srdf_groups() + "</robot>\n")
    print("wrote", HERE / "cocoa.urdf", "and", HERE / "cocoa.srdf", "(run compute_disabled_collisions.py next)")
