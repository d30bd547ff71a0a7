"""Mesh paths in a URDF, resolved as the ROS tools do it.

A ``<mesh filename=...>`` is one of

- ``package://NAME/REST``: ``REST`` under the package ``NAME``, looked for in this order: each
  ``--package-dir DIR`` (``DIR/NAME`` or ``DIR`` itself when it is that package), each entry of
  ``ROS_PACKAGE_PATH``, each ``PREFIX/share`` of ``AMENT_PREFIX_PATH``, then every folder above
  the URDF (a folder named ``NAME``, or one whose ``package.xml`` names ``NAME``);
- ``file:///abs/path`` or an absolute path;
- a path relative to the URDF's folder.

A mesh that is found nowhere is a :class:`~cocoa_db.errors.RobotModelError` naming every place
searched. :func:`resolved_urdf` rewrites a URDF's collision meshes to absolute paths (or drops
them, on request), so pinocchio never guesses.
"""

from __future__ import annotations

import os
import re
import xml.etree.ElementTree as ET
from functools import lru_cache
from pathlib import Path

from cocoa_db.errors import RobotModelError

__all__ = ["resolve_mesh", "package_roots", "resolved_urdf"]


@lru_cache(maxsize=256)
def _package_xml_name(folder: Path) -> str | None:
    """The ``<name>`` of ``folder/package.xml``, or None."""
    f = folder / "package.xml"
    if not f.is_file():
        return None
    m = re.search(r"<name>\s*([^<\s]+)\s*</name>", f.read_text(errors="replace"))
    return m.group(1) if m else None


def package_roots(name: str, urdf_dir: Path, package_dirs=()) -> tuple[list[Path], list[str]]:
    """Candidate folders of package ``name`` in search order, and the description of every
    place looked at (for the error message)."""
    found, searched = [], []

    def look(folder: Path, how: str):
        for cand in (folder / name, folder):
            if cand == folder and cand.name != name and _package_xml_name(cand) != name:
                continue
            searched.append(f"{cand} ({how})")
            if cand.is_dir() and cand not in found:
                found.append(cand)

    for d in package_dirs:
        look(Path(d).expanduser().resolve(), "--package-dir")
    for d in filter(None, os.environ.get("ROS_PACKAGE_PATH", "").split(os.pathsep)):
        look(Path(d), "ROS_PACKAGE_PATH")
    for d in filter(None, os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep)):
        look(Path(d) / "share", "AMENT_PREFIX_PATH")
    for up in [urdf_dir, *urdf_dir.parents]:
        if up.name == name or _package_xml_name(up) == name:
            searched.append(f"{up} (above the URDF)")
            if up not in found:
                found.append(up)
    if not any("above the URDF" in s for s in searched):
        searched.append(f"every folder above {urdf_dir} (none is named {name!r} or has a package.xml naming it)")
    return found, searched


def resolve_mesh(uri: str, urdf_dir: Path, package_dirs=()) -> Path:
    """The absolute path of mesh ``uri`` of a URDF in ``urdf_dir`` (see the module docstring)."""
    urdf_dir = Path(urdf_dir).resolve()
    if uri.startswith("package://"):
        name, _, rest = uri[len("package://"):].partition("/")
        roots, searched = package_roots(name, urdf_dir, package_dirs)
        for root in roots:
            if (root / rest).is_file():
                return root / rest
        tried = [str(r / rest) for r in roots] or ["no folder of that package"]
        places = "; ".join(tried) + ". The package was looked for at: " + "; ".join(searched)
        raise RobotModelError(
            f"mesh {uri!r} could not be found. Searched: {places}. Give the folder that holds the package "
            f"{name!r} with --package-dir DIR, or use --no-collision-meshes to load the URDF's primitives only")
    path = Path(uri[len("file://"):]) if uri.startswith("file://") else Path(uri)
    full = path if path.is_absolute() else urdf_dir / path
    if full.is_file():
        return full.resolve()
    raise RobotModelError(f"mesh {uri!r} could not be found. Searched: {full}"
                          + ("" if path.is_absolute() else " (relative to the URDF's folder)")
                          + ". Use --no-collision-meshes to load the URDF's primitives only")


def resolved_urdf(urdf: Path, package_dirs=(), collision_meshes: bool = True) -> tuple[str, int]:
    """The URDF text with every collision and visual mesh made absolute, and the number of
    collision elements dropped (``collision_meshes=False`` drops the mesh ones; a visual mesh
    that is not found is dropped too, as nothing here draws it)."""
    try:
        tree = ET.parse(urdf)
    except ET.ParseError as exc:
        raise RobotModelError(f"urdf {str(urdf)!r} is not valid XML: {exc}") from None
    root = tree.getroot()
    dropped = 0
    for link in root.iter("link"):
        for kind in ("collision", "visual"):
            for elem in list(link.findall(kind)):
                mesh = elem.find("geometry/mesh")
                if mesh is None:
                    continue
                if kind == "collision" and not collision_meshes:
                    link.remove(elem)
                    dropped += 1
                    continue
                try:
                    mesh.set("filename", str(resolve_mesh(mesh.get("filename", ""), urdf.parent, package_dirs)))
                except RobotModelError:
                    if kind == "collision":
                        raise
                    link.remove(elem)
    return ET.tostring(root, encoding="unicode"), dropped
