"""``auv-ppc serve``: the service on http://127.0.0.1:8000 (uvicorn)."""

from __future__ import annotations

import logging
import sys

import uvicorn

from server.settings import Settings


def settings_from_args(args) -> Settings:
    """Environment (AUV_PPC_*) first, then the command line's --host/--port/--data-dir."""
    overrides = {k: getattr(args, k, None) for k in ("host", "port", "data_dir")}
    return Settings(**{k: v for k, v in overrides.items() if v is not None})


def serve(args) -> int:
    from pydantic import ValidationError

    from server.app import create_app

    try:
        settings = settings_from_args(args)
    except ValidationError as exc:
        from sim_core.errors import describe

        for line in describe(exc):
            print(f"auv-ppc serve: {line}", file=sys.stderr)
        return 2
    logging.basicConfig(level=settings.log_level.upper(),
                        format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    app = create_app(settings)
    print(f"auv-ppc: serving on http://{settings.host}:{settings.port} "
          f"(data in {settings.data_dir}, {settings.workers} workers)", file=sys.stderr, flush=True)
    uvicorn.run(app, host=settings.host, port=settings.port, log_level=settings.log_level,
                ws_max_size=max(4 * settings.max_ws_message_bytes, 1 << 20),
                timeout_graceful_shutdown=5)
    return 0


def main(argv: list[str] | None = None) -> int:
    import argparse

    ap = argparse.ArgumentParser(prog="python -m server", description=__doc__)
    ap.add_argument("--host")
    ap.add_argument("--port", type=int)
    ap.add_argument("--data-dir")
    return serve(ap.parse_args(argv))
