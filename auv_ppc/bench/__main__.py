"""``python -m auv_ppc.bench``: the benches, one line each (each module's docstring says more,
and ``python -m auv_ppc.bench.NAME --help`` its options)."""

from __future__ import annotations

import sys

#: every bench of this package (common.py is their shared helpers), by module name
BENCHES = {
    "sim": "the closed loop's speed: start-up, 50 s and 500 s runs, LSODA",
    "jacobian": "the analytic Jacobian's cost, in right-hand-side calls",
    "studies": "studies bare, on the local pool and on Dask: speed, memory",
    "service": "the run service: first frame, frames/s and latency to clients",
    "live": "a room of live runs: on time, first movement, mixed load, faults",
    "room": "a room of dashboard tabs: server CPU, bytes per tab, browsers' fps",
    "exports": "the server's memory during concurrent exports and replays",
    "workers": "worker readiness: at start-up and after a worker is killed",
    "attacks": "the shared-server attacks, tried on two real servers",
    "specloop": "health while clients loop large study specs: median, p99",
    "tabs": "one dashboard tab, no browser: click to first frame, bytes sent",
    "web": "the dashboard in headless chromium: load, Run, gain latency",
    "share": "a run's video (MP4, GIF), replay.html: time, size, first frame",
}


def lines() -> list[str]:
    width = max(map(len, BENCHES))
    return [f"python -m auv_ppc.bench.{name:<{width}}  {what}" for name, what in BENCHES.items()]


def main(argv: list[str] | None = None) -> int:
    args = sys.argv[1:] if argv is None else argv
    if args and args[0] not in ("-h", "--help"):
        print("usage: python -m auv_ppc.bench (it lists the benches; run one by its module)", file=sys.stderr)
        return 2
    print("\n".join(lines()))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
