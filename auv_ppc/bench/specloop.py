"""Health while clients loop large study specs: ``python -m auv_ppc.bench.specloop
[--seconds 20] [--runs 3] [--specs big refs both]``.

Issue 25 item 2: a study spec's per-value checks (a Scenario validation per axis value) must
never hold the event loop that answers ``/api/health`` for everyone. For each spec set, a
fresh real server (``python -m auv_ppc serve``, one worker, no dashboard, temporary data
directory) is started ``--runs`` times; each time ``--clients`` clients (each from its own
loopback address, so each is its own client for the quotas) POST the specs in a loop, each
with a new seed (a new id: never "running already"), and cancel what is accepted, while
``/api/health`` is asked every 50 ms from a process of its own
(:class:`auv_ppc.bench.common.HealthProbe`) for ``--seconds``. The specs:

* ``big``: one grid axis of 10,000 gains, ``samples`` 3 (120 KB; refused on its count,
  30,000 > ``max_study_samples``);
* ``refs``: one grid axis of 300 whole ``reference`` scenarios, ``samples`` 1 (accepted once
  every value is checked);
* ``both``: the two in turn.

It prints each run's health latency (median, p99, max) and the answers to the POSTs (status,
count, median time), then each spec set's median over the runs, with the machine's load
average before and after (the machine may be shared). Target: health p99 < 100 ms.
Figures, not assertions; it talks only to 127.0.0.1 and stops by itself.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import statistics
import sys
import threading
import time
from collections import defaultdict
from typing import Any

import httpx

from auv_ppc.bench.common import JSON, HealthProbe, load_average, percentile, running_server

#: the server's settings for the bench: one simulation worker, no dashboard
ENV = {"AUV_PPC_WORKERS": "1", "AUV_PPC_DASHBOARD": "false", "AUV_PPC_WARMUP": "false"}
#: seconds between two health probes
PROBE_EVERY_S = 0.05


def specs() -> dict[str, list[dict[str, Any]]]:
    """The issue's specs, by the name of their set."""
    from sim_core.presets import load_preset

    ref = load_preset("demo-sinusoid").model_dump(mode="json")["reference"]
    big = {
        "base": {"preset": "demo-sinusoid"},
        "axes": {"controller.gains.K2": {"grid": list(range(1, 10_001))}},
        "samples": 3,
    }
    refs = {
        "base": {"preset": "demo-sinusoid"},
        "axes": {"reference": {"grid": [dict(ref, amplitude=1 + i / 100) for i in range(300)]}},
        "samples": 1,
        "name": "refs",
    }
    return {"big": [big], "refs": [refs], "both": [big, refs]}


def client_loop(
    base: str, k: int, bodies: list[dict[str, Any]], stop: threading.Event, answers: dict[str, list[float]]
) -> None:
    """Client ``k`` (from 127.0.0.``k + 2``): POST the bodies in turn until ``stop``, each
    with a new seed; cancel what is accepted. Each answer's time goes to ``answers`` under
    ``"SPEC STATUS"``."""
    transport = httpx.HTTPTransport(local_address=f"127.0.0.{k + 2}")
    with httpx.Client(base_url=base, timeout=60, headers=JSON, transport=transport) as c:
        i = 0
        while not stop.is_set():
            body = bodies[i % len(bodies)]
            i += 1
            name = "big" if body["samples"] == 3 else "refs"
            t = time.perf_counter()
            try:
                r = c.post("/api/studies", content=json.dumps({**body, "seed": i * 10 + k}))
            except httpx.TransportError as exc:
                answers[f"{name} {type(exc).__name__}"].append(time.perf_counter() - t)
                continue
            answers[f"{name} {r.status_code}"].append(time.perf_counter() - t)
            if r.status_code in (200, 201):
                created = r.json()
                with contextlib.suppress(httpx.TransportError):  # the server is stopping
                    c.delete(
                        f"/api/studies/{created['id']}", headers={"X-Run-Token": created["control_token"]}
                    )


def one_run(
    bodies: list[dict[str, Any]], seconds: float, clients: int
) -> tuple[list[float], dict[str, list[float]]]:
    """A fresh server, ``clients`` looping ``bodies``: the health latencies (s) over
    ``seconds``, and the POSTs' answer times by spec and status."""
    answers: dict[str, list[float]] = defaultdict(list)
    with running_server(ENV) as (base, _proc, _warm):
        stop = threading.Event()
        threads = [
            threading.Thread(target=client_loop, args=(base, k, bodies, stop, answers), daemon=True)
            for k in range(clients)
        ]
        for thread in threads:
            thread.start()
        time.sleep(2.0)  # every client has a POST under way
        with HealthProbe(base, PROBE_EVERY_S) as probe:  # its own process: the clients' GIL is not its
            time.sleep(seconds)
        latencies, _failed = probe.times(probe.phase)
        stop.set()
        for thread in threads:
            thread.join(90)
    return latencies, answers


def ms(x: float) -> str:
    return f"{1000 * x:.1f} ms"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seconds", type=float, default=20.0, help="health probed for this long, each run")
    ap.add_argument("--runs", type=int, default=3, help="fresh servers per spec set")
    ap.add_argument("--clients", type=int, default=3, help="clients looping the specs")
    ap.add_argument("--specs", nargs="+", choices=("big", "refs", "both"), default=["big", "refs", "both"])
    args = ap.parse_args(argv)
    bodies = specs()
    print(f"auv-ppc spec loop benchmark ({os.cpu_count()} cores), {load_average()}")
    try:
        for name in args.specs:
            medians, p99s = [], []
            for run in range(1, args.runs + 1):
                lat, answers = one_run(bodies[name], args.seconds, args.clients)
                medians.append(statistics.median(lat))
                p99s.append(percentile(lat, 99))
                said = ", ".join(
                    f"{key} x{len(v)} ({statistics.median(v):.2f} s)" for key, v in sorted(answers.items())
                )
                print(
                    f"  {name} run {run}: health n {len(lat)}, median {ms(medians[-1])}, p99 {ms(p99s[-1])}, "
                    f"max {ms(max(lat))}; POSTs: {said}; {load_average()}"
                )
            print(
                f"{name}: health median {ms(statistics.median(medians))}, p99 {ms(statistics.median(p99s))} "
                f"(median of {args.runs} runs; p99s {', '.join(ms(p) for p in p99s)})"
            )
    except RuntimeError as exc:
        print(exc, file=sys.stderr)
        return 1
    print(load_average())
    return 0


if __name__ == "__main__":
    sys.exit(main())
