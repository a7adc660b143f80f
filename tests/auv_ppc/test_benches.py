"""``python -m auv_ppc.bench`` lists every bench of the package, one line each, and nothing
that is not one (a bench added or moved without its line fails here)."""

from __future__ import annotations

from pathlib import Path

from auv_ppc.bench import __main__ as index

BENCH_DIR = Path(index.__file__).parent
NOT_BENCHES = {"__init__", "__main__", "common"}


def test_every_bench_module_has_one_line_and_every_line_a_module():
    modules = {p.stem for p in BENCH_DIR.glob("*.py")} - NOT_BENCHES
    assert set(index.BENCHES) == modules
    lines = index.lines()
    assert len(lines) == len(modules)
    for name, line in zip(index.BENCHES, lines):
        assert line.startswith(f"python -m auv_ppc.bench.{name} ") and len(line) <= 100


def test_the_index_prints_its_lines_and_refuses_arguments(capsys):
    assert index.main([]) == 0
    assert capsys.readouterr().out.splitlines() == index.lines()
    assert index.main(["sim"]) == 2


def test_the_live_bench_cancels_its_runs_through_the_servers_guard(tmp_path):
    """The live bench's ``cancel_all`` sent its DELETEs without a content type, which the
    server's guard refuses (415) since the CSRF check, and without the runs' control tokens
    (403): no run was cancelled, so each phase ran
    on top of the runs of the one before, and its figures were of a heavier load than they
    said. Here behind the real guard, the runs it lists are all cancelled."""
    import asyncio

    import httpx
    from starlette.applications import Starlette
    from starlette.requests import Request
    from starlette.responses import JSONResponse
    from starlette.routing import Route

    from auv_ppc.bench import live
    from server.security import Guard
    from server.settings import Settings
    from server.tokens import RUN_TOKEN_HEADER

    running = {"r1", "r2", "r3"}
    live.CONTROL_TOKENS.update({i: f"token-{i}" for i in running})  # as post_run keeps them

    async def listed(request: Request) -> JSONResponse:
        return JSONResponse({"data": [{"id": i, "status": "running"} for i in sorted(running)]})

    async def cancelled(request: Request) -> JSONResponse:
        run_id = request.path_params["run_id"]
        if request.headers.get(RUN_TOKEN_HEADER) != f"token-{run_id}":  # as the run API checks
            return JSONResponse({"detail": "controls need its control_token"}, status_code=403)
        running.discard(run_id)
        return JSONResponse({"status": "cancelled"})

    runs_api = Starlette(
        routes=[Route("/api/runs", listed), Route("/api/runs/{run_id}", cancelled, methods=["DELETE"])]
    )
    guarded = Guard(runs_api, Settings(data_dir=tmp_path, allowed_hosts=["testserver"], dashboard=False))

    async def bench() -> None:
        transport = httpx.ASGITransport(app=guarded)
        async with httpx.AsyncClient(transport=transport, base_url="http://testserver") as http:
            await live.cancel_all(http)

    asyncio.run(bench())
    assert running == set()
