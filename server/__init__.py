"""The auv-ppc run service: FastAPI REST + websocket API over a pool of worker processes.

``server.app.create_app(settings)`` builds the app; the worker processes import
``server.worker``, which loads nothing of the web stack.
"""

from __future__ import annotations

from importlib import metadata

try:
    __version__ = metadata.version("auv-ppc")
except metadata.PackageNotFoundError:  # pragma: no cover - not installed
    __version__ = "0.0.0"

__all__ = ["__version__"]
