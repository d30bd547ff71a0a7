"""The service's settings: one frozen dataclass, passed to every worker process as JSON."""

from __future__ import annotations

import ipaddress
import json
import os
from dataclasses import asdict, dataclass

from cocoa_db.errors import InvalidInput
from cocoa_db.validate import check_choice, check_int, check_positive

#: environment variable that carries :class:`ServiceConfig` (JSON) to uvicorn's worker processes
CONFIG_ENV = "COCOA_DB_SERVICE_CONFIG"


def is_loopback(host: str) -> bool:
    """True for ``localhost`` and loopback addresses (127.0.0.0/8, ::1)."""
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


@dataclass(frozen=True)
class ServiceConfig:
    """How ``cocoa-db serve`` runs (docs/service.md)."""

    #: folder of the databases, opened read-only (None: navigation and joint-goal motions only)
    db_dir: str | None = None
    #: the scene every query sees unless it names a scene copy: a built-in name or a YAML path
    scene: str = "apartment"
    #: URDF and SRDF (None: the built-in CoCoA)
    urdf: str | None = None
    srdf: str | None = None
    #: folders holding the URDF's package:// packages (``load_robot``'s package_dirs)
    package_dirs: tuple = ()
    #: False: the URDF's collision meshes are dropped, primitives only
    collision_meshes: bool = True
    #: the torso joint ("" for none, None: from the SRDF)
    torso_joint: str | None = None
    #: address to bind; anything but loopback needs a token
    host: str = "127.0.0.1"
    #: TCP port (0: any free port)
    port: int = 8000
    #: uvicorn worker processes sharing the socket
    workers: int = 1
    #: bearer token every request must carry (None: no authentication, loopback only)
    token: str | None = None
    #: origin allowed by CORS (None: CORS off)
    cors: str | None = None
    #: folder of the state every worker shares (scene copies, plans, executions); must exist
    state_dir: str = ""
    #: largest request body, bytes (default 8 MiB)
    max_body_bytes: int = 8 * 1024 * 1024
    #: default time budget of a request, s (a request may ask for another with ``timeout_s``)
    timeout_s: float = 5.0
    #: plans, scene copies and executions kept (each), least recently used out
    max_entries: int = 256
    #: ... and for at most this long since last use, s (default 1 h)
    max_age_s: float = 3600.0
    #: largest IK batch, poses
    max_ik_poses: int = 10_000
    #: uvicorn's HTTP parser: "auto" (httptools when installed), "httptools" or "h11"
    http: str = "auto"
    #: uvicorn's event loop: "auto" (uvloop when installed), "uvloop" or "asyncio"
    loop: str = "auto"
    #: where queries run: "loop" (on the event loop, no thread hops; 504 when a late query ends)
    #: or "thread" (the worker's planner thread; 504 at the budget)
    run_on: str = "loop"

    def __post_init__(self):
        object.__setattr__(self, "package_dirs", tuple(str(p) for p in self.package_dirs))  # JSON gives a list
        check_int("port", self.port, low=0, high=65535)
        check_int("workers", self.workers, low=1, high=64)
        check_int("max_body_bytes", self.max_body_bytes, low=1024)
        check_int("max_entries", self.max_entries, low=1)
        check_int("max_ik_poses", self.max_ik_poses, low=1)
        check_positive("timeout_s", self.timeout_s)
        check_positive("max_age_s", self.max_age_s)
        check_choice("http", self.http, ("auto", "httptools", "h11"))
        check_choice("loop", self.loop, ("auto", "uvloop", "asyncio"))
        check_choice("run_on", self.run_on, ("loop", "thread"))
        if not is_loopback(self.host) and not self.token:
            raise InvalidInput(f"host {self.host!r} is not a loopback address: binding it needs a token "
                               f"(--token T or COCOA_DB_TOKEN)")
        if self.token is not None and (not isinstance(self.token, str) or len(self.token) < 8):
            raise InvalidInput("token must be a string of at least 8 characters")
        if not self.state_dir or not os.path.isdir(self.state_dir):
            raise InvalidInput(f"state_dir must be an existing folder, got {self.state_dir!r}")
        if self.db_dir is not None and not os.path.isdir(self.db_dir):
            raise InvalidInput(f"db_dir must be an existing folder of databases, got {self.db_dir!r}")

    def load_robot(self):
        """The robot model these settings name (``load_robot`` with the URDF, SRDF and robot options)."""
        from cocoa_db.robot import load_robot

        return load_robot(self.urdf, self.srdf, package_dirs=self.package_dirs, collision_meshes=self.collision_meshes,
                          torso_joint=self.torso_joint)

    def to_json(self) -> str:
        return json.dumps(asdict(self))

    @classmethod
    def from_env(cls) -> "ServiceConfig":
        """The config a worker process was started with (:data:`CONFIG_ENV`)."""
        text = os.environ.get(CONFIG_ENV)
        if not text:
            raise InvalidInput(f"{CONFIG_ENV} is not set: start the service with `cocoa-db serve`")
        return cls(**json.loads(text))
