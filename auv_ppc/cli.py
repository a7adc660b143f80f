"""The ``auv-ppc`` command: presets, headless runs, the reproduction report, the dashboard.

The top of the layers: the commands that only simulate import ``sim_core`` alone; ``serve``
composes the service and the dashboard (:mod:`auv_ppc.app`).
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import re
import socket
import sqlite3
import sys
import textwrap
import time
from pathlib import Path
from typing import IO, TYPE_CHECKING, Any

from pydantic import BaseModel, ValidationError

from sim_core.errors import describe
from sim_core.jsonsafe import json_safe
from sim_core.presets import UnknownPreset, list_presets, load_preset, preset_names, with_overrides
from sim_core.scenario import Scenario
from sim_core.simulate import Simulation

if TYPE_CHECKING:
    from server.model import HealthView
    from server.settings import Settings

DESCRIPTION = """\
Explore the prescribed-performance trajectory-tracking controller of an underactuated AUV:
list the scenarios that ship, run one headless, regenerate the reproduction report, or
serve the dashboard and the run API."""

EPILOG = """\
examples:
  auv-ppc serve                                  # the dashboard: open the URL it prints
  auv-ppc presets                                # the scenarios that ship, one a line
  auv-ppc presets paper-case-1-k2000             # one of them in full
  auv-ppc run --preset demo-sinusoid --duration 60
  auv-ppc run --preset paper-case-1 --set controller.gains.K2=2000 --out run.csv
  auv-ppc presets demo-circle --json > my.json   # a Scenario to edit, then:
  auv-ppc run --scenario my.json --law com
  auv-ppc reproduce --quick --out-dir /tmp/repro # the report's pipeline on 50 s runs
  auv-ppc health                                 # exit 0 once a running serve is ready

`auv-ppc COMMAND --help` describes each command's options."""

LAWS = {"ppc": "the paper's law (32)", "com": "the comparison law (51)"}
#: ``presets``: a preset's line is at most this wide; ``presets NAME`` wraps to WRAP
LIST_WIDTH = 120
WRAP = 88


def _fail(lines: list[str] | str, code: int = 2) -> int:
    for line in [lines] if isinstance(lines, str) else lines:
        print(f"auv-ppc: {line}", file=sys.stderr)
    return code


def _unknown_preset(exc: UnknownPreset) -> int:
    """Exit 2 naming the preset asked for and every one there is, one a line."""
    print(f"auv-ppc: no preset named {exc.args[0]!r}; the presets are:", file=sys.stderr)
    for name in preset_names():
        print(f"  {name}", file=sys.stderr)
    return 2


class _Progress:
    """One progress line on stderr: simulated time / duration, percent, wall time.

    On a terminal the line is redrawn in place, at most every ``REDRAW_S`` of wall time;
    elsewhere (``--progress`` into a file or a pipe) a line is written at each tenth of the
    run, so a log stays short. ``close`` writes the last line with how the run ended.
    """

    REDRAW_S = 0.1  # s of wall time between redraws on a terminal
    BAR = 10  # characters of the bar (a line stays within 80 columns)

    def __init__(self, duration_s: float, enabled: bool, stream: IO[str] | None = None):
        self.duration = duration_s
        self.enabled = enabled
        self.stream = stream if stream is not None else sys.stderr
        self.tty = self.stream.isatty()
        self.t0 = time.perf_counter()
        self._drawn = -1.0  # wall time of the last redraw (terminal)
        self._tenth = -1  # last tenth of the run written (not a terminal)
        self._width = 0

    def _line(self, t: float) -> str:
        frac = min(1.0, t / self.duration) if self.duration else 1.0
        bar = "#" * int(self.BAR * frac)
        wall = time.perf_counter() - self.t0
        return (
            f"[{bar:<{self.BAR}}] t = {t:.1f} / {self.duration:g} s  {100 * frac:3.0f} %  wall {wall:.1f} s"
        )

    def start(self) -> None:
        """The first line, at once: the first chunk may wait for the compiled simulation."""
        if self.enabled:
            self._tenth = 0
            self._write(f"{self._line(0.0)}  loading the simulation...")

    def update(self, t: float) -> None:
        if not self.enabled:
            return
        if self.tty:
            now = time.perf_counter()
            if now - self._drawn >= self.REDRAW_S:
                self._drawn = now
                self._write(self._line(t))
        else:
            tenth = int(10 * t / self.duration) if self.duration else 10
            if self._tenth < tenth < 10:  # the end is close's line
                self._tenth = tenth
                self._write(self._line(t))

    def _write(self, line: str) -> None:
        if self.tty:  # over the last line, blanking what is left of it
            self.stream.write("\r" + line.ljust(self._width))
            self._width = len(line)
        else:
            self.stream.write(line + "\n")
        self.stream.flush()

    def close(self, t: float, status: str) -> None:
        if not self.enabled:
            return
        self._write(f"{self._line(t)}  {status}")
        if self.tty:
            self.stream.write("\n")
            self.stream.flush()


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


# --- presets ------------------------------------------------------------------------------------

#: a parenthetical aside this long or longer is left out of a title
_ASIDE = re.compile(r"\s*\([^()]{20,}\)")


def preset_title(description: str, width: int) -> str:
    """The first sentence of a description, cut at a word to at most ``width`` characters
    (long parenthetical asides left out first, ``...`` where it is cut)."""
    first = re.split(r"(?<=\.)\s", description.strip(), maxsplit=1)[0]
    if len(first) <= width:
        return first
    first = _ASIDE.sub("", first)
    if len(first) <= width:
        return first
    return first[: width - 3].rsplit(" ", 1)[0].rstrip(",;:( ") + "..."


def preset_lines(items: list[dict[str, Any]], width: int = LIST_WIDTH) -> list[str]:
    """One line per preset: name, law, duration, title; none wider than ``width``."""
    name_w = max(len(str(p["name"])) for p in items)
    lines = []
    for p in items:
        head = f"{p['name']:<{name_w}}  {p['law']:<3}  {p['duration']:>4g} s  "
        lines.append(head + preset_title(str(p["description"]), width - len(head)))
    return lines


def _value(v: Any) -> str:
    """A setting as ``--set`` takes it: JSON, floats to 7 significant digits."""
    if isinstance(v, float):
        return f"{v:.7g}"
    if isinstance(v, list | tuple):
        return "[" + ",".join(_value(x) for x in v) + "]"
    return json.dumps(v)


def _flat(data: dict[str, Any], prefix: str = "") -> list[str]:
    """``key=value`` of every leaf, nested keys dotted (the paths ``--set`` takes)."""
    out = []
    for k, v in data.items():
        if isinstance(v, dict):
            out += _flat(v, f"{prefix}{k}.")
        else:
            out.append(f"{prefix}{k}={_value(v)}")
    return out


def preset_details(sc: Scenario) -> list[str]:
    """A preset in full: name, law and duration, its description wrapped to ``WRAP``
    columns, then every setting by section."""
    lines = [f"{sc.name}: {sc.controller.law}, {LAWS[sc.controller.law]}; {sc.duration:g} s", ""]
    lines += textwrap.wrap(sc.description, WRAP) or ["(no description)"]
    lines += ["", "settings (SI units and radians; as `--set SECTION.KEY=VALUE` takes them):"]
    label_w = 2 + max(len(name) for name in Scenario.model_fields)
    for name in Scenario.model_fields:
        if name in ("name", "description"):
            continue
        value = getattr(sc, name)
        items = _flat(value.model_dump(mode="json")) if isinstance(value, BaseModel) else [_value(value)]
        lead = f"  {name:<{label_w}}"
        lines += textwrap.wrap(
            " ".join(items),
            WRAP,
            initial_indent=lead,
            subsequent_indent=" " * len(lead),
            break_long_words=False,
            break_on_hyphens=False,
        )
    lines += ["", f"run it:   auv-ppc run --preset {sc.name}", f"as JSON:  auv-ppc presets {sc.name} --json"]
    return lines


def cmd_presets(args: argparse.Namespace) -> int:
    if args.name:
        try:
            sc = load_preset(args.name)
        except UnknownPreset as exc:
            return _unknown_preset(exc)
        print(sc.model_dump_json(indent=2) if args.json else "\n".join(preset_details(sc)))
        return 0
    items = list_presets()
    print(json.dumps(items, indent=2) if args.json else "\n".join(preset_lines(items)))
    return 0


# --- run ----------------------------------------------------------------------------------------


def cmd_run(args: argparse.Namespace) -> int:
    try:
        sc = _scenario_from_args(args)
    except UnknownPreset as exc:
        return _unknown_preset(exc)
    except ValidationError as exc:
        return _fail(["invalid scenario:"] + describe(exc))
    except (ValueError, OSError) as exc:
        return _fail(str(exc))
    bar = _Progress(sc.duration, sys.stderr.isatty() if args.progress is None else args.progress)
    bar.start()
    sim = Simulation(sc)
    while not sim.done:
        sim.advance(max(1.0, sc.duration / 100))
        bar.update(sim.t)
    res = sim.result()
    bar.close(sim.t, str(res.status))
    if args.out:
        res.to_csv(args.out, sc)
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


# --- serve --------------------------------------------------------------------------------------

#: ``serve``'s console shows warnings and errors only unless asked (--log-level,
#: AUV_PPC_LOG_LEVEL): the URL to open and the workers' readiness are printed apart
CONSOLE_LOG_LEVEL = "warning"


def settings_from_args(args: argparse.Namespace) -> Settings:
    """Environment (AUV_PPC_*) first, then the command line's --host/--port/--data-dir/
    --log-level; the log level is ``warning`` if neither sets it."""
    from server.settings import Settings

    names = ("host", "port", "data_dir", "log_level")
    overrides = {k: v for k in names if (v := getattr(args, k, None)) is not None}
    settings = Settings(**overrides)
    if "log_level" not in settings.model_fields_set:
        settings = settings.model_copy(update={"log_level": CONSOLE_LOG_LEVEL})
    return settings


def _listen(host: str, port: int) -> socket.socket:
    """A socket bound to ``host:port`` (uvicorn listens on it), so the URL printed has the
    real port (``--port 0``) and a port in use fails at once, before the workers start."""
    family = socket.AF_INET6 if ":" in host else socket.AF_INET
    sock = socket.socket(family, socket.SOCK_STREAM)
    try:
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        sock.bind((host, port))
    except OSError:
        sock.close()
        raise
    return sock


def open_url(host: str, port: int) -> str:
    """The URL a browser on this machine opens (all interfaces: the loopback one)."""
    if host in ("", "0.0.0.0"):
        host = "127.0.0.1"
    elif host == "::":
        host = "::1"
    return f"http://[{host}]:{port}/" if ":" in host else f"http://{host}:{port}/"


def _say(line: str) -> None:
    print(f"auv-ppc: {line}", file=sys.stderr, flush=True)


def _announce_ready(health: HealthView) -> None:
    w = health.workers
    after = "" if w.ready_after_s is None else f" after {w.ready_after_s:.1f} s"
    _say(f"workers ready ({w.ready} of {w.size}){after}")


def cmd_serve(args: argparse.Namespace) -> int:
    """The service and the dashboard on one port (uvicorn). The web stack is imported only
    for this command, so that ``run`` and ``presets`` start fast."""
    try:
        settings = settings_from_args(args)
    except ValidationError as exc:
        return _fail([f"serve: {line}" for line in describe(exc)])
    from server.storage import DatabaseDamaged, check_database

    try:  # before anything starts, so that a bad file is one line and an exit, not a traceback
        warning = check_database(settings.database_path)
    except DatabaseDamaged as exc:
        return _fail(f"serve: {exc}", 1)
    except sqlite3.Error as exc:
        return _fail(f"serve: cannot read the run database {settings.database_path}: {exc}", 1)
    if warning:
        _say(f"warning: {warning}")
    from server.pool import start_forkserver

    start_forkserver()  # the workers' warm parent loads the simulation while the web stack imports
    import uvicorn

    from auv_ppc.app import build_app

    logging.basicConfig(
        level=settings.log_level.upper(), format="%(asctime)s %(levelname)s %(name)s: %(message)s"
    )
    try:
        sock = _listen(settings.host, settings.port)
    except OSError as exc:
        return _fail(f"serve: cannot listen on {settings.host}:{settings.port}: {exc.strerror or exc}", 1)
    port = sock.getsockname()[1]
    app = build_app(settings, on_ready=_announce_ready)
    everywhere = " on every interface" if settings.host in ("", "0.0.0.0", "::") else ""
    _say(
        f"open {open_url(settings.host, port)}{everywhere}  "
        f"(data in {settings.data_dir}; {settings.workers} workers warming up)"
    )
    config = uvicorn.Config(
        app,
        host=settings.host,
        port=port,
        log_level=settings.log_level,
        ws_max_size=max(4 * settings.max_ws_message_bytes, 1 << 20),
        timeout_graceful_shutdown=5,
    )
    server = uvicorn.Server(config)
    try:
        server.run(sockets=[sock])
    except KeyboardInterrupt:  # uvicorn re-raises the Ctrl-C it shut down on
        pass
    finally:
        sock.close()
    if not server.started:
        return 3  # uvicorn's exit code for a failed startup; it logged why
    _say("stopped")
    return 0


# --- health -------------------------------------------------------------------------------------


def fetch_health(url: str, timeout: float) -> dict[str, Any]:
    """``GET url`` as JSON (urllib: the check imports nothing of the service)."""
    import urllib.request

    with urllib.request.urlopen(url, timeout=timeout) as response:
        data = json.load(response)
    if not isinstance(data, dict):
        raise ValueError("the answer is not a JSON object")
    return data


def cmd_health(args: argparse.Namespace) -> int:
    """Exit 0 only when a running service says every worker is ready (the image's
    HEALTHCHECK); 1 while they warm up, when one is being replaced, or when nothing answers."""
    port = args.port if args.port is not None else int(os.environ.get("AUV_PPC_PORT") or 8000)
    url = args.url or f"{open_url(args.host, port)}api/health"
    try:
        health = fetch_health(url, args.timeout)
    except (OSError, ValueError) as exc:  # refused, timed out, HTTP error, not JSON
        print(f"auv-ppc: health: {url}: {exc}", file=sys.stderr)
        return 1
    workers = health.get("workers") or {}
    line = f"{health.get('status')}: {workers.get('ready')} of {workers.get('size')} workers ready"
    ready = health.get("ready") is True
    print(line, file=sys.stdout if ready else sys.stderr)
    return 0 if ready else 1


# --- the parser ---------------------------------------------------------------------------------


class _Help(argparse.RawDescriptionHelpFormatter):
    """Descriptions and the examples as written; option help in a column wide enough for
    every command name and most options."""

    def __init__(self, prog: str):
        super().__init__(prog, max_help_position=30)


def build_parser() -> argparse.ArgumentParser:
    from server.settings import Settings, default_data_dir

    fields = Settings.model_fields
    ap = argparse.ArgumentParser(
        prog="auv-ppc", description=DESCRIPTION, epilog=EPILOG, formatter_class=_Help
    )
    sub = ap.add_subparsers(dest="command", required=True, metavar="COMMAND")

    p = sub.add_parser(
        "presets",
        formatter_class=_Help,
        help="list the scenarios that ship, or show one in full",
        description=(
            "Without NAME: one line per preset (name, law, duration in simulated s, the first "
            "sentence of its description). With NAME: its whole description and every setting."
        ),
    )
    p.add_argument(
        "name",
        nargs="?",
        metavar="NAME",
        help="a preset to show in full (default: list them all)",
    )
    p.add_argument(
        "--json",
        action="store_true",
        help=(
            "JSON instead: the list (name, law, duration, description), or with NAME the full "
            "Scenario, which `run --scenario` reads (default: text)"
        ),
    )
    p.set_defaults(func=cmd_presets)

    p = sub.add_parser(
        "run",
        formatter_class=_Help,
        help="one headless run: status and metrics as JSON on stdout",
        description=(
            "Simulate one scenario in this process and print its status (finished, or "
            "diverged with the signal that failed and when), end_cause and metrics as JSON "
            "on stdout. Exit code 0 whatever the status; 2 for a bad scenario."
        ),
    )
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument(
        "--preset",
        metavar="NAME",
        help="start from a preset (names: `auv-ppc presets`); this or --scenario is required",
    )
    src.add_argument(
        "--scenario",
        metavar="FILE",
        help=(
            "start from a Scenario JSON file (write one with `auv-ppc presets NAME --json`); "
            "this or --preset is required"
        ),
    )
    p.add_argument(
        "--law",
        choices=tuple(LAWS),
        help="control law: ppc, the paper's (32); com, the comparison law (51) (default: the scenario's)",
    )
    p.add_argument(
        "--duration",
        type=float,
        metavar="SECONDS",
        help="simulated time to run, s (default: the scenario's; 500 for the paper's cases)",
    )
    p.add_argument(
        "--set",
        action="append",
        metavar="PATH=VALUE",
        help=(
            "override any Scenario field by its dotted path, in SI units and radians, e.g. "
            "controller.gains.K2=2000 or disturbance.kind=none; a bad value is refused with the "
            "field's name and range; repeatable (default: none)"
        ),
    )
    p.add_argument(
        "--out",
        metavar="FILE",
        help=(
            "also write the recorded series as CSV: t and 28 signals (the README lists them), "
            "SI units and radians, record_rate rows per simulated s (default: not written)"
        ),
    )
    p.add_argument(
        "--progress",
        action=argparse.BooleanOptionalAction,
        default=None,
        help=(
            "a progress line on stderr: simulated time / duration, percent, wall time; stdout "
            "keeps only the JSON (default: on when stderr is a terminal)"
        ),
    )
    p.set_defaults(func=cmd_run)

    p = sub.add_parser(
        "reproduce",
        formatter_class=_Help,
        help="the paper's Table 1 and figures beside ours",
        description=(
            "Run the paper's cases with both laws (as printed and with the smallest working "
            "change) and a study around that change, in parallel, and write reproduction.md "
            "and PNG figures. The full report takes 500 s runs: expect a long wait."
        ),
    )
    p.add_argument(
        "--out-dir",
        default="docs/reproduction",
        metavar="DIR",
        help="where reproduction.md and its figures are written (default: %(default)s)",
    )
    p.add_argument(
        "--quick",
        action="store_true",
        help=(
            "50 s runs instead of 500 s: checks the pipeline; its numbers are not the report's (default: off)"
        ),
    )
    p.set_defaults(func=cmd_reproduce)

    p = sub.add_parser(
        "serve",
        formatter_class=_Help,
        help="the dashboard and the run API on one port; prints the URL to open",
        description=(
            "Serve the dashboard and the run API (OpenAPI page at /docs) on one port. Prints the "
            "URL to open, then a line once the worker processes (one per core, AUV_PPC_WORKERS) "
            "have compiled the simulation and take runs; Ctrl-C stops it and saves the live runs. "
            "Every setting is also an environment variable AUV_PPC_<NAME> (README, 'Settings'); "
            "these options override theirs."
        ),
    )
    p.add_argument(
        "--host",
        default=None,
        help=f"interface to listen on; 0.0.0.0 for every one (default: {fields['host'].default})",
    )
    p.add_argument(
        "--port",
        type=int,
        default=None,
        help=f"TCP port; 0 for any free one (default: {fields['port'].default})",
    )
    p.add_argument(
        "--data-dir",
        default=None,
        metavar="DIR",
        help=f"directory of the run database runs.sqlite3 (default: {default_data_dir()})",
    )
    p.add_argument(
        "--log-level",
        default=None,
        choices=("critical", "error", "warning", "info", "debug"),
        help=(
            "what the console logs besides the URL and the readiness line: warning, problems "
            "only; info, also every worker, request and run (default: "
            f"{CONSOLE_LOG_LEVEL})"
        ),
    )
    p.set_defaults(func=cmd_serve)

    p = sub.add_parser(
        "health",
        formatter_class=_Help,
        help="exit 0 only if a running service's workers are all ready (a container health check)",
        description=(
            "Ask a running `auv-ppc serve` for /api/health and print its status and how many "
            'workers are ready. Exit 0 only when it answers "ready": true (every worker '
            "has compiled the simulation and takes runs); 1 while they warm up, while a dead "
            "worker's replacement does, or when nothing answers. /api/health needs no token."
        ),
    )
    p.add_argument(
        "--host",
        default="127.0.0.1",
        help="where the service listens (default: %(default)s)",
    )
    p.add_argument(
        "--port",
        type=int,
        default=None,
        help="its port (default: AUV_PPC_PORT if set, else 8000)",
    )
    p.add_argument(
        "--url",
        default=None,
        help="the health URL in full, instead of --host and --port (default: http://HOST:PORT/api/health)",
    )
    p.add_argument(
        "--timeout",
        type=float,
        default=5.0,
        metavar="SECONDS",
        help="how long to wait for the answer (default: %(default)s)",
    )
    p.set_defaults(func=cmd_health)
    return ap


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        code: int = args.func(args)
    except BrokenPipeError:  # `auv-ppc presets | head`: the reader has what it wanted
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())  # no error at exit
        return 1
    return code


if __name__ == "__main__":
    sys.exit(main())
