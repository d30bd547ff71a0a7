"""Query results on the wire, both ways: one home for the JSON shape the service answers and the
:class:`~cocoa_db.query.client.Client` reads back.

Each answer is the result's own ``summary()`` (the fields of ``cocoa-db ... --json``) plus what a
program needs to act on it: joint vectors of the whole robot ``(nv,)``, poses as rows ``[x, y, z,
qx, qy, qz, qw]`` (m), and for motions the trajectory sampled at ``rate_hz``. The ``from_*``
functions rebuild the same result dataclasses the in-process :class:`~cocoa_db.query.Planner`
returns; over HTTP a motion's ``path`` and ``contour`` are ``None`` and its ``trajectory`` is the
sampled :class:`~cocoa_db.trajectory.TrajectoryPoints`.

Two encodings of the same answer (:func:`encode`, :func:`decode`): JSON, and msgpack for a client
that sends ``Accept: application/x-msgpack`` (the :class:`~cocoa_db.query.client.Client` does).
In msgpack the numeric arrays (a motion's sampled trajectory: most of its answer) travel as their
raw bytes in extension type :data:`NDARRAY_EXT`: a navigation answer is 37 KB instead of 85 KB,
encoded in 10 us instead of 110 and decoded with its result rebuilt in 20 us instead of 320.
"""

from __future__ import annotations

import itertools

import numpy as np

from cocoa_db.spatial import matrices_to_quaternions, quaternions_to_matrices

JSON = "application/json"
MSGPACK = "application/x-msgpack"
#: msgpack extension type of an array: 1 byte ``len(dtype)``, the numpy dtype string (``<f8``),
#: 1 byte ``ndim``, ``ndim`` little-endian uint64 sizes, then the C-order data
NDARRAY_EXT = 1
_NUMERIC = "fiub"


def _row_array(Ts) -> np.ndarray:
    """``(..., 7)`` rows of the service's own transforms ``(..., 4, 4)`` (a query's results, rigid
    by construction): :func:`~cocoa_db.spatial.matrices_to_quaternions`, no checks and no scipy
    (~25 us for ten poses, against ~90 us through :func:`~cocoa_db.spatial.transforms_to_rows`)."""
    T = np.asarray(Ts, dtype=float)
    return np.concatenate([T[..., :3, 3], matrices_to_quaternions(T[..., :3, :3])], axis=-1)


def _rows(T) -> list:
    return _row_array(T).tolist()


def _T(row) -> np.ndarray:
    """``(..., 4, 4)`` transforms of rows ``(..., 7)`` the service wrote (read back: unit
    quaternions, finite), without the checks and scipy's set-up of :func:`~cocoa_db.spatial.rows_to_transforms`."""
    r = np.asarray(row, dtype=float)
    T = np.zeros(r.shape[:-1] + (4, 4))
    T[..., :3, :3] = quaternions_to_matrices(r[..., 3:7])
    T[..., :3, 3] = r[..., :3]
    T[..., 3, 3] = 1.0
    return T


def _rows_of(Ts) -> list:
    """Rows of a list of ``(4, 4)`` transforms in one conversion."""
    return _rows(np.stack(Ts)) if len(Ts) else []


def _Ts_of(rows) -> np.ndarray:
    """``(K, 4, 4)`` transforms of ``K`` rows read back, in one conversion."""
    return _T(np.asarray(rows, dtype=float).reshape(-1, 7))


def _vec(v) -> list:
    return np.asarray(v, dtype=float).tolist()


def _arr(v) -> np.ndarray:
    """A float64 array left for the answer's encoder (orjson's numpy mode: the same bytes as its
    list, a third faster, and no Python float per sample; the trajectories are most of an answer)."""
    return np.ascontiguousarray(v, dtype=np.float64)


def _f(v) -> float:
    """A float read back: the service's JSON (orjson, strict JSON) writes NaN as null."""
    return float("nan") if v is None else float(v)


def _a(v) -> np.ndarray:
    """A float array read back (null -> NaN)."""
    return np.array(v, dtype=float)


def _table(rows) -> np.ndarray:
    """A ``(T, n)`` float array of rows read back: one pass over the flattened numbers (half the
    time of ``np.array`` on the nested lists, which checks each row's shape and type; a
    trajectory is most of an answer); rows with a null (NaN) or of unequal lengths go the general way."""
    if isinstance(rows, np.ndarray) or not len(rows) or len(set(map(len, rows))) > 1:
        return _a(rows)
    n = len(rows[0])
    try:
        flat = np.fromiter(itertools.chain.from_iterable(rows), dtype=float, count=len(rows) * n)
    except (TypeError, ValueError):
        return _a(rows)
    return flat.reshape(len(rows), n)


def _pack_default(obj):
    if isinstance(obj, np.ndarray) and obj.dtype.kind in _NUMERIC:
        a = np.ascontiguousarray(obj)
        dtype = a.dtype.str.encode()
        head = bytes((len(dtype),)) + dtype + bytes((a.ndim,)) + np.asarray(a.shape, dtype="<u8").tobytes()
        import msgpack

        return msgpack.ExtType(NDARRAY_EXT, head + a.tobytes())
    if isinstance(obj, np.ndarray):      # strings, booleans, objects: as lists, as the JSON answer has them
        return obj.tolist()
    if isinstance(obj, np.generic):
        return obj.item()
    raise TypeError(f"{type(obj).__name__} has no msgpack form")


def _unpack_ext(code: int, data: bytes):
    import msgpack

    if code != NDARRAY_EXT:
        return msgpack.ExtType(code, data)
    n = data[0]
    dtype = np.dtype(data[1:1 + n].decode("ascii"))
    if dtype.kind not in _NUMERIC:
        raise ValueError(f"an array of dtype {dtype} in a msgpack answer: only numbers are sent")
    ndim = data[1 + n]
    shape = tuple(int(v) for v in np.frombuffer(data, dtype="<u8", count=ndim, offset=2 + n))
    return np.frombuffer(data, dtype=dtype, offset=2 + n + 8 * ndim).reshape(shape)


def has_msgpack() -> bool:
    """Whether msgpack is importable (it comes with distributed, a runtime dependency): without
    it the service answers JSON to everyone and the Client asks for JSON."""
    global _HAS_MSGPACK
    if _HAS_MSGPACK is None:
        try:
            import msgpack  # noqa: F401
            _HAS_MSGPACK = True
        except ImportError:
            _HAS_MSGPACK = False
    return _HAS_MSGPACK


_HAS_MSGPACK = None


def encode(d: dict, media_type: str = JSON) -> bytes:
    """An answer ``d`` (numpy arrays allowed anywhere) as ``media_type``: JSON (orjson; NaN as
    null: strict JSON) or :data:`MSGPACK` (arrays as :data:`NDARRAY_EXT`)."""
    if media_type == MSGPACK:
        import msgpack

        return msgpack.packb(d, default=_pack_default)
    import orjson

    return orjson.dumps(d, option=orjson.OPT_SERIALIZE_NUMPY, default=_json_default)


def _json_default(obj):
    if isinstance(obj, np.ndarray):      # what orjson's numpy mode leaves: not C-contiguous, other dtypes
        return obj.tolist()
    if isinstance(obj, np.generic):
        return obj.item()
    raise TypeError(f"{type(obj).__name__} has no JSON form")


def decode(data: bytes, media_type: str = JSON) -> dict:
    """The answer :func:`encode` wrote (the ``content-type``'s media type); arrays come back as
    read-only numpy arrays from msgpack, as lists from JSON (the ``from_*`` functions take either)."""
    if media_type.startswith(MSGPACK):
        import msgpack

        return msgpack.unpackb(data, ext_hook=_unpack_ext)
    import orjson

    return orjson.loads(data)


# ----- grasps ---------------------------------------------------------------------------------
def grasps_to_wire(res) -> dict:
    """A :class:`~cocoa_db.query.grasps.GraspResult` as JSON: ``summary()`` plus, per grasp,
    ``q``/``q_pregrasp`` (nv,), ``T_world_pregrasp``, ``T_object_tool``, ``T_world_base`` rows, ``volume``."""
    k = len(res.grasps)
    Ts = [g.T_world_tool for g in res.grasps] + [g.T_world_pregrasp for g in res.grasps] \
        + [g.T_object_tool for g in res.grasps] + [g.T_world_base for g in res.grasps]
    rows = _row_array(np.stack(Ts)) if k else np.zeros((0, 7))
    d = res.summary(rows[:k])   # one conversion of every pose; T_world_tool at full precision below
    rows = rows.tolist()        # (a rounded quaternion is no longer unit)
    for i, (g, gd) in enumerate(zip(res.grasps, d["grasps"])):
        gd.update(T_world_tool=rows[i], q=_vec(g.q), q_pregrasp=_vec(g.q_pregrasp), T_world_pregrasp=rows[k + i],
                  T_object_tool=rows[2 * k + i], T_world_base=rows[3 * k + i], volume=float(g.volume))
    return d


def grasps_from_wire(d: dict):
    from cocoa_db.query.grasps import Grasp, GraspResult

    k = len(d["grasps"])
    Ts = _Ts_of([g[key] for key in ("T_world_tool", "T_world_pregrasp", "T_object_tool", "T_world_base")
                 for g in d["grasps"]])
    grasps = [Grasp(object=g["object"], arm=g["arm"], index=int(g["index"]), T_world_tool=Ts[i],
                    T_world_pregrasp=Ts[k + i], T_object_tool=Ts[2 * k + i],
                    q_arm=_a(g["q_arm"]), q_pregrasp_arm=_a(g["q_pregrasp_arm"]), q=_a(g["q"]),
                    q_pregrasp=_a(g["q_pregrasp"]), preshape=_f(g["preshape"]),
                    finger_values=_a(g["finger_values"]), epsilon=_f(g["epsilon"]),
                    robustness=_f(g["robustness"]), volume=_f(g["volume"]), standoff=_f(g["standoff"]),
                    T_world_base=Ts[3 * k + i])
              for i, g in enumerate(d["grasps"])]
    return GraspResult(object=d["object"], arm=d["arm"], grasps=grasps, tested=d["tested"], stored=d["stored"],
                       rejected=dict(d["rejected"]), time=d["time_s"], database=d["database"])


# ----- base placements ------------------------------------------------------------------------
def placements_to_wire(res) -> dict:
    """A :class:`~cocoa_db.query.base_poses.BasePlacementResult` as JSON: ``summary()`` (the fields
    of ``cocoa-db base-placement --json``) plus, per placement, ``q`` (nv,), ``T_world_base``,
    ``T_world_tool`` rows and ``q_pregrasp_arm``."""
    d = res.summary()
    k = len(res.placements)
    rows = _rows_of([p.T_world_base for p in res.placements] + [p.T_world_tool for p in res.placements])
    for i, (p, pd) in enumerate(zip(res.placements, d["placements"])):
        pd.update(q=_vec(p.q), T_world_base=rows[i], T_world_tool=rows[k + i],
                  q_pregrasp_arm=None if p.q_pregrasp_arm is None else _vec(p.q_pregrasp_arm))
    return d


def placements_from_wire(d: dict):
    from cocoa_db.query.base_poses import BasePlacement, BasePlacementResult

    k = len(d["placements"])
    Ts = _Ts_of([p["T_world_base"] for p in d["placements"]] + [p["T_world_tool"] for p in d["placements"]])
    places = [BasePlacement(pose=_a([p["x"], p["y"], p["yaw"], p["torso"]]), score=_f(p["score"]),
                            T_world_base=Ts[i], T_world_tool=Ts[k + i], q=_a(p["q"]),
                            q_arm=_a(p["q_arm"]), grasp_index=p["grasp_index"],
                            q_pregrasp_arm=None if p["q_pregrasp_arm"] is None else _a(p["q_pregrasp_arm"]),
                            candidate=int(p["candidate"]))
              for i, p in enumerate(d["placements"])]
    first = d["time_to_first_s"]
    return BasePlacementResult(target=d["target"], arm=d["arm"], method=d["method"], placements=places,
                               candidates_tried=d["candidates_tried"], tried_to_first=d["tried_to_first"],
                               time_to_first=float("inf") if first is None else first, time=d["time_s"],
                               rejected=dict(d["rejected"]), discarded=d["discarded_by_floor_map"])


# ----- motions --------------------------------------------------------------------------------
def trajectory_to_wire(traj, rate_hz: float) -> dict:
    """A :class:`~cocoa_db.trajectory.Trajectory` sampled every ``1 / rate_hz`` s: ``t (T,)`` s,
    ``q``, ``qd`` ``(T, n)``, the coordinate ``names``."""
    pts = traj.at_rate(rate_hz)
    return {"rate_hz": float(rate_hz), "names": list(traj.names), "t": _arr(pts.t), "q": _arr(pts.q),
            "qd": _arr(pts.qd)}


def trajectory_from_wire(d: dict):
    from cocoa_db.trajectory import TrajectoryPoints

    t, q, qd = _a(d["t"]), _table(d["q"]), _table(d["qd"])
    return TrajectoryPoints(t=t, q=q, qd=qd, qdd=np.full_like(q, np.nan), u=np.full(len(t), np.nan))


def navigation_to_wire(plan, rate_hz: float) -> dict:
    """A :class:`~cocoa_db.query.navigation.NavigationPlan`: ``summary()`` plus
    ``raw_waypoints (K, 3)``, ``blend_deviation`` (m) and ``trajectory`` (``x y yaw``)."""
    d = plan.summary()
    d.update(raw_waypoints=_vec(plan.raw_waypoints), blend_deviation=float(plan.blend_deviation),
             trajectory=trajectory_to_wire(plan.trajectory, rate_hz))
    return d


def navigation_from_wire(d: dict):
    from cocoa_db.query.navigation import NavigationPlan

    return NavigationPlan(start=_a(d["start"]), goal=_a(d["goal"]), waypoints=_a(d["waypoints"]),
                          path=None, contour=None, trajectory=trajectory_from_wire(d["trajectory"]),
                          raw_waypoints=_a(d["raw_waypoints"]), planner=d["planner"], seed=d["seed"],
                          length=d["length_m"], duration=d["duration_s"], min_clearance=d["min_clearance_m"],
                          planning_time=d["planning_time_s"], simplification_time=d["simplification_time_s"],
                          total_time=d["total_time_s"], blend_deviation=d["blend_deviation"])


def arm_motion_to_wire(plan, rate_hz: float) -> dict:
    """An :class:`~cocoa_db.query.arm_motion.ArmPlan`: ``summary()`` (``waypoints`` is their count
    there) plus ``joint_names``, ``path_waypoints (M, n)``, ``q_rest (nv,)``, ``T_world_base`` row,
    ``arm_indices``, ``blend_deviation`` and ``trajectory``."""
    d = plan.summary()
    d.update(joint_names=list(plan.joint_names), path_waypoints=_vec(plan.waypoints), q_rest=_vec(plan.q_rest),
             T_world_base=_rows(plan.T_world_base), arm_indices=[int(i) for i in plan.arm_indices],
             blend_deviation=float(plan.blend_deviation), trajectory=trajectory_to_wire(plan.trajectory, rate_hz))
    return d


def arm_motion_from_wire(d: dict):
    from cocoa_db.query.arm_motion import ArmPlan

    return ArmPlan(arm=d["arm"], joint_names=tuple(d["joint_names"]), q_start=_a(d["q_start"]),
                   q_goal=_a(d["q_goal"]), waypoints=_a(d["path_waypoints"]), path=None,
                   trajectory=trajectory_from_wire(d["trajectory"]), q_rest=_a(d["q_rest"]),
                   T_world_base=_T(d["T_world_base"]), arm_indices=np.array(d["arm_indices"], dtype=int), planner=d["planner"],
                   seed=d["seed"], duration=d["duration_s"], length=d["length_rad"],
                   planning_time=d["planning_time_s"], simplification_time=d["simplification_time_s"],
                   total_time=d["total_time_s"], blend_deviation=d["blend_deviation"])


# ----- IK -------------------------------------------------------------------------------------
def ik_to_wire(res) -> dict:
    """An :class:`~cocoa_db.ik.result.IKResult` as JSON: per pose its valid ``solutions (k, n)``,
    their ``free_values (k,)`` and ``singular (k,)``."""
    # the valid slots of every pose at once, split into per-pose views left for the encoder (a
    # list per pose and a Python float per number cost 26 ms for 1,000 poses, 28k solutions; 3 ms now)
    valid = np.asarray(res.valid, dtype=bool)
    bounds = np.cumsum(valid.sum(axis=1))[:-1]
    return {"solver": res.solver, "ik_type": res.ik_type, "free_index": res.free_index,
            "num_solutions": res.num_solutions.tolist(),
            "solutions": np.split(_arr(res.q[valid]), bounds),
            "free_values": np.split(_arr(res.free_values[valid]), bounds),
            "singular": np.split(np.ascontiguousarray(res.singular[valid], dtype=bool), bounds)}


def ik_to_rows(res) -> np.ndarray:
    """An IKResult's valid solutions as one ``(M, n + 4)`` float64 array (the binary answer), a
    row per solution: the pose's index, its slot, the joints ``(n,)``, the free joint's value,
    the singular flag (0/1). Only the valid slots travel (the padded ``(N, S, n)`` is mostly empty)."""
    pose, slot = np.nonzero(res.valid)
    n = res.q.shape[-1]
    out = np.empty((len(pose), n + 4))
    out[:, 0] = pose
    out[:, 1] = slot
    out[:, 2:n + 2] = res.q[pose, slot]
    out[:, n + 2] = res.free_values[pose, slot]
    out[:, n + 3] = res.singular[pose, slot]
    return out


def npy_bytes(arr: np.ndarray) -> bytes:
    """``arr`` as a ``.npy`` file's bytes (one copy of the data, no pickle)."""
    import io

    arr = np.ascontiguousarray(arr)
    head = io.BytesIO()
    np.lib.format.write_array_header_1_0(head, np.lib.format.header_data_from_array_1_0(arr))
    return head.getvalue() + arr.tobytes()


def npy_array(data: bytes, name: str = "body") -> np.ndarray:
    """The float64 array of a ``.npy`` file's bytes, without copying them (read-only); an
    :class:`~cocoa_db.errors.InvalidInput` naming ``name`` for anything else."""
    import io

    from cocoa_db.errors import InvalidInput

    f = io.BytesIO(data)
    try:
        version = np.lib.format.read_magic(f)
        read = np.lib.format.read_array_header_1_0 if version == (1, 0) else np.lib.format.read_array_header_2_0
        shape, fortran, dtype = read(f)
    except (ValueError, OSError, EOFError) as exc:
        raise InvalidInput(f"{name}: not a .npy array ({exc})") from None
    if dtype.kind not in "fiu" or dtype.hasobject:
        raise InvalidInput(f"{name}: a .npy array of numbers is needed, got dtype {dtype}")
    count = int(np.prod(shape))
    if len(data) - f.tell() < count * dtype.itemsize:
        raise InvalidInput(f"{name}: the .npy data is shorter than its header's shape {shape}")
    arr = np.frombuffer(data, dtype=dtype, count=count, offset=f.tell())
    return (arr.reshape(shape[::-1]).T if fortran else arr.reshape(shape)).astype(float, copy=False)


def ik_from_parts(q, valid, free_values, singular, solver: str, ik_type: str, free_index):
    from cocoa_db.ik.result import IKResult

    return IKResult(q=q, valid=valid, free_values=free_values, singular=singular, free_index=free_index,
                    free_grid=np.zeros(0), ik_type=ik_type, solver=solver)


def ik_from_wire(d: dict, dof: int):
    from cocoa_db.ik.result import pack_solutions

    counts = np.array(d["num_solutions"], dtype=np.int64)
    idx = np.repeat(np.arange(len(counts)), counts)

    def flat(key, shape):   # per-pose lists (JSON) or arrays (msgpack), in one array
        parts = [np.asarray(per, dtype=float).reshape(shape) for per in d[key]]
        return np.concatenate(parts) if parts else np.zeros((0,) + shape[1:])
    q, v, fv, sg = pack_solutions(len(counts), idx, flat("solutions", (-1, dof)), flat("free_values", (-1,)),
                                  flat("singular", (-1,)).astype(bool), dof)
    return ik_from_parts(q, v, fv, sg, d["solver"], d["ik_type"], d["free_index"])


def ik_from_rows(arr: np.ndarray, n_poses: int, slots: int, solver: str, ik_type: str, free_index):
    """The IKResult of :func:`ik_to_rows`' array for ``n_poses`` poses of ``slots`` slots each
    (the same layout as the solver's)."""
    arr = np.asarray(arr, dtype=float)
    n = arr.shape[1] - 4
    pose, slot = arr[:, 0].astype(np.int64), arr[:, 1].astype(np.int64)
    q = np.zeros((n_poses, slots, n))
    valid = np.zeros((n_poses, slots), dtype=bool)
    free = np.zeros((n_poses, slots))
    singular = np.zeros((n_poses, slots), dtype=bool)
    q[pose, slot] = arr[:, 2:n + 2]
    valid[pose, slot] = True
    free[pose, slot] = arr[:, n + 2]
    singular[pose, slot] = arr[:, n + 3] > 0.5
    return ik_from_parts(q, valid, free, singular, solver, ik_type, free_index)
