"""The arm roadmap database ``roadmap.<manip>.h5`` (issue 20, item 4), written through
:mod:`cocoa_db.stores.roadmap`.

A probabilistic roadmap of one arm against the robot's own body only (no scene), so one build
serves every scene: the query (:mod:`cocoa_db.query.arm_motion`) searches it and checks the
nodes and edges of the candidate path against the scene lazily.

Nodes: the arm's named postures (the SRDF's ``tuck``, ``home``), then ``samples`` seeded
configurations, ``near_fraction`` of them drawn around the postures (a normal of
``near_sigma`` rad per joint, so the narrow passage out of the tuck is sampled densely) and the
rest uniform in the joint box; a sample is kept when the robot, standing in
:func:`cocoa_db.stores.roadmap.rest_configuration`, does not touch itself. Edges: each node's
``neighbours`` nearest nodes (Euclidean in joint space; ``posture_neighbours`` for the
postures), kept when the straight motion is free of the robot's body at every
``edge_resolution`` rad (default 0.05).

Both phases run on the job engine (node chunks, then edge chunks, each seeded by its id), so
the same config writes the same store with any number of workers, and a build resumes.
"""

from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from cocoa_db import jobs, stores
from cocoa_db.stores import roadmap as roadmap_store
from cocoa_db.errors import InvalidInput
from cocoa_db.generators.inputs import build_robot, store_file
from cocoa_db.generators.report import BuildReport
from cocoa_db.validate import check_int, check_number, check_positive

GENERATOR_VERSION = "1"
_NODE_CHUNK_ID0 = 0
_EDGE_CHUNK_ID0 = 1_000_000     # edge chunks after every node chunk, in one store's chunk ids


@dataclass(frozen=True)
class RoadmapConfig:
    """What a roadmap database is a function of (with the robot's kinematics and geometry)."""

    manipulator: str = "left_arm"       #: arm (SRDF group); default "left_arm"
    samples: int = 4000                 #: configurations drawn (before the self-collision test); default 4000
    near_fraction: float = 0.25         #: share of the samples drawn around the named postures, 1; default 0.25
    near_sigma: float = 0.5             #: rad, per-joint standard deviation of those; default 0.5
    neighbours: int = 10                #: nearest nodes each node is joined to; default 10
    posture_neighbours: int = 40        #: nearest nodes each named posture is joined to; default 40
    #: rad, spacing of the self-collision checks along an edge; default 0.05 (the query checks
    #: every edge it uses again, against the robot and the scene, at its own resolution)
    edge_resolution: float = 0.05
    samples_per_chunk: int = 500        #: samples per node chunk; default 500
    edges_per_chunk: int = 2000         #: candidate edges per edge chunk; default 2000
    seed: int = 0                       #: base seed of the chunks; default 0

    def __post_init__(self):
        if not isinstance(self.manipulator, str) or not self.manipulator:
            raise InvalidInput(f"manipulator must be a non-empty str, got {self.manipulator!r}")
        check_int("RoadmapConfig.samples", self.samples, low=1)
        if not 0.0 <= check_number("RoadmapConfig.near_fraction", self.near_fraction, nonnegative=True) <= 1.0:
            raise InvalidInput(f"RoadmapConfig.near_fraction must lie in [0, 1], got {self.near_fraction}")
        check_positive("RoadmapConfig.near_sigma", self.near_sigma)
        check_int("RoadmapConfig.neighbours", self.neighbours, low=1)
        check_int("RoadmapConfig.posture_neighbours", self.posture_neighbours, low=1)
        check_positive("RoadmapConfig.edge_resolution", self.edge_resolution)
        if self.edge_resolution > 0.2:
            raise InvalidInput(f"RoadmapConfig.edge_resolution must be <= 0.2 rad, got {self.edge_resolution}")
        check_int("RoadmapConfig.samples_per_chunk", self.samples_per_chunk, low=1)
        check_int("RoadmapConfig.edges_per_chunk", self.edges_per_chunk, low=1)
        check_int("RoadmapConfig.seed", self.seed, low=0)
        for name in ("near_fraction", "near_sigma", "edge_resolution"):
            object.__setattr__(self, name, float(getattr(self, name)))


def path(db_dir, manipulator: str) -> Path:
    """Where :func:`build` writes the roadmap of ``manipulator`` (:func:`cocoa_db.stores.roadmap.path`)."""
    return roadmap_store.path(db_dir, manipulator)


# ----------------------------------------------------------------------------------------
# plan / work / merge
# ----------------------------------------------------------------------------------------
def _common(robot, config: RoadmapConfig, urdf, srdf) -> dict:
    extra = {k: v for k, v in robot.load_args.items() if k not in ("urdf", "srdf")} if hasattr(robot, "load_args") else {}
    return {"urdf": None if urdf is None else str(urdf), "srdf": None if srdf is None else str(srdf),
            "robot_options": extra, "manipulator": config.manipulator}


def plan_nodes(robot, config: RoadmapConfig, *, urdf=None, srdf=None) -> list:
    """The node chunks: ``samples_per_chunk`` draws each, seeded by ``seed + chunk id``."""
    common = _common(robot, config, urdf, srdf)
    near = np.array(list(roadmap_store.postures(robot, config.manipulator).values())).reshape(-1, robot.manipulator(config.manipulator).dof)
    chunks = []
    for k, start in enumerate(range(0, config.samples, config.samples_per_chunk)):
        count = min(config.samples_per_chunk, config.samples - start)
        chunks.append(jobs.Chunk(id=_NODE_CHUNK_ID0 + k, seed=config.seed + k, weight=count, payload=dict(
            common, phase="nodes", count=count, near=near.tolist(), near_fraction=config.near_fraction,
            near_sigma=config.near_sigma)))
    return chunks


def candidate_edges(nodes: np.ndarray, n_postures: int, config: RoadmapConfig) -> np.ndarray:
    """``(E, 2)`` int32 node pairs ``i < j``, sorted: each node with its ``neighbours`` nearest,
    each posture with its ``posture_neighbours`` nearest."""
    from scipy.spatial import cKDTree

    N = len(nodes)
    if N < 2:
        return np.zeros((0, 2), dtype=np.int32)
    tree = cKDTree(nodes)
    _, idx = tree.query(nodes, k=min(N, config.neighbours + 1))
    pairs = [np.stack([np.repeat(np.arange(N), idx.shape[1]), idx.ravel()], axis=1)]
    if n_postures:
        _, pidx = tree.query(nodes[:n_postures], k=min(N, config.posture_neighbours + 1))
        pidx = np.atleast_2d(pidx)
        pairs.append(np.stack([np.repeat(np.arange(n_postures), pidx.shape[1]), pidx.ravel()], axis=1))
    P = np.concatenate(pairs)
    P = P[P[:, 0] != P[:, 1]]
    P = np.sort(P, axis=1)
    return np.unique(P, axis=0).astype(np.int32)


def plan_edges(nodes: np.ndarray, pairs: np.ndarray, common: dict, config: RoadmapConfig) -> list:
    """The edge chunks: ``edges_per_chunk`` candidate pairs each, with the nodes they join."""
    chunks = []
    for k, start in enumerate(range(0, len(pairs), config.edges_per_chunk)):
        sel = pairs[start:start + config.edges_per_chunk]
        used = np.unique(sel)
        chunks.append(jobs.Chunk(id=_EDGE_CHUNK_ID0 + k, seed=config.seed + k, weight=len(sel), payload=dict(
            common, phase="edges", pairs=sel, ends=nodes[used], used=used, resolution=config.edge_resolution)))
    return chunks


_CONTEXT: dict = {}


class _SelfCheck:
    """The robot's own collision pairs behind a dynamic AABB tree (the same verdicts as
    :meth:`cocoa_db.collision.CollisionChecker.self_collision`, ~1.5x faster one at a time),
    the rest of the robot at :func:`cocoa_db.stores.roadmap.rest_configuration`."""

    def __init__(self, robot, name: str):
        import pinocchio as pin

        from cocoa_db.collision import make_geometry_data

        self.robot, self.arm = robot, robot.manipulator(name)
        self.q_rest = roadmap_store.rest_configuration(robot, name)
        self._pin, self._model = pin, robot.model
        self._data = robot.model.createData()
        self._gm = robot.collision_model.copy()
        self._gd = make_geometry_data(self._gm)
        self._bp = pin.BroadPhaseManager_DynamicAABBTreeCollisionManager(self._model, self._gm, self._gd)
        self._idx = list(self.arm.indices)

    def free(self, q_arm: np.ndarray) -> np.ndarray:
        """``(K,)`` bool: arm configurations ``q_arm (K, n)`` leave the robot clear of itself."""
        full = np.repeat(self.q_rest[None], len(q_arm), axis=0)
        full[:, self._idx] = q_arm
        P = self.robot.to_pinocchio(full)
        return np.array([not self._pin.computeCollisions(self._model, self._data, self._bp, P[i], True)
                         for i in range(len(P))], dtype=bool)


def _context(payload: dict) -> _SelfCheck:
    """The worker's :class:`_SelfCheck` of the payload's robot and arm, made once."""
    key = (payload["urdf"], payload["srdf"], payload["manipulator"], repr(payload.get("robot_options")))
    if key not in _CONTEXT:
        from cocoa_db.robot import load_robot

        robot = load_robot(payload["urdf"], payload["srdf"], **payload.get("robot_options", {}))
        _CONTEXT.clear()
        _CONTEXT[key] = _SelfCheck(robot, payload["manipulator"])
    return _CONTEXT[key]


def _edge_free(check: _SelfCheck, qa: np.ndarray, qb: np.ndarray, resolution: float) -> bool:
    """The straight motion ``qa -> qb`` is self-collision free at every ``resolution`` rad
    (every 8th point first, so a blocked edge fails after few checks)."""
    n = max(1, int(math.ceil(np.linalg.norm(qb - qa) / resolution)))
    t = np.arange(1, n) / n
    if len(t) == 0:
        return True
    order = np.concatenate([np.arange(len(t))[k::8] for k in (3, 7, 1, 5, 0, 2, 4, 6)])
    pts = qa + (qb - qa) * t[order, None]
    for s in range(0, len(pts), 8):
        if not check.free(pts[s:s + 8]).all():
            return False
    return True


def work(chunk: jobs.Chunk) -> dict:
    """One chunk: the self-collision-free samples (``phase="nodes"``) or the free candidate
    edges (``phase="edges"``)."""
    p = chunk.payload
    check = _context(p)
    arm = check.arm
    if p["phase"] == "nodes":
        rng = np.random.default_rng(chunk.seed)
        n_near = int(round(p["count"] * p["near_fraction"])) if len(p["near"]) else 0
        near = np.asarray(p["near"], dtype=float).reshape(-1, arm.dof)
        centres = near[rng.integers(0, len(near), n_near)] if n_near else np.zeros((0, arm.dof))
        q = np.concatenate([centres + rng.normal(0.0, p["near_sigma"], centres.shape),
                            rng.uniform(arm.lower, arm.upper, (p["count"] - n_near, arm.dof))])
        q = np.clip(q, arm.lower, arm.upper)
        ok = check.free(q)
        jobs.report_progress(len(q))
        return {"samples": q[ok]}
    pos = {int(u): k for k, u in enumerate(p["used"])}
    ends = np.asarray(p["ends"], dtype=float)
    keep = np.zeros(len(p["pairs"]), dtype=bool)
    for e, (i, j) in enumerate(p["pairs"]):
        keep[e] = _edge_free(check, ends[pos[int(i)]], ends[pos[int(j)]], p["resolution"])
        if e % 200 == 199:
            jobs.report_progress(200)
    return {"edges": np.asarray(p["pairs"], dtype=np.int32)[keep]}


def merge(w: stores.StoreWriter, chunk: jobs.Chunk, arrays: dict, nodes: np.ndarray | None = None) -> None:
    """Append one chunk's samples or edges (with their lengths, from ``nodes``) to the store."""
    if "samples" in arrays:
        w.append("samples", arrays["samples"], units="rad")
    else:
        E = arrays["edges"].reshape(-1, 2)
        w.append("edges", E, units="1", columns=["i", "j"])
        w.append("edge_length", np.linalg.norm(nodes[E[:, 1]] - nodes[E[:, 0]], axis=1) if len(E) else np.zeros(0),
                 units="rad")
    w.mark_done(chunk.id)


# ----------------------------------------------------------------------------------------
# build
# ----------------------------------------------------------------------------------------
def _posture_nodes(robot, config: RoadmapConfig) -> tuple[list, np.ndarray]:
    """The named postures that leave the robot clear of itself: names and ``(P, n)`` rad."""
    named = roadmap_store.postures(robot, config.manipulator)
    if not named:
        return [], np.zeros((0, robot.manipulator(config.manipulator).dof))
    Q = np.array(list(named.values()))
    ok = _SelfCheck(robot, config.manipulator).free(Q)
    return [n for n, k in zip(named, ok) if k], Q[ok]


def build(config: RoadmapConfig, out, *, robot=None, urdf=None, srdf=None, executor: str = "processes",
          workers: int | None = None, scheduler=None, resume: bool = False, progress: bool = True) -> BuildReport:
    """Build ``out`` (a ``.h5`` path, or a directory for ``roadmap.<manip>.h5``). The report's
    counts: ``samples`` (drawn), ``nodes`` (kept, postures included), ``candidate_edges``,
    ``edges``, ``largest_component`` (nodes)."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    t0 = time.perf_counter()
    robot, urdf, srdf = build_robot(config.manipulator, robot, urdf, srdf)
    store_path = store_file(out, lambda d: path(d, config.manipulator))
    names, P = _posture_nodes(robot, config)
    run = dict(executor=executor, workers=workers, scheduler=scheduler, progress=progress, preload=["cocoa_db.robot"])
    w = stores.create(store_path, format=roadmap_store.FORMAT, format_version=roadmap_store.FORMAT_VERSION,
                      robot_hash=roadmap_store.roadmap_hash(robot, config.manipulator), manipulator=config.manipulator,
                      config=asdict(config), generator_version=GENERATOR_VERSION,
                      rebuild_command=roadmap_store.rebuild_command(config.manipulator, store_path.parent), resume=resume)
    with w:
        done = w.done_chunks()
        label = f"roadmap {config.manipulator}"
        rep = jobs.run(plan_nodes(robot, config, urdf=urdf, srdf=srdf), work, lambda c, a: merge(w, c, a),
                       skip=done, label=f"{label} nodes", unit="samples", **run)
        samples = w.read("samples") if "samples" in w.names() else np.zeros((0, P.shape[1]))
        nodes = np.concatenate([P, samples]).astype(float)
        pairs = candidate_edges(nodes, len(P), config)
        edge_chunks = plan_edges(nodes, pairs, _common(robot, config, urdf, srdf), config)
        rep_e = jobs.run(edge_chunks, work, lambda c, a: merge(w, c, a, nodes), skip=done, label=f"{label} edges",
                         unit="edges", **run)
        E = w.read("edges").reshape(-1, 2) if "edges" in w.names() else np.zeros((0, 2), dtype=np.int32)
        if "edges" not in w.names():
            w.write("edges", E.astype(np.int32), units="1", columns=["i", "j"])
            w.write("edge_length", np.zeros(0), units="rad")
        w.write("nodes", nodes, units="rad", columns=list(robot.manipulator(config.manipulator).joint_names))
        if "samples" in w.names():
            w.delete("samples")
        A = coo_matrix((np.ones(len(E)), (E[:, 0], E[:, 1])), shape=(len(nodes), len(nodes)))
        _, label_of = connected_components(A, directed=False)
        sizes = np.bincount(label_of)
        w.set_attr("postures", {n: k for k, n in enumerate(names)})
        w.set_attr("posture_component", {n: int(sizes[label_of[k]]) for k, n in enumerate(names)})
        w.set_attr("components", sorted((int(s) for s in sizes), reverse=True)[:20])
        w.set_attr("q_rest", roadmap_store.rest_configuration(robot, config.manipulator).tolist())
        w.set_attr("frame", robot.manipulator(config.manipulator).base_frame)
        w.set_attr("build", {"executor": executor, "workers": rep.workers, "seconds_this_run": time.perf_counter() - t0,
                             "resumed_chunks": rep.skipped + rep_e.skipped})
        final = w.commit()
    counts = {"samples": config.samples, "nodes": len(nodes), "candidate_edges": len(pairs), "edges": len(E),
              "largest_component": int(sizes.max()) if len(sizes) else 0}
    return BuildReport(final, time.perf_counter() - t0, counts, rep_e, details={"postures": names})


__all__ = ["GENERATOR_VERSION", "RoadmapConfig", "path", "plan_nodes", "candidate_edges", "plan_edges", "work",
           "merge", "build"]
