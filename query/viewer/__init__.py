"""A 3D viewer in the browser, on viser: the robot, the scene, the databases and the plans of a
:class:`~cocoa_db.query.Planner`, with a GUI panel that calls the same Planner (docs/viewer.md).

viser and yourdfpy are imported when a :class:`Viewer` is made, not with this package.
"""

from cocoa_db.query.viewer.app import LAYERS, Viewer, ViewerConfig
from cocoa_db.query.viewer.browser import Camera, HeadlessBrowser, find_chromium, project_points, settled_render
from cocoa_db.query.viewer.timeline import Motion

__all__ = ["Viewer", "ViewerConfig", "LAYERS", "Camera", "HeadlessBrowser", "find_chromium", "project_points",
           "settled_render", "Motion"]
