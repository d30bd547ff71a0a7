"""A headless Chromium client for a viser server, and renders taken through it.

viser draws in the browser: a picture of the scene exists only where a browser has rendered it.
:class:`HeadlessBrowser` starts Debian's ``chromium`` (software WebGL, SwiftShader) on the
viewer's URL in its own process group and ends that group on :meth:`~HeadlessBrowser.close`.
:func:`settled_render` asks the connected client for frames through viser's
``ClientHandle.get_render`` until two in a row agree: the lighting image and the meshes decode
asynchronously, so the first frames can be half drawn
(``/work/shared/reference/VIEWER_TESTING.md`` has the measurements).

Cameras are given as a position and a point looked at (world, m, z up): :func:`camera_pose`
turns them into viser's camera frame (OpenCV axes: x right, y down, z forward) and
:func:`project_points` maps world points to the pixels of such a render.
"""

from __future__ import annotations

import logging
import os
import shutil
import signal
import subprocess
import tempfile
import time
from dataclasses import dataclass

import numpy as np

from cocoa_db.errors import InvalidInput, MissingDependency
from cocoa_db.spatial import cross, transforms_to_rows
from cocoa_db.validate import check_array, check_int, check_positive

__all__ = ["Camera", "HeadlessBrowser", "camera_pose", "find_chromium", "project_points", "settled_render"]

#: where Debian's package puts the browser and its driver
CHROMIUM_PATHS = ("/usr/bin/chromium", "/usr/bin/chromium-browser", "/usr/bin/google-chrome")
CHROMEDRIVER_PATHS = ("/usr/bin/chromedriver",)


def find_chromium() -> str | None:
    """The path of a Chromium binary (``$COCOA_DB_CHROMIUM`` first), or None."""
    for p in (os.environ.get("COCOA_DB_CHROMIUM"),) + CHROMIUM_PATHS:
        if p and os.path.isfile(p) and os.access(p, os.X_OK):
            return p
    found = shutil.which("chromium")
    return found


def find_chromedriver() -> str | None:
    """The path of chromedriver, or None."""
    for p in CHROMEDRIVER_PATHS:
        if os.path.isfile(p) and os.access(p, os.X_OK):
            return p
    return shutil.which("chromedriver")


def chromium_flags(width: int, height: int, profile: str) -> list:
    """The flags that make Chromium render viser headless here (root needs ``--no-sandbox``;
    WebGL runs on SwiftShader)."""
    flags = ["--headless=new", "--enable-unsafe-swiftshader", "--use-angle=swiftshader", "--mute-audio",
             "--no-first-run", "--no-default-browser-check", "--disable-gpu-sandbox",
             f"--window-size={width},{height}", f"--user-data-dir={profile}"]
    if hasattr(os, "geteuid") and os.geteuid() == 0:
        flags.append("--no-sandbox")
    return flags


@dataclass(frozen=True)
class Camera:
    """A camera looking from ``position (3,)`` at ``look_at (3,)`` (world, m; z up) with a
    vertical field of view ``fov`` (rad)."""

    #: camera position in the world, m
    position: tuple = (3.0, -3.0, 2.5)
    #: the point it looks at, m
    look_at: tuple = (0.0, 0.0, 0.8)
    #: vertical field of view, rad (default 50 deg)
    fov: float = 0.8727

    def __post_init__(self):
        p = check_array("camera position", self.position, (3,))
        t = check_array("camera look_at", self.look_at, (3,))
        if np.linalg.norm(t - p) < 1e-6:
            raise InvalidInput(f"the camera must look at a point other than its position, got {p.tolist()} for both")
        if not 0.05 < float(self.fov) < 3.0:
            raise InvalidInput(f"camera fov must be in (0.05, 3.0) rad, got {self.fov}")
        object.__setattr__(self, "position", tuple(float(v) for v in p))
        object.__setattr__(self, "look_at", tuple(float(v) for v in t))

    @classmethod
    def parse(cls, text: str, fov_deg: float = 50.0) -> "Camera":
        """``"x,y,z:tx,ty,tz"`` (position, then the point looked at; m) -> Camera."""
        parts = text.split(":")
        try:
            if len(parts) != 2:
                raise ValueError
            p, t = ([float(v) for v in s.split(",")] for s in parts)
            if len(p) != 3 or len(t) != 3:
                raise ValueError
        except ValueError:
            raise InvalidInput(f"--camera must be 'x,y,z:tx,ty,tz' (position : point looked at, m), got {text!r}") from None
        return cls(tuple(p), tuple(t), float(np.deg2rad(fov_deg)))

    @property
    def T_world_camera(self) -> np.ndarray:
        """``(4, 4)`` the camera frame in viser's OpenCV axes (x right, y down, z forward)."""
        return camera_pose(self.position, self.look_at)


def camera_pose(position, look_at) -> np.ndarray:
    """``(4, 4)`` ``T_world_camera`` for a camera at ``position (3,)`` looking at ``look_at (3,)``,
    z up, in OpenCV axes (x right, y down, z forward), as viser's renders use."""
    p = check_array("position", position, (3,))
    z = check_array("look_at", look_at, (3,)) - p
    z = z / np.linalg.norm(z)
    up = np.array([0.0, 0.0, 1.0]) if abs(z[2]) < 0.999 else np.array([0.0, 1.0, 0.0])  # straight down: y up
    x = cross(z, up)
    x = x / np.linalg.norm(x)
    y = cross(z, x)
    T = np.eye(4)
    T[:3, :3] = np.column_stack([x, y, z])
    T[:3, 3] = p
    return T


def wxyz_position(T) -> tuple[np.ndarray, np.ndarray]:
    """viser's ``(wxyz (..., 4), position (..., 3))`` of transforms ``T (..., 4, 4)``."""
    rows = transforms_to_rows(T)
    return rows[..., [6, 3, 4, 5]], rows[..., :3]


def project_points(camera: Camera, points, width: int, height: int) -> np.ndarray:
    """Pixel coordinates ``(N, 2)`` ``[column, row]`` of world points ``(N, 3)`` in a
    ``width x height`` render from ``camera`` (square pixels, vertical fov); NaN behind it."""
    P = check_array("points", points, (None, 3))
    T = camera.T_world_camera
    pc = (P - T[:3, 3]) @ T[:3, :3]          # p_camera = R_world_camera^T (p_world - t)
    f = (height / 2) / np.tan(camera.fov / 2)
    with np.errstate(divide="ignore", invalid="ignore"):
        uv = np.column_stack([f * pc[:, 0] / pc[:, 2] + width / 2, f * pc[:, 1] / pc[:, 2] + height / 2])
    uv[pc[:, 2] <= 0] = np.nan
    return uv


def render(client, camera: Camera, width: int, height: int, timeout: float = 60.0) -> np.ndarray:
    """One frame ``(height, width, 3) uint8`` from ``client`` (a viser ClientHandle) through ``camera``."""
    wxyz, pos = wxyz_position(camera.T_world_camera)
    return client.get_render(height, width, wxyz=wxyz, position=pos, fov=float(camera.fov), timeout=timeout)


def settled_render(client, camera: Camera, width: int = 640, height: int = 480, *, tolerance: float = 0.5,
                   attempts: int = 30, timeout: float = 60.0) -> np.ndarray:
    """A frame ``(height, width, 3) uint8`` once two consecutive renders differ by less than
    ``tolerance`` (mean absolute pixel value, 0-255): the browser has finished decoding and
    drawing what the server sent. Raises TimeoutError after ``attempts`` frames."""
    check_int("width", width, low=16)
    check_int("height", height, low=16)
    check_positive("tolerance", tolerance)
    prev = None
    for _ in range(attempts):
        img = render(client, camera, width, height, timeout)
        if prev is not None and np.abs(img.astype(np.int16) - prev).mean() < tolerance:
            return img
        prev = img.astype(np.int16)
        time.sleep(0.1)
    raise TimeoutError(f"the browser's renders did not settle within {attempts} frames")


class HeadlessBrowser:
    """A headless Chromium showing ``url``, in its own process group (ended by :meth:`close`).

    >>> with HeadlessBrowser(viewer.url) as browser:
    ...     client = browser.wait_for_client(viewer.server)
    """

    def __init__(self, url: str, *, width: int = 1280, height: int = 960, binary: str | None = None):
        binary = binary or find_chromium()
        if binary is None:
            raise MissingDependency("a headless browser is needed for renders: install Chromium "
                                    "(Debian: `apt-get install chromium chromium-driver`) or set COCOA_DB_CHROMIUM")
        self.url = url
        self._profile = tempfile.mkdtemp(prefix="cocoa-db-chromium-")
        # websockets logs a traceback for every probe the browser makes before its socket opens
        logging.getLogger("websockets").setLevel(logging.CRITICAL)
        self.process = subprocess.Popen([binary] + chromium_flags(width, height, self._profile) + [url],
                                        stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                                        stderr=subprocess.DEVNULL, start_new_session=True)

    def wait_for_client(self, server, timeout: float = 60.0, since: set | None = None):
        """The viser ClientHandle of this browser on ``server`` (the first client not in ``since``)."""
        t_end = time.monotonic() + timeout
        since = since or set()
        while time.monotonic() < t_end:
            for cid, client in server.get_clients().items():
                if cid not in since:
                    return client
            if self.process.poll() is not None:
                raise RuntimeError(f"chromium exited with status {self.process.returncode} before connecting")
            time.sleep(0.05)
        raise TimeoutError(f"no browser connected to {self.url} within {timeout} s")

    def close(self) -> None:
        """End the browser's whole process group and remove its profile."""
        if self.process.poll() is None:
            try:
                os.killpg(self.process.pid, signal.SIGTERM)
                self.process.wait(10)
            except subprocess.TimeoutExpired:
                os.killpg(self.process.pid, signal.SIGKILL)
                self.process.wait(10)
            except ProcessLookupError:
                pass
        try:  # children that outlived the leader
            os.killpg(self.process.pid, signal.SIGKILL)
        except (ProcessLookupError, PermissionError):
            pass
        shutil.rmtree(self._profile, ignore_errors=True)

    def __enter__(self) -> "HeadlessBrowser":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
