"""Running the service: uvicorn over the application, one or several worker processes."""

from __future__ import annotations

import os

from cocoa_db.query.service.app import create_app
from cocoa_db.query.service.config import CONFIG_ENV, ServiceConfig


def serve(config: ServiceConfig, *, log_level: str = "info") -> None:
    """Serve until interrupted. With ``workers > 1`` uvicorn's supervisor runs the processes
    (and starts a new one when one dies); each builds its app from :data:`CONFIG_ENV`."""
    import uvicorn

    os.environ[CONFIG_ENV] = config.to_json()
    # below info, no access log at all: uvicorn builds each line's arguments (the path quoted) before its level check
    fast = {"http": _protocol(config.http), "loop": config.loop, "access_log": log_level in ("trace", "debug", "info")}
    if config.workers == 1:
        uvicorn.run(create_app(config), host=config.host, port=config.port, log_level=log_level, **fast)
        return
    uvicorn.run("cocoa_db.query.service.app:app_from_env", factory=True, host=config.host, port=config.port,
                workers=config.workers, log_level=log_level, **fast)


def _protocol(http: str) -> str:
    """uvicorn's ``http``: httptools (``auto`` when it is installed) with each answer in one TCP
    segment (:mod:`.http`), or h11."""
    if http == "h11":
        return http
    try:
        import httptools  # noqa: F401
    except ImportError:
        if http == "httptools":
            raise
        return "h11"
    return "cocoa_db.query.service.http:JoinedHttpTools"


__all__ = ["create_app", "serve"]
