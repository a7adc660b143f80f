"""The ``auv-ppc`` command: presets, headless runs, the reproduction report, the dashboard.

The top of the layers: the commands that only simulate import ``sim_core`` alone; ``serve``
composes the service and the dashboard (:mod:`auv_ppc.app`).
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
import time
from pathlib import Path

from pydantic import ValidationError

from sim_core.errors import describe
from sim_core.jsonsafe import json_safe
from sim_core.presets import UnknownPreset, list_presets, load_preset, with_overrides
from sim_core.scenario import Scenario
from sim_core.simulate import Simulation


def _fail(lines: list[str] | str, code: int = 2) -> int:
    for line in [lines] if isinstance(lines, str) else lines:
        print(f"auv-ppc: {line}", file=sys.stderr)
    return code


class _Progress:
    """A one-line progress bar on stderr, only when stderr is a terminal or asked for."""

    def __init__(self, total_s: float, enabled: bool):
        self.total = total_s
        self.enabled = enabled
        self.t0 = time.perf_counter()

    def update(self, t: float) -> None:
        if not self.enabled:
            return
        frac = min(1.0, t / self.total) if self.total else 1.0
        bar = "#" * int(30 * frac)
        wall = time.perf_counter() - self.t0
        sys.stderr.write(f"\r[{bar:<30}] t = {t:7.1f} / {self.total:.0f} s  ({wall:5.1f} s wall)")
        sys.stderr.flush()

    def close(self) -> None:
        if self.enabled:
            sys.stderr.write("\n")


def _scenario_from_args(args: argparse.Namespace) -> Scenario:
    if args.preset:
        sc = load_preset(args.preset)
    else:
        sc = Scenario.model_validate_json(Path(args.scenario).read_text())
    overrides: dict[str, object] = {}
    if args.law:
        overrides["controller.law"] = args.law
    if args.duration is not None:
        overrides["duration"] = args.duration
    for item in args.set or []:
        if "=" not in item:
            raise ValueError(f"--set {item!r}: expected dotted.path=VALUE")
        k, v = item.split("=", 1)
        overrides[k.strip()] = v.strip()
    return with_overrides(sc, overrides) if overrides else sc


def cmd_presets(args: argparse.Namespace) -> int:
    items = list_presets()
    if args.json:
        print(json.dumps(items, indent=2))
    else:
        for p in items:
            print(f"{p['name']:<26} {p['law']:<4} {p['duration']:>6.0f} s  {p['description']}")
    return 0


def cmd_run(args: argparse.Namespace) -> int:
    try:
        sc = _scenario_from_args(args)
    except UnknownPreset as exc:
        return _fail(str(exc))
    except ValidationError as exc:
        return _fail(["invalid scenario:"] + describe(exc))
    except (ValueError, OSError) as exc:
        return _fail(str(exc))
    sim = Simulation(sc)
    bar = _Progress(sc.duration, args.progress or (sys.stderr.isatty() and sc.duration > 20))
    while not sim.done:
        sim.advance(max(1.0, sc.duration / 100))
        bar.update(sim.t)
    bar.close()
    res = sim.result()
    if args.out:
        res.to_csv(args.out)
    print(
        json.dumps(
            json_safe(
                {
                    "scenario": sc.name,
                    "status": res.status,
                    "end_cause": res.end_cause,
                    "reason": res.reason,
                    "t_end": res.t_end,
                    "metrics": res.metrics,
                    "stats": res.stats,
                }
            ),
            indent=2,
        )
    )
    return 0


def cmd_reproduce(args: argparse.Namespace) -> int:
    from auv_ppc.reproduce import main as reproduce_main  # matplotlib: only for this command

    return reproduce_main(Path(args.out_dir), quick=args.quick)


def settings_from_args(args: argparse.Namespace):  # -> server.settings.Settings
    """Environment (AUV_PPC_*) first, then the command line's --host/--port/--data-dir."""
    from server.settings import Settings

    overrides = {k: getattr(args, k, None) for k in ("host", "port", "data_dir")}
    return Settings(**{k: v for k, v in overrides.items() if v is not None})


def cmd_serve(args: argparse.Namespace) -> int:
    """The service and the dashboard on one port (uvicorn). The web stack is imported only
    for this command, so that ``run`` and ``presets`` start fast."""
    import uvicorn

    from auv_ppc.app import build_app

    try:
        settings = settings_from_args(args)
    except ValidationError as exc:
        for line in describe(exc):
            print(f"auv-ppc serve: {line}", file=sys.stderr)
        return 2
    logging.basicConfig(
        level=settings.log_level.upper(), format="%(asctime)s %(levelname)s %(name)s: %(message)s"
    )
    app = build_app(settings)
    print(
        f"auv-ppc: serving on http://{settings.host}:{settings.port} "
        f"(data in {settings.data_dir}, {settings.workers} workers)",
        file=sys.stderr,
        flush=True,
    )
    uvicorn.run(
        app,
        host=settings.host,
        port=settings.port,
        log_level=settings.log_level,
        ws_max_size=max(4 * settings.max_ws_message_bytes, 1 << 20),
        timeout_graceful_shutdown=5,
    )
    return 0


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="auv-ppc", description=__doc__)
    sub = ap.add_subparsers(dest="command", required=True)

    p = sub.add_parser("presets", help="list the scenarios that ship")
    p.add_argument("--json", action="store_true", help="machine-readable list")
    p.set_defaults(func=cmd_presets)

    p = sub.add_parser("run", help="one headless run: status and metrics as JSON on stdout")
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--preset", help="a preset name (see `auv-ppc presets`)")
    src.add_argument("--scenario", help="a Scenario JSON file")
    p.add_argument("--law", choices=("ppc", "com"), help="override the control law")
    p.add_argument("--duration", type=float, help="override the duration, s")
    p.add_argument(
        "--set",
        action="append",
        metavar="PATH=VALUE",
        help="override any field, e.g. controller.gains.K2=2000 (repeatable)",
    )
    p.add_argument("--out", help="write the recorded series as CSV")
    p.add_argument("--progress", action="store_true", help="progress bar on stderr")
    p.set_defaults(func=cmd_run)

    p = sub.add_parser("reproduce", help="the paper's Table 1 and figures beside ours")
    p.add_argument("--out-dir", default="docs/reproduction", help="where report and figures go")
    p.add_argument("--quick", action="store_true", help="50 s runs instead of 500 s (a smoke check)")
    p.set_defaults(func=cmd_reproduce)

    p = sub.add_parser("serve", help="the dashboard and API on http://127.0.0.1:8000")
    p.add_argument("--host", default=None)
    p.add_argument("--port", type=int, default=None)
    p.add_argument("--data-dir", default=None)
    p.set_defaults(func=cmd_serve)
    return ap


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    code: int = args.func(args)
    return code


if __name__ == "__main__":
    sys.exit(main())
