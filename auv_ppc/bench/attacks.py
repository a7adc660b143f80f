"""The shared-server attacks, tried for real: ``python -m auv_ppc.bench.attacks``.

Starts two real servers (``python -m auv_ppc serve``, temporary data directories):

* ``loopback``: bound to 127.0.0.1 and open, as a developer runs it; the attacker is another
  local user who has no run's control token;
* ``public``: bound to 0.0.0.0 with ``AUV_PPC_TOKEN`` set, as the Docker image runs; the
  attacker has no token at all (it still talks to 127.0.0.1, which reaches the same socket).

On each, an owner starts runs (sending the token where the server has one, and keeping each
run's ``control_token`` where the server returns one), then the attacker tries what the
issue "A service you can put on a shared server" lists, and the script prints one line per
attack with what the server answered. It asserts nothing: it is the before/after table of
that issue, produced the same way on any version of the service (a version without access
control simply answers differently). It talks only to 127.0.0.1 and stops by itself.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import socket
import statistics
import time
from collections.abc import Callable
from typing import Any

import httpx

from auv_ppc.bench.common import HealthProbe, running_server

OWNER_TOKEN = "owner-secret-for-the-attack-bench"
EVIL = "http://evil.example"
JSON = {"Content-Type": "application/json"}


class Owner:
    """The legitimate user: the server token (if any) and each run's control token."""

    def __init__(self, base: str, token: str | None):
        auth = {"Authorization": f"Bearer {token}"} if token else {}
        self.http = httpx.Client(base_url=base, headers={**auth, **JSON}, timeout=20)
        self.run_tokens: dict[str, str] = {}

    def start(self, **body: Any) -> str:
        body.setdefault("preset", "demo-sinusoid")
        r = self.http.post("/api/runs", json=body)
        if r.status_code != 201:
            raise RuntimeError(f"the owner could not start a run: {r.status_code} {r.text}")
        run = r.json()
        if run.get("control_token"):
            self.run_tokens[run["id"]] = run["control_token"]
        return str(run["id"])

    def wait_ended(self, ids: list[str], timeout: float = 60.0) -> None:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            states = [self.http.get(f"/api/runs/{i}").json()["status"] for i in ids]
            if all(s not in ("queued", "running") for s in states):
                return
            time.sleep(0.2)

    def cancel_all(self) -> None:
        for run_id in set(self.run_tokens) | set(self._ids()):  # each once, with its token if known
            token = self.run_tokens.get(run_id)
            self.http.delete(f"/api/runs/{run_id}", headers={**JSON, "X-Run-Token": token} if token else JSON)

    def _ids(self) -> list[str]:
        r = self.http.get("/api/runs", params={"limit": 500})
        return [x["id"] for x in r.json()["data"]] if r.status_code == 200 else []


def _code(r: httpx.Response) -> str:
    return str(r.status_code)


async def _ws_outcome(
    url: str, headers: dict[str, str], send: dict[str, Any] | None = None, subprotocol: str | None = None
) -> str:
    """What a websocket handshake (and optionally one control message) gets."""
    from websockets.asyncio.client import connect
    from websockets.exceptions import ConnectionClosed, InvalidStatus

    try:
        async with asyncio.timeout(10):
            protocols = [subprotocol] if subprotocol else None
            async with connect(
                url,
                additional_headers=headers,
                compression=None,
                subprotocols=protocols,  # type: ignore[arg-type]
            ) as ws:
                first = await ws.recv()
                try:
                    kind = json.loads(first).get("type", "?")
                except (ValueError, AttributeError):
                    kind = "binary"  # the viser relay speaks msgpack
                if kind == "error":
                    return f"accepted, then error {json.loads(first).get('code')}"
                if send is None:
                    return f"accepted ({kind})"
                await ws.send(json.dumps(send))
                while True:
                    m = json.loads(await ws.recv())
                    if m.get("type") in ("ack", "error"):
                        return m["type"] if m["type"] == "ack" else f"error {m.get('code')}"
    except InvalidStatus as exc:
        return f"refused (HTTP {exc.response.status_code})"
    except ConnectionClosed as exc:
        return f"closed {exc.rcvd.code if exc.rcvd else '?'}"
    except TimeoutError:
        return "no answer in 10 s"


def _viser_protocol() -> str:
    import viser

    return f"viser-v{viser.__version__}"


def attacks(base: str, token: str | None) -> list[tuple[str, str]]:
    owner = Owner(base, token)
    ws_base = "ws" + base[4:]
    out: list[tuple[str, str]] = []

    def row(what: str, fn: Callable[[], str]) -> None:
        try:
            out.append((what, fn()))
        except Exception as exc:  # an attack that breaks the script is an outcome too
            out.append((what, f"{type(exc).__name__}: {exc}"[:80]))

    evil = httpx.Client(base_url=base, timeout=20)  # no token, no cookie
    evil_tokens: dict[str, str] = {}

    def listing() -> str:
        r = evil.get("/api/runs", params={"limit": 500})
        if r.status_code != 200:
            return _code(r)
        data = r.json()["data"]
        leaked = sum(1 for x in data if x.get("control_token"))
        return f"200: {len(data)} ids, {leaked} control tokens"

    def delete_all() -> str:  # the attacker knows the ids (say, from a shared link)
        t0 = time.perf_counter()
        codes = [evil.delete(f"/api/runs/{i}", headers=JSON).status_code for i in ended]
        gone = sum(1 for c in codes if c in (200, 204))
        return f"{gone}/{len(ended)} deleted in {time.perf_counter() - t0:.1f} s (HTTP {sorted(set(codes))})"

    def resumed() -> None:  # the owner undoes what an attack may have done
        token = owner.run_tokens.get(live)
        owner.http.post(f"/api/runs/{live}/resume", headers={"X-Run-Token": token} if token else {})

    def control(path: str, body: Any) -> Callable[[], str]:
        def attack() -> str:
            resumed()
            if body is None:  # a careful attacker sends the JSON content type too
                return _code(evil.post(f"/api/runs/{live}/{path}", headers=JSON))
            return _code(evil.post(f"/api/runs/{live}/{path}", json=body))

        return attack

    def simple(content_type: str, body: str) -> Callable[[], str]:
        headers = {"Content-Type": content_type, "Origin": EVIL}

        def attack() -> str:
            resumed()
            return _code(evil.post(f"/api/runs/{live}/pause", content=body, headers=headers))

        return attack

    def ws_pause() -> str:
        resumed()
        return asyncio.run(_ws_outcome(f"{ws_base}/ws/runs/{live}", {}, {"type": "pause", "id": "x"}))

    def paused_runs() -> str:
        accepted, last = 0, None
        for _ in range(18):
            r = evil.post(
                "/api/runs", json={"preset": "demo-sinusoid", "overrides": {"duration": 3600}, "paused": True}
            )
            if r.status_code != 201:
                last = r
                break
            accepted += 1
            run = r.json()
            evil_tokens[run["id"]] = run.get("control_token") or ""
        for run_id, tok in evil_tokens.items():  # its own runs: it may cancel those
            evil.delete(f"/api/runs/{run_id}", headers={**JSON, "X-Run-Token": tok})
        if last is None:
            return f"{accepted}/18 accepted"
        retry = last.headers.get("Retry-After")
        return f"{accepted}/18 accepted, then {last.status_code}" + (
            f" (Retry-After {retry})" if retry else ""
        )

    # first, while the owner has nothing live: one client's share of the workers
    row("start 18 paused 3600 s runs", paused_runs)

    ended: list[str] = []
    for _ in range(2):  # at most 4 live runs per client (on loopback, per address)
        batch = [owner.start(overrides={"duration": 1}, speed="max") for _ in range(2)]
        owner.wait_ended(batch)
        ended += batch
    live = owner.start(overrides={"duration": 3600}, speed=1)

    row("list every run (GET /api/runs)", listing)
    row("delete 4 ended runs", delete_all)
    row("pause someone's live run (JSON)", control("pause", None))
    row("retune it (POST gains K2=1)", control("gains", {"K2": 1.0}))
    row("cross-origin pause, text/plain body", simple("text/plain", "{}"))
    row("cross-origin pause, form body", simple("application/x-www-form-urlencoded", "a=1"))
    row(
        "DNS rebinding: Host evil.example",
        lambda: _code(evil.get("/api/runs", headers={"Host": "evil.example"})),
    )
    row(
        "run websocket from Origin evil.example",
        lambda: asyncio.run(_ws_outcome(f"{ws_base}/ws/runs/{live}", {"Origin": EVIL})),
    )
    row("pause over the run websocket (no run token)", ws_pause)
    row(
        "dashboard websocket from Origin evil.example",
        lambda: asyncio.run(_ws_outcome(f"{ws_base}/", {"Origin": EVIL}, subprotocol=_viser_protocol())),
    )
    row("cancel it (DELETE)", lambda: _code(evil.delete(f"/api/runs/{live}", headers=JSON)))
    owner.cancel_all()
    evil.close()
    owner.http.close()
    return out


# --- slow and idle clients (issue 25, item 1) ----------------------------------------------------

#: what each kind of slow client sends first, then one byte (or chunk) a second
SLOW_KINDS: dict[str, tuple[bytes, bytes]] = {
    "bare connect": (b"", b""),
    "slow headers": (b"GET /api/health HTTP/1.1\r\nHost: 127.0.0.1\r\n", b"x"),
    "slow body": (
        b"POST /api/runs HTTP/1.1\r\nHost: 127.0.0.1\r\ncontent-type: application/json\r\n"
        b"content-length: 100000\r\n\r\n{",
        b" ",
    ),
    "slow chunks": (
        b"POST /api/runs HTTP/1.1\r\nHost: 127.0.0.1\r\ncontent-type: application/json\r\n"
        b"transfer-encoding: chunked\r\n\r\n1\r\n{\r\n",
        b"1\r\n \r\n",
    ),
}


def _open(port: int, source: str, first: bytes) -> socket.socket | None:
    sock = socket.socket()
    try:
        sock.bind((source, 0))
        sock.connect(("127.0.0.1", port))
        if first:
            sock.sendall(first)
    except OSError:
        sock.close()
        return None
    sock.setblocking(False)
    return sock


def _closed(sock: socket.socket) -> bool:
    """The server closed it (a reset, an end of file, or a 408 before one)."""
    try:
        data = sock.recv(4096)
    except BlockingIOError:
        return False
    except OSError:
        return True
    return not data or data.startswith(b"HTTP/1.1 408")


def slow_clients(base: str, per_kind: int, flood: int, duration_s: float) -> list[tuple[str, str]]:
    """The issue's attacks from one address (127.0.0.2): ``per_kind`` sockets of each slow
    kind, then ``flood`` bare ones, held for ``duration_s`` while another address
    (127.0.0.1) asks /api/health every 50 ms. One row per kind: how many sockets the server
    closed at once (a cap), later (a timeout), or still held at the end; then health."""
    port = int(base.rsplit(":", 1)[1].rstrip("/"))
    with HealthProbe(base) as probe:  # its own process: this loop's GIL is not its
        kinds = {**SLOW_KINDS, f"{flood} bare (flood)": (b"", b"")}
        socks: dict[str, list[socket.socket]] = {}
        refused: dict[str, int] = {}
        t_attack = time.perf_counter()
        for kind, (first, _) in kinds.items():
            n = flood if kind.endswith("(flood)") else per_kind
            opened = [_open(port, "127.0.0.2", first) for _ in range(n)]
            socks[kind] = [s for s in opened if s is not None]
            refused[kind] = n - len(socks[kind])
        at_once = {k: sum(_closed(s) for s in v) for k, v in socks.items()}
        closed: dict[str, set[int]] = {k: set() for k in socks}
        closed_at: dict[str, float] = {}
        end = time.perf_counter() + duration_s
        while time.perf_counter() < end:
            for kind, ss in socks.items():
                trickle = kinds[kind][1]
                for i, s in enumerate(ss):
                    if i in closed[kind]:
                        continue
                    gone = _closed(s)
                    if not gone and trickle:
                        try:
                            s.send(trickle)
                        except OSError:
                            gone = True
                    if gone:
                        closed[kind].add(i)
                        closed_at[kind] = time.perf_counter() - t_attack
            time.sleep(1.0)
    latencies, failed = probe.times(probe.phase)
    rows = []
    for kind, ss in socks.items():
        held = len(ss) - len(closed[kind])
        later = len(closed[kind]) - at_once[kind]
        last = f", the last at {closed_at[kind]:.0f} s" if kind in closed_at else ""
        rows.append(
            (
                kind,
                f"{len(ss) + refused[kind]} opened: {at_once[kind] + refused[kind]} closed at once, "
                f"{later} closed later{last}, {held} still open at {duration_s:.0f} s",
            )
        )
        for s in ss:
            s.close()
    lat = sorted(latencies) or [float("nan")]
    p99 = lat[min(len(lat) - 1, int(0.99 * len(lat)))]
    rows.append(
        (
            "/api/health from another address",
            f"{len(latencies)} answered, {failed} failed; "
            f"median {1000 * statistics.median(lat):.1f} ms, p99 {1000 * p99:.1f} ms, "
            f"max {1000 * lat[-1]:.1f} ms",
        )
    )
    return rows


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument(
        "--slow-clients",
        action="store_true",
        help="instead: slow and idle sockets against one server at its default limits, and health meanwhile",
    )
    parser.add_argument("--per-kind", type=int, default=300, help="sockets of each slow kind (300)")
    parser.add_argument("--flood", type=int, default=10_100, help="bare sockets of the flood (10100)")
    parser.add_argument("--duration", type=float, default=40.0, help="seconds the sockets are held (40)")
    args = parser.parse_args(argv)
    if args.slow_clients:
        from server.listener import raise_fd_limit

        raise_fd_limit()  # this process holds the attack's sockets
        with running_server() as (base, _proc, _ready):
            rows = slow_clients(base, args.per_kind, args.flood, args.duration)
        print("| attack (from 127.0.0.2) | what the server did |")
        print("|---|---|")
        for what, outcome in rows:
            print(f"| {what} | {outcome} |")
        return 0
    results: dict[str, list[tuple[str, str]]] = {}
    for name, env, token in (
        ("loopback, open", {}, None),
        ("0.0.0.0, token set", {"AUV_PPC_HOST": "0.0.0.0", "AUV_PPC_TOKEN": OWNER_TOKEN}, OWNER_TOKEN),
    ):
        with running_server(env=env) as (base, _proc, _ready):
            results[name] = attacks(base, token)
    names = list(results)
    print(f"| attack | {' | '.join(names)} |")
    print("|---|" + "---|" * len(names))
    for i, (what, _) in enumerate(results[names[0]]):
        print(f"| {what} | " + " | ".join(results[n][i][1] for n in names) + " |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
