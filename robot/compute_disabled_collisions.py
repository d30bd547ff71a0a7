"""Compute the SRDF's ``disable_collisions`` pairs by sampling, as MoveIt's setup assistant does.

A link pair is disabled when it is
- ``Adjacent``: joined by a joint (links without geometry are looked through);
- ``Default``: in collision at the home configuration;
- ``Always``: in collision in every sampled configuration;
- ``Never``: in collision in none of the sampled configurations.

Run: ``python robot/compute_disabled_collisions.py [--samples 50000] [--urdf U --srdf S]``;
it rewrites the SRDF's ``disable_collisions`` entries and prints a count per reason.
"""

from __future__ import annotations

import argparse
import re
import sys
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent


def link_pairs_in_collision(robot, geom_model, geom_data, data, q_pin, link_of) -> set:
    import pinocchio as pin

    pin.computeCollisions(robot.model, data, geom_model, geom_data, q_pin, False)
    hits = set()
    for k, cp in enumerate(geom_model.collisionPairs):
        if geom_data.collisionResults[k].isCollision():
            hits.add(frozenset((link_of[cp.first], link_of[cp.second])))
    return hits


def adjacent_pairs(robot, geometric_links: set) -> set:
    """Link pairs joined by a joint, looking through links that carry no geometry."""
    parent_of = {j["child"]: j["parent"] for j in robot.urdf_joints.values()}

    def geometric_ancestor(link):
        p = parent_of.get(link)
        while p is not None and p not in geometric_links:
            p = parent_of.get(p)
        return p

    pairs = set()
    for link in geometric_links:
        p = geometric_ancestor(link)
        if p is not None:
            pairs.add(frozenset((link, p)))
    return pairs


def compute(robot, samples: int, seed: int = 0, progress: bool = True) -> list[tuple[str, str, str]]:
    """``(link_a, link_b, reason)`` for every pair to disable, from ``samples`` random
    configurations of ``robot`` (its meshes resolved as it loaded them)."""
    import pinocchio as pin

    from cocoa_db.robot.meshes import resolved_urdf

    text, _ = resolved_urdf(robot.urdf_path, robot.package_dirs, robot.collision_meshes)
    gm = pin.buildGeomFromUrdfString(robot.model, text, pin.COLLISION)
    gm.addAllCollisionPairs()
    link_of = [robot.model.frames[g.parentFrame].name for g in gm.geometryObjects]
    for k in reversed(range(len(gm.collisionPairs))):  # drop pairs within one link
        cp = gm.collisionPairs[k]
        if link_of[cp.first] == link_of[cp.second]:
            gm.removeCollisionPair(pin.CollisionPair(cp.first, cp.second))
    from cocoa_db.collision import make_geometry_data

    gd = make_geometry_data(gm)
    data = robot.model.createData()
    all_pairs = {frozenset((link_of[cp.first], link_of[cp.second])) for cp in gm.collisionPairs}
    reasons = {}
    for p in adjacent_pairs(robot, set(link_of)):
        if p in all_pairs:
            reasons[p] = "Adjacent"
    for p in link_pairs_in_collision(robot, gm, gd, data, robot.to_pinocchio(robot.q_home), link_of):
        reasons.setdefault(p, "Default")
    counts = dict.fromkeys(all_pairs, 0)
    rng = np.random.default_rng(seed)
    qs = robot.random_configurations(samples, rng)
    t0 = time.perf_counter()
    for i, q in enumerate(robot.to_pinocchio(qs)):
        for p in link_pairs_in_collision(robot, gm, gd, data, q, link_of):
            counts[p] += 1
        if progress and (i + 1) % 5000 == 0:
            rate = (i + 1) / (time.perf_counter() - t0)
            print(f"  {i + 1}/{samples} samples, {rate:.0f}/s, ETA {(samples - i - 1) / rate:.0f} s", file=sys.stderr)
    for p, c in counts.items():
        if p in reasons:
            continue
        if c == samples:
            reasons[p] = "Always"
        elif c == 0:
            reasons[p] = "Never"
    return sorted((*sorted(p), r) for p, r in reasons.items())


def write_srdf(srdf: Path, pairs) -> None:
    text = srdf.read_text()
    text = re.sub(r"\s*<disable_collisions [^>]*/>", "", text)
    body = "".join(f'  <disable_collisions link1="{a}" link2="{b}" reason="{r}"/>\n' for a, b, r in pairs)
    text = text.replace("</robot>", body + "</robot>")
    srdf.write_text(text)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--urdf", default=str(HERE / "cocoa.urdf"))
    ap.add_argument("--srdf", default=str(HERE / "cocoa.srdf"))
    ap.add_argument("--samples", type=int, default=50000)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    from cocoa_db.robot.loader import RobotModel

    srdf = Path(args.srdf)
    write_srdf(srdf, [])  # sample with every pair enabled
    robot = RobotModel(Path(args.urdf), srdf)
    pairs = compute(robot, args.samples, args.seed)
    write_srdf(srdf, pairs)
    by_reason = {}
    for *_, r in pairs:
        by_reason[r] = by_reason.get(r, 0) + 1
    print(f"{len(pairs)} disabled pairs: {by_reason} (from {args.samples} samples, seed {args.seed})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
