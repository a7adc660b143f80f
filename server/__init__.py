"""The auv-ppc run service: FastAPI REST + websocket API over a pool of worker processes.

``server.create_app(settings)`` builds the app (imported lazily, so that the worker
processes, which import ``server.worker``, never load the web stack).
"""

from __future__ import annotations

from importlib import metadata

try:
    __version__ = metadata.version("auv-ppc")
except metadata.PackageNotFoundError:  # pragma: no cover - not installed
    __version__ = "0.0.0"

__all__ = ["__version__", "create_app"]


def __getattr__(name: str):
    if name == "create_app":
        from server.app import create_app

        return create_app
    raise AttributeError(name)
