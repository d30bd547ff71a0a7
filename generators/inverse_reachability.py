"""Inverse reachability database ``inverse_reachability.<manip>.h5`` (thesis §4.4, OpenRAVE's
``inversereachability``, written through :mod:`cocoa_db.stores.inverse_reachability`): from which base poses on the floor (x, y, yaw) and torso heights a
tool pose is reachable.

From the reachability database (tool poses ``T_mount_tool`` with IK solution counts), each
reachable pose is put in the robot's root frame (``base_link``, on the floor) at the lowest
torso position: ``T_base_tool = T_base_mount(torso_min) @ T_mount_tool``. The torso moves the
mount along a fixed direction ``d`` (read from the model at two torso values), so at torso
``t`` the tool is at ``p0 + (t - torso_min) d``: a target at height ``z`` is served by the
torso ``t = torso_min + (z - z0) / d_z`` within the torso's limits, exactly.

Equivalence classes (OpenRAVE's, modulo rotation about the vertical): the tool height ``z0``
(at the lowest torso) in bins of ``height_step`` (0.05 m) times the *tilt* — the world's up
direction in the tool frame, ``R_base_tool^T e_z``, which a yaw of the base does not change —
in bins of about ``tilt_step`` (0.15 rad) on the sphere (rings of constant polar angle, each
cut into equal arcs). Each class stores, per member, the base offset ``(x, y, yaw)`` of the
robot relative to a tool at the origin whose rotation is the class's reference rotation
``R_c`` (the rotation of its best member) turned about z to the member's, the member's
``z0`` (which gives the torso for a target height), its weight and its rotation index.

Weight: the member's IK solution count averaged over its 3 x 3 x 3 voxel neighbourhood and
its neighbouring grid rotations (so poses deep inside the workspace, robust to the offset
between a target and the nearest grid rotation, come first).

Datasets: ``members`` (Nm, 5) ``[x y yaw z0 weight]`` sorted by class then weight (best
first); ``member_rotation`` (Nm,) index into ``rotations``; ``class_offsets`` (C + 1,) member
ranges; ``class_height_bin`` (C,), ``class_tilt_bin`` (C,), ``class_height`` (C,) bin centre m,
``class_tilt`` (C, 3) mean tilt, ``class_rotation`` (C,) reference rotation index;
``rotations`` (R, 4) tool rotations in the root frame ``[qx qy qz qw]``; ``rotation_tilt_bin``
(R,) the tilt bin of each; ``tilt_ring_offsets`` (rings + 1,) first bin of each ring.
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from cocoa_db import jobs, stores
from cocoa_db.errors import InvalidInput, StaleDatabase
from cocoa_db.generators.inputs import build_robot, store_file
from cocoa_db.generators.report import BuildReport
from cocoa_db.reach_geometry import TorsoModel, torso_model, yaw_to_align
from cocoa_db.stores.inverse_reachability import MEMBER_COLUMNS, MEMBER_UNITS
from cocoa_db.validate import check_int

GENERATOR_VERSION = "1"


@dataclass(frozen=True)
class InverseReachabilityConfig:
    """What an inverse reachability database is a function of (with the reachability store)."""

    manipulator: str = "left_arm"   #: arm, default "left_arm"
    height_step: float = 0.05       #: m, class height bin (OpenRAVE's heightthresh); default 0.05
    tilt_step: float = 0.15         #: rad, class tilt bin (OpenRAVE's quatthresh); default 0.15
    torso_joint: str = "torso_lift"  #: prismatic joint moving the arm's mount ("" for none); default "torso_lift"
    rotations_per_chunk: int = 8    #: grid rotations per work chunk; default 8
    smooth_voxels: int = 1          #: voxel radius of the weight's neighbourhood (0: none); default 1
    smooth_rotation_factor: float = 1.2  #: neighbouring rotations: within this x the grid's mean neighbour angle; default 1.2

    def __post_init__(self):
        if not isinstance(self.manipulator, str) or not self.manipulator:
            raise InvalidInput(f"manipulator must be a non-empty str, got {self.manipulator!r}")
        for name, lo, hi in (("height_step", 0.005, 1.0), ("tilt_step", 0.01, 1.0), ("smooth_rotation_factor", 0.0, 3.0)):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not lo <= v <= hi:
                raise InvalidInput(f"{name} must be a number in [{lo}, {hi}], got {v!r}")
            object.__setattr__(self, name, float(v))
        if not isinstance(self.torso_joint, str):
            raise InvalidInput(f"torso_joint must be a joint name or '', got {self.torso_joint!r}")
        check_int("rotations_per_chunk", self.rotations_per_chunk, low=1)
        check_int("smooth_voxels", self.smooth_voxels, low=0)


def tilt_rings(step: float) -> tuple[np.ndarray, np.ndarray]:
    """Ring layout of the tilt bins: ``(n_phi (rings,), offsets (rings + 1,))``."""
    n_theta = int(np.ceil(np.pi / step))
    centres = (np.arange(n_theta) + 0.5) * np.pi / n_theta
    n_phi = np.maximum(1, np.ceil(2 * np.pi * np.sin(centres) / step)).astype(np.int64)
    return n_phi, np.concatenate([[0], np.cumsum(n_phi)])


def tilt_bins(v: np.ndarray, step: float) -> np.ndarray:
    """Bin ``(N,)`` of unit tilt vectors ``v (N, 3)``: rings of polar angle, equal arcs in azimuth."""
    n_phi, offsets = tilt_rings(step)
    n_theta = len(n_phi)
    theta = np.arccos(np.clip(v[:, 2], -1.0, 1.0))
    ring = np.minimum((theta / (np.pi / n_theta)).astype(np.int64), n_theta - 1)
    phi = np.mod(np.arctan2(v[:, 1], v[:, 0]), 2 * np.pi)
    j = np.minimum((phi / (2 * np.pi) * n_phi[ring]).astype(np.int64), n_phi[ring] - 1)
    return offsets[ring] + j


def tilts(Rs: np.ndarray) -> np.ndarray:
    """World up in the tool frame, ``R^T e_z`` ``(..., 3)``: invariant under yaw of the base."""
    return np.swapaxes(Rs, -1, -2)[..., :, 2]


def rotation_neighbours(quats: np.ndarray, factor: float) -> list:
    """For each grid rotation the indices of the rotations within ``factor`` x the mean
    nearest-neighbour angle (itself included)."""
    dots = np.abs(quats @ quats.T)
    ang = 2 * np.arccos(np.clip(dots, 0.0, 1.0))
    np.fill_diagonal(ang, np.inf)
    nn = ang.min(axis=1).mean()
    np.fill_diagonal(ang, 0.0)
    return [np.flatnonzero(row <= factor * nn + 1e-12) for row in ang]


# ----------------------------------------------------------------------------------------
# plan / work / merge
# ----------------------------------------------------------------------------------------
def path(db_dir, manipulator: str) -> Path:
    """Where :func:`build` writes the inverse reachability of ``manipulator`` in a directory
    (:func:`cocoa_db.stores.inverse_reachability.path`)."""
    return stores.inverse_reachability.path(db_dir, manipulator)


_CACHE: dict = {}


def _reach_data(reach_path: str, sha: str) -> stores.reachability.ReachabilityTable:
    """The reachability voxel counts a worker needs (read once per process)."""
    key = (reach_path, sha)
    if key not in _CACHE:
        table = stores.reachability.open(reach_path, verify=False, poses=False)
        _CACHE.clear()
        _CACHE[key] = table
    return _CACHE[key]


def work(chunk: jobs.Chunk) -> dict:
    """Members of the chunk's grid rotations: pose at the lowest torso, tilt bin, weight."""
    from scipy.ndimage import uniform_filter
    from scipy.spatial.transform import Rotation

    pl = chunk.payload
    data = _reach_data(pl["reach_path"], pl["reach_sha"])
    vox, counts = data.voxel_index, data.voxel_counts
    K = int(data.shape[0])
    origin, delta = data.origin, data.delta
    R_m, p0 = np.array(pl["R_base_mount"]), np.array(pl["p_base_mount"])
    Rs_mount = Rotation.from_quat(data.rotations).as_matrix()
    ijk = np.stack(np.unravel_index(vox, (K, K, K)), axis=1)
    P_mount = origin + delta * ijk                          # (V, 3)
    P_base = P_mount @ R_m.T + p0                           # at the lowest torso
    rad = pl["smooth_voxels"]
    out = {k: [] for k in ("rot", "row", "x", "y", "z0", "weight", "tilt_bin")}
    for k_rot, r in enumerate(pl["rotations"]):
        jobs.report_progress(k_rot)         # rotations done: the progress line moves within a chunk
        col = counts[:, r]
        hit = np.flatnonzero(col)
        if not len(hit):
            continue
        nb = pl["neighbours"][r]
        w = counts[:, nb].astype(np.float64).mean(axis=1)   # over neighbouring rotations
        if rad > 0:
            g = np.zeros(K ** 3)
            g[vox] = w
            g = uniform_filter(g.reshape(K, K, K), size=2 * rad + 1, mode="constant", cval=0.0).ravel()
            w = g[vox]
        R_bt = R_m @ Rs_mount[r]
        tb = tilt_bins(tilts(R_bt)[None], pl["tilt_step"])[0]
        out["rot"].append(np.full(len(hit), r, dtype=np.int32))
        out["row"].append(hit.astype(np.int64))
        out["x"].append(P_base[hit, 0])
        out["y"].append(P_base[hit, 1])
        out["z0"].append(P_base[hit, 2])
        out["weight"].append(w[hit])
        out["tilt_bin"].append(np.full(len(hit), tb, dtype=np.int64))
    return {k: (np.concatenate(v) if v else np.zeros(0, dtype=np.int32 if k == "rot" else
                                                    np.int64 if k in ("row", "tilt_bin") else np.float64))
            for k, v in out.items()}


def _open_reachability(robot, arm, config: InverseReachabilityConfig, reachability) -> tuple[Path, object]:
    """The reachability store the build reads, checked against the arm's kinematics and (when it
    counted with self-collision tables) against the robot's collision geometry."""
    reach_path = Path(reachability)
    if reach_path.is_dir():
        reach_path = stores.reachability.path(reach_path, config.manipulator)
    table = stores.reachability.open(reach_path, arm=arm, poses=False)
    sc = table.attrs.get("self_collision")
    if sc is not None:   # its counts depend on the collision geometry, which the kinematics hash leaves out
        from cocoa_db.self_collision import arm_self_collision

        now = arm_self_collision(robot, arm, sc["step_rad"]).digest()
        if now != sc["digest"]:
            cmd = stores.reachability.rebuild_command(config.manipulator, reach_path.parent)
            raise StaleDatabase(f"{reach_path} counted IK solutions with self-collision tables {sc['digest']} that "
                                f"this robot's collision geometry no longer gives ({now}); rebuild it: {cmd}")
    return reach_path, table


def plan(config: InverseReachabilityConfig, torso: TorsoModel, reach_path: Path, reach) -> list:
    """Chunks of ``rotations_per_chunk`` consecutive grid rotations of the reachability ``reach``."""
    neighbours = rotation_neighbours(reach.rotations, config.smooth_rotation_factor)
    common = {"reach_path": str(reach_path.resolve()), "reach_sha": reach.checksum, "R_base_mount": torso.R.tolist(),
              "p_base_mount": torso.p0.tolist(), "smooth_voxels": config.smooth_voxels,
              "tilt_step": config.tilt_step, "neighbours": [n.tolist() for n in neighbours]}
    R, step = len(reach.rotations), config.rotations_per_chunk
    return [jobs.Chunk(id=i, seed=i, payload=dict(common, rotations=list(range(s0, min(R, s0 + step)))),
                       weight=min(R, s0 + step) - s0)
            for i, s0 in enumerate(range(0, R, step))]


_SCRATCH = ("rot", "row", "x", "y", "z0", "weight", "tilt_bin")


def merge(w: stores.StoreWriter, chunk: jobs.Chunk, arrays: dict) -> None:
    """Append one chunk's members to the scratch datasets (in the driver); :func:`build` sorts
    them into classes at the end."""
    for k in _SCRATCH:
        w.append(f"scratch/{k}", arrays[k])
    w.mark_done(chunk.id)


def _read_scratch(w: stores.StoreWriter) -> dict:
    """Every chunk's members, read back and left out of the committed store."""
    names = set(w.names())
    a = {k: (w.read(f"scratch/{k}") if f"scratch/{k}" in names else np.zeros(0))
         for k in ("rot", "x", "y", "z0", "weight", "tilt_bin")}
    for k in _SCRATCH:
        if f"scratch/{k}" in names:
            w.delete(f"scratch/{k}")
    return a


def _write_classes(w: stores.StoreWriter, config: InverseReachabilityConfig, a: dict, R_all: np.ndarray) -> tuple:
    """Sort the members into classes (height bin x tilt bin), best first, and write the class
    and member datasets. Returns ``(members, classes)`` counts."""
    rot = a["rot"].astype(np.int64)
    hb = np.floor(a["z0"] / config.height_step).astype(np.int64)
    n_tilt = int(tilt_rings(config.tilt_step)[1][-1])
    key = hb * n_tilt + a["tilt_bin"].astype(np.int64)
    # sort by class, then best weight first; ties by rotation and position (deterministic)
    order = np.lexsort((a["y"], a["x"], rot, -a["weight"], key))
    key, rot = key[order], rot[order]
    x, y, z0, wt = a["x"][order], a["y"][order], a["z0"][order], a["weight"][order]
    starts = np.flatnonzero(np.r_[True, key[1:] != key[:-1]]) if len(key) else np.zeros(0, dtype=np.int64)
    offsets = np.r_[starts, len(key)].astype(np.int64)
    cls_key = key[starts]
    cls_rot = rot[starts]                                  # the best member's rotation
    cls_of = np.repeat(np.arange(len(starts)), np.diff(offsets))
    # per member: yaw that turns its rotation onto the class reference, and the base offset
    delta = yaw_to_align(R_all[rot], R_all[cls_rot[cls_of]]) if len(rot) else np.zeros(0)
    c, s_ = np.cos(delta), np.sin(delta)
    members = np.stack([-(c * x - s_ * y), -(s_ * x + c * y), delta, z0, wt], axis=1)
    tv = tilts(R_all[rot]) if len(rot) else np.zeros((0, 3))
    sums = np.add.reduceat(tv, starts, axis=0) if len(rot) else np.zeros((0, 3))
    cls_tilt = sums / np.maximum(np.linalg.norm(sums, axis=1, keepdims=True), 1e-12)
    w.write("members", members, units=MEMBER_UNITS, columns=MEMBER_COLUMNS)
    w.write("member_rotation", rot.astype(np.int32), units="1")
    w.write("class_offsets", offsets, units="1")
    w.write("class_height_bin", cls_key // n_tilt, units="1")
    w.write("class_tilt_bin", cls_key % n_tilt, units="1")
    w.write("class_height", (cls_key // n_tilt + 0.5) * config.height_step, units="m")
    w.write("class_tilt", cls_tilt, units="1", columns=["x", "y", "z"])
    w.write("class_rotation", cls_rot.astype(np.int32), units="1")
    return int(len(rot)), int(len(starts))


def _write_rotations(w: stores.StoreWriter, config: InverseReachabilityConfig, R_all: np.ndarray) -> None:
    """The tool rotations in the root frame and their tilt bins."""
    from scipy.spatial.transform import Rotation

    R = len(R_all)
    w.write("rotations", Rotation.from_matrix(R_all).as_quat(canonical=True) if R else np.zeros((0, 4)),
            units="1", columns=["qx", "qy", "qz", "qw"])
    w.write("tilt_ring_offsets", tilt_rings(config.tilt_step)[1], units="1")
    w.write("rotation_tilt_bin", tilt_bins(tilts(R_all), config.tilt_step) if R else np.zeros(0, dtype=np.int64),
            units="1")


def build(config: InverseReachabilityConfig, out, *, reachability, robot=None, urdf=None, srdf=None,
          executor: str = "processes", workers: int | None = None, scheduler=None, resume: bool = False,
          progress: bool = True) -> BuildReport:
    """Build ``out`` (a ``.h5`` path or a directory) from the reachability store ``reachability``
    (a path, or the directory holding ``reachability.<manip>.h5``).

    The reachability store must be for the same arm kinematics (else :class:`StaleDatabase`)
    and readable by the workers (for Dask: on a shared file system). The report's counts:
    ``members`` ((pose, class) members stored) and ``classes`` (non-empty classes).
    """
    from scipy.spatial.transform import Rotation

    t0 = time.perf_counter()
    robot, _, _ = build_robot(config.manipulator, robot, urdf, srdf)
    arm = robot.manipulator(config.manipulator)
    torso = torso_model(robot, arm, config.torso_joint)
    reach_path, reach = _open_reachability(robot, arm, config, reachability)
    store_path = store_file(out, lambda d: path(d, config.manipulator))
    R_all = torso.R @ Rotation.from_quat(reach.rotations).as_matrix()     # tool rotations in the root frame
    chunks = plan(config, torso, reach_path, reach)
    cfg = asdict(config)
    cfg["reachability_checksum"] = reach.checksum       # the database is a function of that store
    fmt = stores.inverse_reachability
    w = stores.create(store_path, format=fmt.FORMAT, format_version=fmt.FORMAT_VERSION,
                      robot_hash=fmt.mount_hash(arm, torso), manipulator=config.manipulator, config=cfg,
                      generator_version=GENERATOR_VERSION,
                      rebuild_command=fmt.rebuild_command(config.manipulator, store_path.parent), resume=resume)
    with w:
        rep = jobs.run(chunks, work, lambda c, a: merge(w, c, a), executor=executor, workers=workers,
                       scheduler=scheduler, skip=w.done_chunks(), label=f"inverse reachability {config.manipulator}",
                       unit="rotations", progress=progress, out=store_path.parent,
                       preload=["scipy.ndimage", "scipy.spatial.transform", "cocoa_db.stores"])
        n_members, n_classes = _write_classes(w, config, _read_scratch(w), R_all)
        _write_rotations(w, config, R_all)
        w.set_attr("torso", torso.summary())
        w.set_attr("frame", "robot root frame (RobotModel.frame_poses; CoCoA: base_link, on the floor)")
        w.set_attr("reachability", {"path": str(reach_path), "checksum": reach.checksum, "config": reach.config})
        w.set_attr("counts", {"members": n_members, "classes": n_classes})
        final = w.commit()
    return BuildReport(final, time.perf_counter() - t0, {"members": n_members, "classes": n_classes}, rep)


__all__ = ["GENERATOR_VERSION", "InverseReachabilityConfig", "TorsoModel", "torso_model", "tilt_bins", "tilt_rings",
           "tilts", "yaw_to_align", "rotation_neighbours", "path", "plan", "work", "merge", "build"]
