"""cocoa_db.query.service: the runtime query service (``cocoa-db serve``, docs/service.md).

:func:`create_app` builds the FastAPI application of one worker process over a
:class:`ServiceConfig`; :func:`serve` runs it with uvicorn (``--workers N`` processes sharing
the socket and the state folder). Modules: :mod:`.config`, :mod:`.models` (every body, for the
OpenAPI schema), :mod:`.errors`, :mod:`.guard` (token, body limit), :mod:`.state` (the shared
state folder), :mod:`.planners` (a worker's Planners and the store watcher), :mod:`.wire`
(results to JSON and back), :mod:`.plans`, :mod:`.executions`, :mod:`.routes`, :mod:`.app`.
"""

from cocoa_db.query.service.config import ServiceConfig
from cocoa_db.query.service.server import create_app, serve

__all__ = ["ServiceConfig", "create_app", "serve"]
