"""The ``auv-ppc`` command: presets, headless runs, studies, the reproduction report, the dashboard.

The top of the layers: the commands that only simulate import ``sim_core`` alone; ``study``
imports :mod:`studies` (and Dask, for ``--scheduler``) inside its functions; ``serve``
composes the service and the dashboard (:mod:`auv_ppc.app`).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import logging
import math
import os
import re
import shlex
import signal
import socket
import sqlite3
import sys
import textwrap
import time
from collections.abc import Callable
from pathlib import Path
from typing import IO, TYPE_CHECKING, Any

from pydantic import BaseModel, ValidationError

from sim_core.errors import describe
from sim_core.jsonsafe import json_safe
from sim_core.presets import UnknownPreset, list_presets, load_preset, preset_names, with_overrides
from sim_core.scenario import Scenario
from sim_core.simulate import Simulation, chunk_seconds

if TYPE_CHECKING:
    from auv_ppc.report import Plan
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
  auv-ppc study run spec.json --out results.csv  # a sweep or Monte Carlo study (README "Studies")
  auv-ppc study show ID                          # its summary: fraction held of those run, refused, KPIs
  auv-ppc study list                             # the stored studies (study show: the newest)
  auv-ppc study delete ID                        # an ended study and its samples
  auv-ppc study worst spec.json --budget 200     # its worst case: CMA-ES beside random sampling
  auv-ppc study sobol spec.json --n 256          # which axis matters: Sobol indices with intervals
  auv-ppc study boundary spec.json --axis PATH   # the largest perturbation along it that holds
  auv-ppc tune tune.json --out best.json         # gains: best objective, funnels held, inputs limited
  auv-ppc reproduce --quick --out-dir /tmp/repro # the report's pipeline on 50 s runs
  auv-ppc robustness --quick --out-dir /tmp/rob  # the robustness report's pipeline, small
  auv-ppc user add alice --users users.txt       # her own token (printed once), for serve --users
  auv-ppc health                                 # exit 0 once a running serve is ready
  auv-ppc runs list                              # the stored runs; runs show/delete ID, runs rename ID LABEL
  auv-ppc animate --run ID --from 0 --to 60 -o run.mp4  # a run as a video (.webm, .gif)
  auv-ppc replay-html RUN_ID -o run.html         # its 3D scene, replayed offline from one file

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
        sim.advance(chunk_seconds(sc.duration))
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


def _report_engine_args(args: argparse.Namespace) -> dict[str, Any]:
    """The study database and engine of ``reproduce`` and ``robustness`` (as ``study run``'s)."""
    from studies.engines import SCHEDULER_ENV

    return {
        "store_path": study_db_path(args),
        "workers": args.workers,
        "scheduler": args.scheduler or os.environ.get(SCHEDULER_ENV),
    }


def _report(plan: Plan[Any], args: argparse.Namespace) -> int:
    """Run a report (``reproduce``, ``robustness``) as its command's options say."""
    from auv_ppc.report import run_report

    return run_report(
        plan, Path(args.out_dir), quick=args.quick, duration=args.duration, **_report_engine_args(args)
    )


def cmd_reproduce(args: argparse.Namespace) -> int:
    from auv_ppc.reproduce import plan  # matplotlib: only for this command

    return _report(plan, args)


def cmd_robustness(args: argparse.Namespace) -> int:
    from auv_ppc.robustness import plan  # matplotlib: only for this command

    return _report(plan, args)


# --- study --------------------------------------------------------------------------------------

#: the study database's file name in the data directory (beside the run service's runs.sqlite3)
STUDY_DB = "studies.sqlite3"


def study_db_path(args: argparse.Namespace) -> Path:
    """``--data-dir``, else ``AUV_PPC_DATA_DIR``, else the run service's default data
    directory, with ``studies.sqlite3`` in it."""
    if getattr(args, "data_dir", None):
        return Path(args.data_dir) / STUDY_DB
    from server.settings import default_data_dir

    return Path(os.environ.get("AUV_PPC_DATA_DIR") or default_data_dir()) / STUDY_DB


class _StudyProgress:
    """Samples done / total on stderr: a bar redrawn in place on a terminal, else a line at
    each tenth of the study (and the first and last), so a log stays short."""

    REDRAW_S = 0.2  # s of wall time between redraws on a terminal
    BAR = 20

    def __init__(self, stream: IO[str] | None = None, unit: str = "samples"):
        self.stream = stream if stream is not None else sys.stderr
        self.unit = unit  # what is counted: "samples" of a study, "frames" of a video
        self.tty = self.stream.isatty()
        self.t0 = time.perf_counter()
        self.first = 0  # samples stored before this run
        self._drawn = -1.0
        self._tenth = -1
        self._width = 0

    def start(self, stored: int, total: int) -> None:
        self.first = stored
        self.t0 = time.perf_counter()
        self.update(stored, total, force=True)

    def _line(self, done: int, total: int) -> str:
        frac = done / total if total else 1.0
        wall = time.perf_counter() - self.t0
        ran = done - self.first
        eta = f"  eta {wall / ran * (total - done):.0f} s" if 0 < ran and done < total else ""
        bar = "#" * int(self.BAR * frac)
        return (
            f"[{bar:<{self.BAR}}] {done} / {total} {self.unit}  {100 * frac:3.0f} %  wall {wall:.1f} s{eta}"
        )

    def update(self, done: int, total: int, force: bool = False) -> None:
        if self.tty:
            now = time.perf_counter()
            if force or done == total or now - self._drawn >= self.REDRAW_S:
                self._drawn = now
                line = self._line(done, total)
                self.stream.write("\r" + line.ljust(self._width))
                self._width = len(line)
                if done == total:
                    self.stream.write("\n")
        else:
            tenth = 10 * done // total if total else 10
            if force or tenth > self._tenth:
                self._tenth = tenth
                self.stream.write(self._line(done, total) + "\n")
        self.stream.flush()

    def close(self) -> None:
        if self.tty and self._width:
            self.stream.write("\n")
            self.stream.flush()
            self._width = 0


def _read_study(path: str) -> Any:
    """The Study in the file ``path``; raises ValidationError or OSError."""
    from studies.spec import load_study

    return load_study(Path(path).read_text())


def _open_engine(args: argparse.Namespace, command: str) -> tuple[Any, str] | int:
    """The study engine ``study run``'s options ask for (``--workers``, ``--scheduler`` or
    AUV_PPC_DASK_SCHEDULER), not yet started, and where it runs; or the exit code of a
    failure to reach it, said as ``command``'s."""
    from studies.engines import SCHEDULER_ENV, engine_for

    scheduler = args.scheduler or os.environ.get(SCHEDULER_ENV)
    try:
        engine = engine_for(args.workers, scheduler)
    except OSError as exc:  # no scheduler answered in time
        return _fail(f"{command}: cannot reach the Dask scheduler {scheduler}: {exc}", 1)
    except RuntimeError as exc:  # its workers run other code
        return _fail(f"{command}: {exc}", 1)
    return engine, f"the Dask cluster at {scheduler}" if scheduler else "this machine"


def _sigterm_as_interrupt(signum: int, frame: object) -> None:  # a container stopped: as Ctrl-C
    raise KeyboardInterrupt


def cmd_study_run(args: argparse.Namespace) -> int:
    from studies.runner import run_study, summary, write_results_csv
    from studies.store import StudyStore, UnknownStudy

    if (args.spec is None) == (args.resume is None):
        return _fail("study run: give SPEC.json or --resume ID (one of them)")
    db = study_db_path(args)
    try:
        store = StudyStore(db)
    except (OSError, sqlite3.Error) as exc:
        return _fail(f"study run: cannot open the study database {db}: {exc}", 1)
    with store:
        try:
            study = _read_study(args.spec) if args.spec else store.study(args.resume)
        except ValidationError as exc:
            return _fail(["invalid study:"] + describe(exc))
        except UnknownStudy as exc:
            return _fail(f"study run: {exc} in {db}")
        except OSError as exc:
            return _fail(f"study run: {exc}")
        got = _open_engine(args, "study run")
        if isinstance(got, int):
            return got
        engine, where = got
        bar = _StudyProgress()

        def on_start(sid: str, stored: int, total: int) -> None:
            print(sid, flush=True)  # the id first: `study show`, `study sample` and --resume take it
            again = f", {stored} stored already" if stored else ""
            _say(f"study {sid}: {total} samples{again}; {engine.workers} workers on {where}; results in {db}")
            if args.progress:
                bar.start(stored, total)

        def on_sample(index: int, values: Any, kpis: Any, stored: int, total: int) -> None:
            if args.progress:
                bar.update(stored, total)

        signal.signal(signal.SIGTERM, _sigterm_as_interrupt)
        try:
            sid = run_study(study, store, engine, on_sample=on_sample, on_start=on_start)
        except KeyboardInterrupt:
            bar.close()
            info = store.info(study.id)
            _say(
                f"study {study.id} interrupted: {info['done']} of {info['n_samples']} samples stored; "
                f"`auv-ppc study run --resume {study.id}` runs the rest"
            )
            return 130
        finally:
            bar.close()
            engine.close()
        if args.out:
            write_results_csv(args.out, store, sid)
        print(json.dumps(json_safe(summary(store, sid)), indent=2))
    return 0


def cmd_study_show(args: argparse.Namespace) -> int:
    from studies.runner import summary, write_results_csv
    from studies.store import StudyStore, UnknownStudy

    db = study_db_path(args)
    if not db.exists():
        return _fail(f"study show: no study database at {db}")
    with StudyStore(db) as store:
        study_id = args.id or next(reversed(store.ids()), None)  # ids are oldest first
        if study_id is None:
            return _fail(f"study show: no study stored in {db}")
        try:
            info = summary(store, study_id)
        except UnknownStudy as exc:
            return _fail(f"study show: {exc} in {db}")
        if args.out:
            write_results_csv(args.out, store, study_id)
        print(json.dumps(json_safe(info), indent=2))
    return 0


def cmd_study_list(args: argparse.Namespace) -> int:
    from studies.store import StudyStore

    db = study_db_path(args)
    if not db.exists():
        return _fail(f"study list: no study database at {db}")
    with StudyStore(db) as store:
        infos = [store.info(i) for i in reversed(store.ids())]
        for info in infos:
            spec = json.loads(info["spec"])
            base = (spec.get("base") or {}).get("preset") or "a scenario file"
            what = f"{spec.get('kind', '?')} on {base}"
            stored = f"{info['done']} of {info['n_samples']}"
            print(f"{info['id']}  {info['created'][:19]}  {info['status']}  {stored}  {what}")
    _say(f"{len(infos)} study(ies) in {db}, the newest first")
    return 0


def cmd_study_delete(args: argparse.Namespace) -> int:
    from studies.store import StudyStore

    db = study_db_path(args)
    if not db.exists():
        return _fail(f"study delete: no study database at {db}")
    failed = 0
    with StudyStore(db) as store:
        known = set(store.ids())
        for study_id in args.ids:
            if study_id not in known:
                _say(f"study delete: no study with id {study_id!r}")
                failed += 1
                continue
            status = store.info(study_id)["status"]
            if status == "running":
                _say(
                    f"study delete: study {study_id} is running: cancel it first (a server that is "
                    "not running marks it interrupted at its next start)"
                )
                failed += 1
                continue
            store.delete(study_id)
            _forget_served_study(db, study_id)
            _say(f"deleted study {study_id} ({status}) and its samples")
    return 1 if failed else 0


def _forget_served_study(db: Path, study_id: str) -> None:
    """A server's record of the study (its control token's hash, its client), if a server
    ran it: the same file holds the server's tables once one has used it."""
    from server.studies.store import ServerStore

    with contextlib.suppress(sqlite3.OperationalError):  # no server table: none ran here
        ServerStore(db).forget_study(study_id)


def run_command(study: Any, values: dict[str, Any]) -> str | None:
    """The `auv-ppc run` command line that runs a sample of a preset-based study."""
    if study.base.preset is None:
        return None
    sets = {**study.base.set, **values}
    parts = ["auv-ppc", "run", "--preset", study.base.preset]
    for path, value in sets.items():
        parts += ["--set", f"{path}={json.dumps(value)}"]
    return " ".join(parts)


def cmd_study_sample(args: argparse.Namespace) -> int:
    from studies.kpis import reproducible, sample_kpis
    from studies.runner import rerun_sample
    from studies.store import StudyStore, UnknownStudy

    db = study_db_path(args)
    if not db.exists():
        return _fail(f"study sample: no study database at {db}")
    with StudyStore(db) as store:
        try:
            study = store.study(args.id)
        except UnknownStudy as exc:
            return _fail(f"study sample: {exc} in {db}")
        if not 0 <= args.index < study.n_samples:
            return _fail(f"study sample: INDEX must be within 0..{study.n_samples - 1} (got {args.index})")
        stored = store.sample(args.id, args.index)
    values = study.values(args.index)
    res = rerun_sample(study, args.index)
    if args.out:
        res.to_csv(args.out)
    kpis = sample_kpis(res)
    report = {
        "study": args.id,
        "sample": args.index,
        "values": values,
        "status": res.status,
        "end_cause": res.end_cause,
        "reason": res.reason,
        "kpis": kpis,
        # every KPI but the wall time, compared with the one the study stored (None: not stored)
        "matches_stored": None if stored is None else reproducible(stored[1]) == reproducible(kpis),
        "run_command": run_command(study, values),
    }
    print(json.dumps(json_safe(report), indent=2))
    return 0


def _worst_json(point: Any, study_id: str, args: argparse.Namespace) -> dict[str, Any]:
    """A search's worst point for the summary: its values, outcome, KPIs, and the commands that
    replay it (`study sample` on its stored one-sample study, `run` with its values)."""
    from studies.kpis import outcome

    where = f" --data-dir {shlex.quote(args.data_dir)}" if args.data_dir else ""
    return {
        "run": point.evaluation,
        "values": point.values,
        "outcome": outcome(point.kpis),
        "min_funnel_margin": point.kpis.get("min_funnel_margin"),
        "kpis": point.kpis,
        "study": study_id,
        "sample": 0,
        "replay": f"auv-ppc study sample {study_id} 0 --out worst.csv{where}",
        "run_command": run_command(point.study, point.values),
    }


def cmd_study_worst(args: argparse.Namespace) -> int:
    from studies.kpis import outcome
    from studies.store import StudyStore
    from studies.worst import MAX_BUDGET, METHODS, check_budget, find_worst, on_engine, search_box

    try:
        check_budget(args.budget)
    except ValueError as exc:
        return _fail(f"study worst: --budget: {exc}")
    if args.seed is not None and not 0 <= args.seed < 2**63:
        return _fail(f"study worst: --seed: must be within 0..{2**63 - 1} (got {args.seed})")
    try:
        study = _read_study(args.spec)
        box = search_box(study)
    except ValidationError as exc:
        return _fail(["invalid study for a worst-case search:"] + describe(exc))
    except OSError as exc:
        return _fail(f"study worst: {exc}")
    db = study_db_path(args)
    got = _open_engine(args, "study worst")
    if isinstance(got, int):
        return got
    engine, where = got
    seed = study.seed if args.seed is None else args.seed
    _say(
        f"study worst: the least min_funnel_margin over the box of {', '.join(box.ranges)}, by "
        f"CMA-ES and by random sampling, {args.budget} runs each (of at most {MAX_BUDGET}) and the "
        f"box's centre; seed {seed}; {engine.workers} workers on {where}"
    )
    bar = _StudyProgress(unit="runs")

    def on_progress(done: int, total: int) -> None:
        if args.progress:
            bar.update(done, total)

    signal.signal(signal.SIGTERM, _sigterm_as_interrupt)
    try:
        if args.progress:
            bar.start(0, 1 + 2 * args.budget)
        engine.start()
        found = find_worst(study, args.budget, on_engine(engine), seed=seed, on_progress=on_progress)
    except KeyboardInterrupt:
        engine.terminate()
        bar.close()
        _say("study worst interrupted: nothing stored (a search is stored once it ends)")
        return 130
    finally:
        bar.close()
        engine.close()
    try:
        store = StudyStore(db)
    except (OSError, sqlite3.Error) as exc:
        return _fail(f"study worst: cannot open the study database {db}: {exc}", 1)
    from studies.worst import store_worst

    report: dict[str, Any] = {
        "spec": args.spec,
        "objective": "min_funnel_margin",
        "budget": args.budget,
        "seed": seed,
        "box": {p: list(r) for p, r in box.ranges.items()},
        "fixed": box.fixed,
        "centre": {
            "values": found.centre.values,
            "outcome": outcome(found.centre.kpis),
            "min_funnel_margin": found.centre.kpis.get("min_funnel_margin"),
        },
    }
    with store:
        for method in METHODS:
            search = found.searches[method]
            worst = search.worst
            report[method] = {
                "method": search.description,
                "runs": search.evaluations,
                "held": search.held,
                "not_held": search.not_held,
                "refused": search.refused,
                "restarts": search.restarts,
                "wall_s": search.wall_s,
                "worst": None if worst is None else _worst_json(worst, store_worst(store, worst), args),
            }
    scores = {m: found.searches[m].worst for m in METHODS}
    ranked = {m: rank for m, p in scores.items() if p is not None and (rank := p.score) is not None}
    report["lower"] = (
        None
        if not ranked
        else "equal"
        if len(set(ranked.values())) == 1 and len(ranked) == len(METHODS)
        else min(ranked, key=lambda m: ranked[m])
    )
    report["database"] = str(db)
    for method in METHODS:
        w = report[method]["worst"]
        name = "CMA-ES" if method == "cma_es" else "random"
        if w is None:
            _say(f"{name}: every run refused (its start outside the funnel): no worst case")
        else:
            at = ", ".join(
                f"{p} = {v:.6g}" if isinstance(v, float) else f"{p} = {v}" for p, v in w["values"].items()
            )
            _say(
                f"{name}: worst min_funnel_margin {w['min_funnel_margin']:.6g} ({w['outcome']}, "
                f"{w['kpis']['end_cause']}) at {at}; replay: {w['replay']}"
            )
    print(json.dumps(json_safe(report), indent=2))
    if not ranked:
        return _fail("study worst: every run of both searches was refused: no worst case", 1)
    return 0


# --- study sobol, study boundary: which perturbation matters -----------------------------------


def _bar_callbacks(args: argparse.Namespace, bar: _StudyProgress) -> dict[str, Any]:
    def on_start(sid: str, stored: int, total: int) -> None:
        if args.progress:
            bar.start(stored, total)

    def on_sample(index: int, values: Any, kpis: Any, stored: int, total: int) -> None:
        if args.progress:
            bar.update(stored, total)

    return {"on_start": on_start, "on_sample": on_sample}


def cmd_study_sobol(args: argparse.Namespace) -> int:
    from studies.sensitivity import (
        SENSITIVITY_DB,
        SensitivityError,
        indices_rows,
        refused_points,
        run_sobol,
        sobol_design,
    )
    from studies.store import StudyStore

    try:
        study = _read_study(args.spec)
        seed = study.seed if args.seed is None else args.seed
        design = sobol_design(study, args.n, seed)
    except ValidationError as exc:
        return _fail(["invalid study:"] + describe(exc))
    except (OSError, SensitivityError) as exc:
        return _fail(f"study sobol: {exc}")
    refusal = refused_points(design)  # before anything is stored
    if refusal is not None:
        return _fail(f"study sobol: {refusal}")
    db = study_db_path(args).with_name(SENSITIVITY_DB)
    try:
        store = StudyStore(db)
    except (OSError, sqlite3.Error) as exc:
        return _fail(f"study sobol: cannot open the sensitivity database {db}: {exc}", 1)
    with store:
        t0 = time.perf_counter()
        got = _open_engine(args, "study sobol")
        if isinstance(got, int):
            return got
        engine, where = got
        engine.start()  # one pool for every probe of a boundary, and ready before the design runs
        ready_s = time.perf_counter() - t0
        _say(
            f"study sobol: N = {args.n} over {len(design.columns)} axes, {design.n_samples} samples "
            f"(seed {seed}); {engine.workers} workers on {where}; results in {db}"
        )
        bar = _StudyProgress()
        old = signal.signal(signal.SIGTERM, _sigterm_as_interrupt)
        try:
            result = run_sobol(design, args.n, seed, store, engine, **_bar_callbacks(args, bar))
        except KeyboardInterrupt:
            _say(f"study sobol interrupted: {store.count(design.id)} of {design.n_samples} samples stored")
            return 130
        finally:
            signal.signal(signal.SIGTERM, old)
            bar.close()
            engine.close()
    result["engine_start_s"] = ready_s
    print("\n".join(indices_rows(result)), file=sys.stderr)
    print(
        f"{result['samples']} samples ({result['ran_now']} run now) in {result['wall_s']:.1f} s, the "
        f"engine ready in {ready_s:.1f} s before",
        file=sys.stderr,
    )
    print(json.dumps(json_safe(result), indent=2))
    return 0


def cmd_study_boundary(args: argparse.Namespace) -> int:
    from studies.sensitivity import (
        Probe,
        SensitivityError,
        plan_boundary,
        probe_rows,
        run_boundary,
        varies_otherwise,
    )
    from studies.store import StudyStore

    try:
        study = _read_study(args.spec)
        plan = plan_boundary(study, args.axis, args.samples, args.tol)
    except ValidationError as exc:
        return _fail(["invalid study:"] + describe(exc))
    except (OSError, SensitivityError) as exc:
        return _fail(f"study boundary: {exc}")
    db = study_db_path(args)
    try:
        store = StudyStore(db)
    except (OSError, sqlite3.Error) as exc:
        return _fail(f"study boundary: cannot open the study database {db}: {exc}", 1)
    with store:
        got = _open_engine(args, "study boundary")
        if isinstance(got, int):
            return got
        engine, where = got
        engine.start()  # one pool for every probe of a boundary, and ready before the design runs
        _say(
            f"study boundary: {plan.axis} from {plan.nominal:g} by up to {plan.delta_max:g} within "
            f"[{plan.lo:g}, {plan.hi:g}], to {plan.tol:g}; {plan.samples} samples a probe; "
            f"{engine.workers} workers on {where}; probes stored in {db}"
        )
        if not varies_otherwise(study, plan.axis):
            _say("study boundary: nothing else varies, so a probe's samples at one value repeat one run")
        bar = _StudyProgress()

        def on_probe(p: Any) -> None:
            bar.close()
            verdict = "holds" if p.passes else "fails"
            _say(
                f"delta {p.delta:.6g}: held {p.held} of {p.ran} run ({p.refused} refused), Wilson lower "
                f"bound {p.lower:.3f}: {verdict} (study {p.study})"
            )

        old = signal.signal(signal.SIGTERM, _sigterm_as_interrupt)
        try:
            result = run_boundary(study, plan, store, engine, on_probe=on_probe, **_bar_callbacks(args, bar))
        except KeyboardInterrupt:
            _say("study boundary interrupted: the probes run so far are stored (run it again to resume)")
            return 130
        finally:
            signal.signal(signal.SIGTERM, old)
            bar.close()
            engine.close()
    print("\n".join(probe_rows(Probe(**p) for p in result["probes"])), file=sys.stderr)
    if result["status"] == "bracketed":
        lo, hi = result["interval"]
        print(
            f"boundary of {plan.axis}: a perturbation of {lo:.6g} from {plan.nominal:g} holds, "
            f"{hi:.6g} fails (interval [{lo:.6g}, {hi:.6g}])",
            file=sys.stderr,
        )
    elif result["status"] == "holds_over_range":
        print(
            f"boundary of {plan.axis}: beyond its range: a perturbation of {plan.delta_max:.6g} holds",
            file=sys.stderr,
        )
    else:
        print(
            f"boundary of {plan.axis}: none: the nominal value {plan.nominal:g} fails already",
            file=sys.stderr,
        )
    print(json.dumps(json_safe(result), indent=2))
    return 0


def cmd_tune(args: argparse.Namespace) -> int:
    from studies.engines import cpu_count
    from studies.tune import TuneSpec, best_scenario, tune

    try:
        spec = TuneSpec.model_validate_json(Path(args.spec).read_text())
        if args.trials is not None:
            spec = TuneSpec.model_validate({**spec.model_dump(), "trials": args.trials})
    except ValidationError as exc:
        return _fail(["invalid tuning spec:"] + describe(exc))
    except OSError as exc:
        return _fail(f"tune: {exc}")
    workers = args.workers or min(cpu_count(), len(spec.scenarios))
    _say(
        f"tune: {spec.trials} trials of {len(spec.scenarios)} scenario(s), {len(spec.params)} "
        f"parameter(s), objective {spec.objective}; {workers} worker(s)"
    )

    def on_trial(
        n: int, params: dict[str, float], value: float, feasible: bool, best: float | None, why: str | None
    ) -> None:
        if args.progress:
            ok = "feasible" if feasible else f"infeasible: {why}"
            so_far = "none feasible yet" if best is None else f"best {best:.6g}"
            _say(f"trial {n + 1}/{spec.trials}: {spec.objective} {value:.6g} ({ok}); {so_far}")

    result = tune(spec, workers=workers, on_trial=on_trial)
    best = result["best"]
    report: dict[str, Any] = {
        "objective": spec.objective,
        "trials": len(result["trials"]),
        "feasible": sum(t["feasible"] for t in result["trials"]),
        "best": best,
    }
    if best is not None and args.out:
        sc = best_scenario(spec, best["params"], best["objective"])
        Path(args.out).write_text(sc.model_dump_json(indent=2) + "\n")
        report["out"] = args.out
        report["run_command"] = f"auv-ppc run --scenario {args.out}"
    print(json.dumps(json_safe(report), indent=2))
    if best is None:
        return _fail("tune: no trial was feasible (every funnel held, inputs within the limits)", 1)
    return 0


# --- serve --------------------------------------------------------------------------------------

#: ``serve``'s console shows warnings and errors only unless asked (--log-level,
#: AUV_PPC_LOG_LEVEL): the URL to open and the workers' readiness are printed apart
CONSOLE_LOG_LEVEL = "warning"


def settings_from_args(args: argparse.Namespace) -> Settings:
    """Environment (AUV_PPC_*) first, then the command line's --host/--port/--data-dir/
    --log-level/--token/--admin-token/--users/--allowed-host/--allowed-origin/--demo-mode;
    the log level is ``warning`` if neither sets it."""
    from server.settings import Settings

    names = (
        "host",
        "port",
        "data_dir",
        "log_level",
        "token",
        "admin_token",
        "users_file",
        "allowed_hosts",
        "allowed_origins",
        "demo_mode",
    )
    overrides = {k: v for k in names if (v := getattr(args, k, None)) is not None}
    settings = Settings(**overrides)
    if "log_level" not in settings.model_fields_set:
        settings = settings.model_copy(update={"log_level": CONSOLE_LOG_LEVEL})
    return settings


def with_token(settings: Settings) -> tuple[Settings, bool]:
    """The settings with a token where one is required and none was given (a new random one,
    ``secrets.token_urlsafe(32)``), and whether it was generated."""
    if not settings.token_required or settings.token is not None:
        return settings, False
    import secrets

    return settings.model_copy(update={"token": secrets.token_urlsafe(32)}), True


def start_url(settings: Settings, port: int, show_token: bool = True) -> str:
    """The URL to open: with ``?token=`` when the server has one (it becomes a cookie). With
    ``show_token`` false, a placeholder stands for it: a token the person gave is not written
    to the log (they have it); one generated for them is, as that is their one way to learn it."""
    from urllib.parse import quote

    url = open_url(settings.host, port)
    if not (settings.token_required and settings.token):
        return url
    return f"{url}?token={quote(settings.token, safe='') if show_token else 'YOUR_TOKEN'}"


def _listen(host: str, port: int) -> socket.socket:
    """A socket bound to ``host:port``, so the URL printed has the real port (``--port 0``)
    and a port in use fails at once, before the workers start; and listening already, so a
    request sent once the workers are said ready waits for uvicorn in the queue. (uvicorn
    listens only once the app has started, and the workers may be ready before that: a
    request sent on the "workers ready" line was refused.)"""
    from server.listener import LISTEN_BACKLOG

    family = socket.AF_INET6 if ":" in host else socket.AF_INET
    sock = socket.socket(family, socket.SOCK_STREAM)
    try:
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        sock.bind((host, port))
        sock.listen(LISTEN_BACKLOG)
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
    from server.heap import freeze_heap

    freeze_heap()  # what the started server holds lives as long as it: see server.heap


def _check_run_database(path: Path) -> str | None:
    """Check the run database and open (and migrate) it once: may it write? A warning for
    an empty file, or None; DatabaseDamaged or DatabaseUnwritable for one it cannot use."""
    from server.storage import Storage, check_database

    warning = check_database(path)
    storage = Storage(path)
    try:
        storage.open()
    finally:
        storage.close()
    return warning


def cmd_serve(args: argparse.Namespace) -> int:
    """The service and the dashboard on one port (uvicorn). The web stack is imported only
    for this command, so that ``run`` and ``presets`` start fast."""
    try:
        settings = settings_from_args(args)
    except ValidationError as exc:
        return _fail([f"serve: {line}" for line in describe(exc)])
    from server.storage import DatabaseDamaged, DatabaseUnwritable
    from server.studies.store import check_study_database

    # before anything starts, so that a bad file is one line and an exit, not a traceback
    checks = (
        ("run database", settings.database_path, _check_run_database),
        ("study database", settings.study_database_path, check_study_database),
    )
    for what, path, check in checks:
        try:
            warning = check(path)
        except (DatabaseDamaged, DatabaseUnwritable) as exc:
            return _fail(f"serve: {exc}", 1)
        except sqlite3.Error as exc:
            return _fail(f"serve: cannot read the {what} {path}: {exc}", 1)
        if warning:
            _say(f"warning: {warning}")
    from server.users import UsersFileError, read_users

    try:
        users = read_users(settings.users_file)
    except UsersFileError as exc:
        return _fail(f"serve: {exc}", 1)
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
    settings, generated = with_token(settings)
    app = build_app(settings, on_ready=_announce_ready)
    everywhere = " on every interface" if settings.host in ("", "0.0.0.0", "::") else ""
    token = ""
    if settings.token_required:
        token = "; a new token, generated" if generated else "; YOUR_TOKEN: the token you gave"
    url = start_url(settings, port, show_token=generated)
    _say(
        f"open {url}{everywhere}  (data in {settings.data_dir}; {settings.workers} workers warming up{token})"
    )
    if settings.demo_mode != "always":
        # a presenter's browser: demo mode, kept on its later visits (README, "Demo day")
        demo_url = f"{url}{'&' if '?' in url else '?'}demo=1"
        _say(f"for a demo: {demo_url} opens demo mode and keeps it in that browser")
    if settings.users_file is not None:
        _say(
            f"{len(users.names)} users from {settings.users_file}: each opens "
            f"{open_url(settings.host, port)}?token=THEIR_TOKEN once"
        )
    from server import listener

    fd_limit = listener.raise_fd_limit()
    total = listener.connection_budget(settings.max_connections, fd_limit)
    if total < settings.max_connections:
        _say(
            f"warning: max_connections lowered to {total}: the file-descriptor limit is {fd_limit} "
            f"(ulimit -n; {listener.FDS_PER_CONNECTION} a connection, {listener.FD_RESERVE} kept)"
        )
    limits = listener.Limits(
        max_connections=total,
        max_connections_per_address=settings.max_connections_per_address,
        header_read_timeout_s=settings.header_read_timeout_s,
        body_read_timeout_s=settings.body_read_timeout_s,
    )
    config = uvicorn.Config(
        app,
        host=settings.host,
        port=port,
        log_level=settings.log_level,
        ws_max_size=max(4 * settings.max_ws_message_bytes, 1 << 20),
        timeout_graceful_shutdown=5,
        **listener.uvicorn_protocols(limits),
    )
    from server import redact

    redact.install()  # after uvicorn's Config, which sets its loggers up
    server = listener.serving(config)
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


# --- runs: the stored runs of a data directory ---------------------------------------------------

RUNS_LISTED = 20  # `runs list` without --limit


def _run_storage(args: argparse.Namespace, command: str) -> Any:
    """The run database of ``--data-dir`` opened, or a one-line failure (an int to return)."""
    from server.storage import DatabaseDamaged, DatabaseUnwritable, Storage

    path = run_data_dir(args) / "runs.sqlite3"
    if not path.exists():
        return _fail(f"runs {command}: no run database at {path} (`auv-ppc serve --data-dir` makes one)")
    storage = Storage(path)
    try:
        storage.open()
    except (DatabaseDamaged, DatabaseUnwritable) as exc:
        storage.close()
        return _fail(f"runs {command}: {exc}", 1)
    return storage


def run_line(record: dict[str, Any]) -> str:
    """One stored run on a line: id, created (UTC), status and where it ended, law, scenario
    (and "modified: ..." when it is not its preset as shipped), the gains changed mid-run,
    its label (a rename's) in quotes."""
    from sim_core.presets import changes, changes_text

    sc = record["scenario"]
    name = str(sc.get("name") or "?")
    try:
        found = changes(Scenario.from_record(sc), ignore=frozenset({"controller.law"}))
    except ValueError:
        found = []
    label = f"{name}, modified: {changes_text(found)}" if found else name
    t_end = record.get("t_end")
    at = f" at {t_end:.1f} s" if isinstance(t_end, int | float) and math.isfinite(t_end) else ""
    law = (sc.get("controller") or {}).get("law", "?")
    mid = [e for e in record.get("events") or [] if e.get("type") == "set_gains"]
    mid_text = f"  ({len(mid)} gain change(s) mid-run)" if mid else ""
    created = str(record.get("created") or "")[:19].replace("T", " ")
    named = f"  “{record['label']}”" if record.get("label") else ""
    return f"{record['id']}  {created}  {record['status']}{at}  {law}  {label}{mid_text}{named}"


def cmd_runs_list(args: argparse.Namespace) -> int:
    storage = _run_storage(args, "list")
    if isinstance(storage, int):
        return storage
    try:
        rows, count = storage.list_runs(0, args.limit)
    finally:
        storage.close()
    for r in rows:
        print(run_line(r))
    _say(f"{count} run(s) stored; the newest {len(rows)} listed" + ("" if rows else " (none)"))
    return 0


def cmd_runs_show(args: argparse.Namespace) -> int:
    storage = _run_storage(args, "show")
    if isinstance(storage, int):
        return storage
    try:
        record = storage.get_run(args.id) if args.id else next(iter(storage.list_runs(0, 1)[0]), None)
    finally:
        storage.close()
    if record is None:
        return _fail(f"runs show: no run with id {args.id!r}" if args.id else "runs show: no run stored")
    print(json.dumps(json_safe(record), indent=2, default=str))
    return 0


def cmd_runs_delete(args: argparse.Namespace) -> int:
    from server.model import LIVE_STATUSES

    storage = _run_storage(args, "delete")
    if isinstance(storage, int):
        return storage
    failed = 0
    try:
        for run_id in args.ids:
            record = storage.get_run(run_id)
            if record is None:
                _say(f"runs delete: no run with id {run_id!r}")
                failed += 1
            elif record["status"] in LIVE_STATUSES:
                _say(
                    f"runs delete: run {run_id} is {record['status']}: stop it first (a server "
                    "that is not running marks it interrupted at its next start)"
                )
                failed += 1
            elif storage.delete_run(run_id):
                _say(f"deleted run {run_id} ({record['status']})")
    finally:
        storage.close()
    return 1 if failed else 0


def cmd_runs_rename(args: argparse.Namespace) -> int:
    from server.model import clean_label

    try:
        label = clean_label(" ".join(args.label))
    except ValueError as exc:
        return _fail(f"runs rename: {exc}")
    storage = _run_storage(args, "rename")
    if isinstance(storage, int):
        return storage
    try:
        stored = storage.set_label(args.id, label)
    finally:
        storage.close()
    if not stored:
        return _fail(f"runs rename: no run with id {args.id!r}", 1)
    _say(f"run {args.id} is now “{label}”" if label else f"run {args.id} has no label now")
    return 0


# --- shared outputs: a video, a replay file ------------------------------------------------------


def run_data_dir(args: argparse.Namespace) -> Path:
    """``--data-dir``, else ``AUV_PPC_DATA_DIR``, else the run service's default: the
    directory of the run database ``runs.sqlite3``."""
    from server.settings import default_data_dir

    return Path(args.data_dir or os.environ.get("AUV_PPC_DATA_DIR") or default_data_dir())


#: the service's query parameters as the CLI's options are spelled
_OPTION_NAMES = {
    "from": "--from",
    "to": "--to",
    "fps": "--fps",
    "speed": "--speed",
    "width": "--size",
    "height": "--size",
}


def _refused(command: str, exc: Exception) -> int:
    """Exit 2 with the sentence of a refusal (no such run, not ended, an option out of range)."""
    from server.exceptions import InvalidInput

    if isinstance(exc, InvalidInput):
        lines = [
            f"{command}: {_OPTION_NAMES.get(str(loc[-1]), str(loc[-1])) + ': ' if loc else ''}{msg}"
            for loc, msg in exc.errors
        ]
        return _fail(lines)
    return _fail(f"{command}: {exc}")


def _shared_from_args(args: argparse.Namespace, command: str) -> Any:
    """The runs ``animate`` and ``replay-html`` draw: a stored run (``--run ID``, or the
    id as the positional argument; with its compare partner), or a scenario simulated here
    (``--preset NAME [--set ...]`` or ``--scenario FILE``; ``--compare``: under both
    laws). RunError (NotFound, Conflict), or ValueError for a source given twice or not at all."""
    from web.share.source import read_stored, simulated

    run_id = args.run or args.run_id
    sources = (("--run", run_id), ("--preset", args.preset), ("--scenario", args.scenario))
    given = [name for name, v in sources if v]
    if args.run and args.run_id and args.run != args.run_id:
        given.append("RUN_ID")
    if len(given) != 1:
        what = " and ".join(given) if given else "none"
        raise ValueError(f"{command}: give one of --run ID, --preset NAME or --scenario FILE (got {what})")
    if run_id:
        if args.set or args.compare or args.law or args.duration is not None:
            raise ValueError(
                f"{command}: --set, --law, --duration and --compare change a scenario to simulate; "
                "a stored run (--run) is drawn as it ran"
            )
        return read_stored(run_data_dir(args), run_id)
    sc = _scenario_from_args(args)
    scenarios = [with_overrides(sc, {"controller.law": law}) for law in LAWS] if args.compare else [sc]
    shown = sys.stderr.isatty() if args.progress is None else args.progress
    bar = _Progress(sum(x.duration for x in scenarios), shown)
    bar.start()
    shared = simulated(scenarios, lambda t, total: bar.update(t))
    ended = ", ".join(str(r.view.status) for r in shared)
    bar.close(sum(x.duration for x in scenarios), f"simulated: {ended}")
    return shared


def _source_failed(command: str, exc: Exception) -> int:
    from server.exceptions import RunError

    if isinstance(exc, UnknownPreset):
        return _unknown_preset(exc)
    if isinstance(exc, ValidationError):
        return _fail([f"{command}: invalid scenario:"] + describe(exc))
    if isinstance(exc, RunError):
        return _refused(command, exc)
    return _fail(str(exc))


def cmd_animate(args: argparse.Namespace) -> int:
    from server.exceptions import RunError
    from web.share.source import t_end, video_options
    from web.share.video import MEDIA_TYPES, render_video

    out = Path(args.out)
    fmt = args.format or out.suffix.lstrip(".").lower()
    formats = " or ".join(MEDIA_TYPES)
    if fmt not in MEDIA_TYPES:
        return _fail(f"animate: --format must be {formats} (or -o FILE ending in one of them; got {fmt!r})")
    m = re.fullmatch(r"(\d+)x(\d+)", args.size or "")
    if m is None:
        return _fail(f"animate: --size must be WIDTHxHEIGHT in pixels, e.g. 1280x720 (got {args.size!r})")
    raw = {"from": args.t_from, "to": args.t_to, "fps": args.fps, "speed": args.speed}
    raw |= {"width": int(m.group(1)), "height": int(m.group(2)), "format": fmt}
    try:
        options = video_options(raw, prefix=())  # refused before anything is simulated
        shared = _shared_from_args(args, "animate")
        n = len(options.times(t_end(shared)))
    except (RunError, UnknownPreset, ValidationError, ValueError, OSError) as exc:
        return _source_failed("animate", exc)
    bar = _StudyProgress(unit="frames")
    if args.progress:
        bar.start(0, n)
    t0 = time.perf_counter()
    try:
        render_video(
            shared, options, out, (lambda done, total: bar.update(done, total)) if args.progress else None
        )
    finally:
        bar.close()
    _say(f"animate: {out} ({n} frames, {out.stat().st_size / 1e6:.1f} MB, {time.perf_counter() - t0:.1f} s)")
    return 0


def cmd_replay_html(args: argparse.Namespace) -> int:
    from server.exceptions import RunError
    from web.share.replay_html import replay_html
    from web.share.source import bounded

    out = Path(args.out)
    try:
        fps = bounded("replay_fps", args.fps, ("fps",))
        shared = _shared_from_args(args, "replay-html")
    except (RunError, UnknownPreset, ValidationError, ValueError, OSError) as exc:
        return _source_failed("replay-html", exc)
    t0 = time.perf_counter()
    text = replay_html(shared, fps)
    out.write_text(text, encoding="utf-8")
    _say(
        f"replay-html: {out} ({len(text.encode()) / 1e6:.1f} MB, {time.perf_counter() - t0:.1f} s); "
        "open it in a browser"
    )
    return 0


#: ``sub.add_parser`` of an argparse subcommand group: each command's function takes it
AddParser = Callable[..., argparse.ArgumentParser]


def _study_db_help() -> str:
    """The help of ``--data-dir`` where it names the study database."""
    from server.settings import default_data_dir

    return (
        "directory of the study database studies.sqlite3 (default: AUV_PPC_DATA_DIR if set, "
        f"else {default_data_dir()})"
    )


def _engine_options(p: argparse.ArgumentParser) -> None:
    """The study engine's options: ``study run``'s, ``reproduce``'s and ``robustness``'s."""
    p.add_argument(
        "--workers",
        type=int,
        metavar="N",
        help="processes of the local pool (default: one per CPU this process may use)",
    )
    p.add_argument(
        "--scheduler",
        metavar="tcp://HOST:PORT",
        help=(
            "run the samples on the Dask cluster of this scheduler instead of a local pool; its "
            "workers need auv-ppc installed (default: AUV_PPC_DASK_SCHEDULER if set, else local)"
        ),
    )


def _study_command_options(
    p: argparse.ArgumentParser,
    data_dir_help: str,
    progress_help: str = "progress on stderr: a bar on a terminal, else a line per tenth (default: on)",
) -> None:
    """What every study command that runs samples takes, as ``study run`` does: the engine's
    options, ``--progress`` and ``--data-dir``."""
    _engine_options(p)
    p.add_argument("--progress", action=argparse.BooleanOptionalAction, default=True, help=progress_help)
    p.add_argument("--data-dir", metavar="DIR", help=data_dir_help)


def _report_options(p: argparse.ArgumentParser) -> None:
    """``reproduce``'s and ``robustness``'s engine and database options (``study run``'s)."""
    _engine_options(p)
    p.add_argument("--data-dir", metavar="DIR", help=_study_db_help())
    p.add_argument(
        "--duration",
        type=float,
        metavar="S",
        help="every run this long instead, to check the pipeline fast (default: the report's horizons)",
    )


def _add_presets(add: AddParser) -> None:
    p = add(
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


def _add_run(add: AddParser) -> None:
    p = add(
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


def _add_study(add: AddParser) -> None:
    p = add(
        "study",
        formatter_class=_Help,
        help="sweeps and Monte Carlo studies: run, show, recompute a sample, find the worst case",
        description=(
            "A study is a base scenario plus axes over dotted Scenario paths (grids, uniform or "
            "normal draws), each sample reproducible from the study's seed and its index "
            "(README, 'Studies'). Samples run on a local process pool or an existing Dask "
            "cluster; their KPIs go to DATA_DIR/studies.sqlite3 as they arrive, so an "
            "interrupted study resumes when run again."
        ),
    )
    study = p.add_subparsers(
        dest="study_command",
        required=True,
        metavar="STUDY_COMMAND",
        help="run, show, list, delete, sample, worst, sobol or boundary (required)",
    )
    data_dir_help = _study_db_help()

    q = study.add_parser(
        "run",
        formatter_class=_Help,
        help="run a study (or the samples of one not yet stored)",
        description=(
            "Run every sample of SPEC.json not yet stored, printing the study id first, then a "
            "progress bar on stderr (plain lines when stderr is not a terminal) and at the end "
            "the summary as JSON: the fraction held of the samples run with its 95 % Wilson "
            "interval, the samples refused (not run: their values make no valid Scenario) "
            "beside it, the end causes, KPI quantiles. Exit code 2 for a bad spec (the field named), 130 if "
            "interrupted (run it again to resume)."
        ),
    )
    q.add_argument("spec", nargs="?", metavar="SPEC.json", help="the study (required unless --resume)")
    q.add_argument(
        "--resume",
        metavar="ID",
        help="run the missing samples of a stored study instead of SPEC.json (default: off)",
    )
    q.add_argument(
        "--out",
        metavar="FILE",
        help=(
            "also write results.csv: sample, one column per axis (dotted path), status, "
            "end_cause, held, the KPIs (default: not written; `study show ID --out` writes it later)"
        ),
    )
    _study_command_options(q, data_dir_help)
    q.set_defaults(func=cmd_study_run)

    q = study.add_parser(
        "show",
        formatter_class=_Help,
        help="a stored study's summary as JSON; --out writes its results.csv",
        description=(
            "Print a stored study's record and summary as JSON: samples stored of all, status, "
            "samples run and refused (not run: their values make no valid Scenario), the "
            "fraction held of those run with its 95 % Wilson interval, the end causes and KPI "
            "quantiles."
        ),
    )
    q.add_argument(
        "id", nargs="?", metavar="ID", help="the study id `study run` printed (default: the newest)"
    )
    q.add_argument("--out", metavar="FILE", help="also write results.csv (default: not written)")
    q.add_argument("--data-dir", metavar="DIR", help=data_dir_help)
    q.set_defaults(func=cmd_study_show)

    q = study.add_parser(
        "list",
        formatter_class=_Help,
        help="the stored studies, the newest first (id, created, status, samples stored, kind)",
        description=(
            "List the studies of DATA_DIR/studies.sqlite3, the newest first: id, created (UTC), "
            "status, samples stored of all, and the kind of study on its base preset."
        ),
    )
    q.add_argument("--data-dir", metavar="DIR", help=data_dir_help)
    q.set_defaults(func=cmd_study_list)

    q = study.add_parser(
        "delete",
        formatter_class=_Help,
        help="delete ended studies and their samples",
        description=(
            "Delete ended studies (finished, interrupted, cancelled or failed) with their samples, "
            "and a server's record of them. A running study or an unknown id is named and left; "
            "the exit code is then 1. A server's REST API does the same (DELETE /api/studies/ID, "
            "for the study's owner or the admin)."
        ),
    )
    q.add_argument("ids", nargs="+", metavar="ID", help="the ids of the studies to delete (required)")
    q.add_argument("--data-dir", metavar="DIR", help=data_dir_help)
    q.set_defaults(func=cmd_study_delete)

    q = study.add_parser(
        "sample",
        formatter_class=_Help,
        help="recompute one sample's full series (deterministic: its KPIs match the stored ones)",
        description=(
            "Simulate sample INDEX of a stored study again in this process and print its values, "
            "status and KPIs as JSON, whether they match the stored ones (every KPI but the wall "
            "time), and the `auv-ppc run` command that runs the same scenario."
        ),
    )
    q.add_argument("id", metavar="ID", help="the study id (required)")
    q.add_argument("index", type=int, metavar="INDEX", help="the sample's index, from 0 (required)")
    q.add_argument(
        "--out",
        metavar="FILE",
        help="write the recorded series as CSV, the columns of `run --out` (default: not written)",
    )
    q.add_argument("--data-dir", metavar="DIR", help=data_dir_help)
    q.set_defaults(func=cmd_study_sample)

    q = study.add_parser(
        "worst",
        formatter_class=_Help,
        help="search the spec's axes box for its worst case (least funnel margin): CMA-ES beside random",
        description=(
            "Search the box of SPEC.json's axes for the least min_funnel_margin, by CMA-ES and by "
            "uniform random sampling, BUDGET runs each (and one more, the box's centre), on the "
            "same engines as `study run`. A uniform axis searches [lo, hi], a normal one its clip "
            "or mean +- 4 sd, a grid of one value is fixed (of several: refused); the spec's "
            "samples is not used. A run that did not hold ranks below every one that held; a "
            "refused one (start outside its funnel) is no candidate. Seeded: the same spec, "
            "budget and seed give the same worst sample. Each search's worst sample is stored "
            "as a one-sample study, which `auv-ppc study sample ID 0` replays (docs/studies.md). "
            "Prints a line per search on stderr and the summary as JSON on stdout: the box, the "
            "centre's margin, and per search its worst sample's values, KPIs and replay command. "
            "Exit code 2 for bad input (the field and its allowed range named; nothing stored), "
            "1 when every run was refused, 130 if interrupted (nothing stored)."
        ),
    )
    q.add_argument("spec", metavar="SPEC.json", help="the study whose axes box is searched (required)")
    q.add_argument(
        "--budget",
        type=int,
        required=True,
        metavar="N",
        help="runs of each search, 1 to 100000 (required)",
    )
    q.add_argument(
        "--seed",
        type=int,
        metavar="S",
        help="seed of both searches' draws (default: the spec's seed)",
    )
    _study_command_options(q, data_dir_help)
    q.set_defaults(func=cmd_study_worst)
    _add_study_sensitivity(study, data_dir_help)


def _add_study_sensitivity(study: Any, data_dir_help: str) -> None:
    """``study sobol`` and ``study boundary`` (studies/sensitivity.py)."""
    q = study.add_parser(
        "sobol",
        formatter_class=_Help,
        help="Sobol first-order and total indices of min_funnel_margin and iae_norm over the axes",
        description=(
            "Which axis matters: SALib's Saltelli design of N (axes + 2) samples over SPEC.json's "
            "uniform and normal axes (in their distributions; a grid axis is refused; the base's "
            "seeds kept), run on the study engines, then the first-order (S1) and total (ST) "
            "indices of min_funnel_margin and iae_norm with 95 % bootstrap intervals (+-). A table, "
            "then the summary as JSON on stdout. A design with a sample that would be refused (a "
            "start outside the funnel) is refused before anything runs. Samples go to "
            "DATA_DIR/sensitivity.sqlite3, so running it again resumes. Exit 2 for bad input."
        ),
    )
    q.add_argument("spec", metavar="SPEC.json", help="the study whose axes are analysed (required)")
    q.add_argument(
        "--n",
        type=int,
        required=True,
        metavar="N",
        help="base samples: a power of two from 16, with N x (axes + 2) at most 100,000 (required)",
    )
    q.add_argument(
        "--seed", type=int, metavar="S", help="the design's and the bootstrap's seed (default: the spec's)"
    )
    _study_command_options(q, data_dir_help.replace("studies.sqlite3", "sensitivity.sqlite3"))
    q.set_defaults(func=cmd_study_sobol)

    q = study.add_parser(
        "boundary",
        formatter_class=_Help,
        help="the largest perturbation along one axis at which the funnels hold (Wilson lower bound >= 0.95)",
        description=(
            "Along --axis (a uniform or normal axis of SPEC.json), the perturbation delta moves it "
            "from the base's value x0 to x0 - delta and x0 + delta (those within its range); a "
            "probe at delta runs --samples samples there, every other axis as the spec says, and "
            "holds when the Wilson 95 % lower bound of the fraction held over the samples that ran "
            "(refused ones apart) is at least 0.95. Bisection from the range's far end and 0 to "
            "--tol; each probe is a study stored in DATA_DIR/studies.sqlite3 (`study show ID`). "
            "A table of the probes, the boundary with its interval, then the summary as JSON on "
            "stdout. Exit 2 for bad input."
        ),
    )
    q.add_argument("spec", metavar="SPEC.json", help="the study (required)")
    q.add_argument(
        "--axis", required=True, metavar="PATH", help="the axis to perturb, by its dotted path (required)"
    )
    q.add_argument(
        "--samples",
        type=int,
        default=80,
        metavar="N",
        help="samples a probe runs, at least 73 (then all must hold) (default: 80)",
    )
    q.add_argument(
        "--tol",
        type=float,
        metavar="T",
        help=(
            "the bracket's width at which bisection stops, in the axis's units (default: the "
            "largest perturbation / 32)"
        ),
    )
    _study_command_options(q, data_dir_help, "progress of each probe on stderr (default: on)")
    q.set_defaults(func=cmd_study_boundary)


def _add_tune(add: AddParser) -> None:
    p = add(
        "tune",
        formatter_class=_Help,
        help="search gains for the best objective with every funnel held and inputs within limits",
        description=(
            "Search the parameters of SPEC.json (dotted Scenario paths with bounds) with optuna's "
            "seeded TPE sampler: the objective (iae_norm, int_tau_u_sq, int_tau_r_sq or "
            "input_energy) summed over the spec's scenarios, under the constraints that every "
            "funnel holds on each and |tau_u|, |tau_r| after 1 s stay within its limits (README, "
            "'Studies'). Deterministic for a given spec. Prints the best feasible trial as JSON; "
            "exit 1 if none was feasible, 2 for a bad spec."
        ),
    )
    p.add_argument("spec", metavar="SPEC.json", help="the tuning spec (required)")
    p.add_argument("--trials", type=int, metavar="N", help="trials to run (default: the spec's)")
    p.add_argument(
        "--out",
        metavar="FILE",
        help=(
            "write the best gains as a full Scenario JSON (the first scenario with them), which "
            "`auv-ppc run --scenario FILE` runs (default: not written)"
        ),
    )
    p.add_argument(
        "--workers",
        type=int,
        metavar="N",
        help="processes running a trial's scenarios (default: one per CPU, at most one per scenario)",
    )
    p.add_argument(
        "--progress",
        action=argparse.BooleanOptionalAction,
        default=True,
        help="a line per trial on stderr: its objective, feasibility, the best so far (default: on)",
    )
    p.set_defaults(func=cmd_tune)


def _add_reproduce(add: AddParser) -> None:
    p = add(
        "reproduce",
        formatter_class=_Help,
        help="the paper's Table 1 and figures beside ours",
        description=(
            "Run the paper's cases with both laws (as printed and with the smallest working "
            "change) and a study around that change, as studies on the study engine (a local "
            "pool, or a Dask cluster), into the study database, and write reproduction.md, PNG "
            "figures and the study specs (specs/*.json) from the stored results. The full "
            "report takes 500 s runs: expect a long wait (a second run reuses the stored samples)."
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
    _report_options(p)
    p.set_defaults(func=cmd_reproduce)


def _add_robustness(add: AddParser) -> None:
    p = add(
        "robustness",
        formatter_class=_Help,
        help="the fraction of runs whose funnels hold under mass error, currents and offsets",
        description=(
            "Run the robustness studies (docs/robustness/robustness.md says which: mass error, "
            "steady and Gauss-Markov current, initial offset, on the demo presets and on the "
            "paper's law with the K2 = 1200 fix) on the study engine, into the study database, "
            "and write robustness.md, PNG figures and the exact study specs (specs/*.json, each "
            "runnable by `auv-ppc study run`)."
        ),
    )
    p.add_argument(
        "--out-dir",
        default="docs/robustness",
        metavar="DIR",
        help="where robustness.md, its figures and specs are written (default: %(default)s)",
    )
    p.add_argument(
        "--quick",
        action="store_true",
        help="a few short samples per cell: checks the pipeline; not the report's numbers (default: off)",
    )
    _report_options(p)
    p.set_defaults(func=cmd_robustness)


def _add_serve(add: AddParser) -> None:
    from server.settings import Settings, default_data_dir

    fields = Settings.model_fields
    p = add(
        "serve",
        formatter_class=_Help,
        help="the dashboard and the run API on one port; prints the URL to open",
        description=(
            "Serve the dashboard and the run API (OpenAPI page at /docs) on one port. Prints the "
            "URL to open, then a line once the worker processes (one per core, AUV_PPC_WORKERS) "
            "have compiled the simulation and take runs; Ctrl-C stops it and saves the live runs. "
            "Every setting is also an environment variable AUV_PPC_<NAME> (README, 'Settings'); "
            "these options override theirs. Off loopback a token is required (README, "
            "'Security'): given with --token or AUV_PPC_TOKEN, else generated; the URL printed "
            "carries it, and opening it once sets a cookie in that browser."
        ),
    )
    p.add_argument(
        "--host",
        default=None,
        help=f"interface to listen on; 0.0.0.0 for every one (default: {fields['host'].default})",
    )
    p.add_argument(
        "--token",
        default=None,
        help=(
            "the server's token (Authorization: Bearer, or the start URL's cookie); required off "
            "loopback, generated if not given; on loopback, giving one makes it required "
            "(default: AUV_PPC_TOKEN)"
        ),
    )
    p.add_argument(
        "--admin-token",
        default=None,
        help=(
            "a second token that may control and delete every run; with it, holders of --token "
            "control only the runs they started (default: AUV_PPC_ADMIN_TOKEN; unset: --token is "
            "the admin's)"
        ),
    )
    p.add_argument(
        "--users",
        dest="users_file",
        default=None,
        metavar="FILE",
        help=(
            "a users file made by `auv-ppc user add NAME`: each user's token lets them in as "
            "themselves, with their own quotas and runs (default: AUV_PPC_USERS_FILE; none)"
        ),
    )
    p.add_argument(
        "--allowed-host",
        dest="allowed_hosts",
        action="append",
        default=None,
        metavar="NAME",
        help=(
            "a Host name to accept besides the bind address and localhost (DNS-rebinding "
            "check); repeat for more; '*' any (default: AUV_PPC_ALLOWED_HOSTS; a server on "
            "0.0.0.0 accepts any unless this is set)"
        ),
    )
    p.add_argument(
        "--allowed-origin",
        dest="allowed_origins",
        action="append",
        default=None,
        metavar="ORIGIN",
        help=(
            "an origin (scheme://host[:port]) whose pages may open the websockets and send "
            "state-changing requests, besides the server's own; repeat for more "
            "(default: AUV_PPC_ALLOWED_ORIGINS)"
        ),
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
        "--demo-mode",
        default=None,
        choices=("first-visit", "always", "never"),
        help=(
            "which new dashboard tabs start in demo mode: a browser's first visit, always (for "
            "a presenter: a rehearsal's visit does not turn it off), or never; /?demo=1 or "
            f"/?demo=0 in a browser wins and is kept (default: {fields['demo_mode'].default})"
        ),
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


def _add_runs(add: AddParser) -> None:
    data_dir_help = (
        "the server's data directory, with runs.sqlite3 (default: AUV_PPC_DATA_DIR, else the service's)"
    )
    p = add(
        "runs",
        formatter_class=_Help,
        help="the stored runs of a data directory: list, show, delete, rename",
        description=(
            "The runs `auv-ppc serve` stored in DATA_DIR/runs.sqlite3: list the newest, show one "
            "record as JSON (scenario, status, end cause, metrics, event log), delete ended ones, "
            "give one a label of your own. A live run (queued, running, paused) is not deleted."
        ),
    )
    runs = p.add_subparsers(
        dest="runs_command",
        required=True,
        metavar="RUNS_COMMAND",
        help="list, show, delete or rename (required)",
    )
    q = runs.add_parser(
        "list",
        formatter_class=_Help,
        help="the newest runs, one a line (id, created, status, law, scenario)",
        description=(
            "List the newest runs of DATA_DIR/runs.sqlite3, one a line: id, created (UTC), status "
            "and the simulated time it ended at, law, the scenario (with what differs from its "
            "preset), how many gain changes it had mid-run and its label, if it has one."
        ),
    )
    q.add_argument(
        "--limit", type=int, default=RUNS_LISTED, metavar="N", help=f"at most N runs (default: {RUNS_LISTED})"
    )
    q.add_argument("--data-dir", metavar="DIR", help=data_dir_help)
    q.set_defaults(func=cmd_runs_list)
    q = runs.add_parser(
        "show",
        formatter_class=_Help,
        help="one run's record as JSON (default: the newest)",
        description=(
            "Print one stored run's record as JSON: scenario, options, status, end cause, metrics, event log."
        ),
    )
    q.add_argument("id", nargs="?", metavar="ID", help="the run's id (default: the newest run)")
    q.add_argument("--data-dir", metavar="DIR", help=data_dir_help)
    q.set_defaults(func=cmd_runs_show)
    q = runs.add_parser(
        "delete",
        formatter_class=_Help,
        help="delete ended runs and their rows",
        description=(
            "Delete ended runs with their recorded rows. A live run (queued, running, paused) or an "
            "unknown id is named and left; the exit code is then 1."
        ),
    )
    q.add_argument("ids", nargs="+", metavar="ID", help="the ids of the runs to delete (required)")
    q.add_argument("--data-dir", metavar="DIR", help=data_dir_help)
    q.set_defaults(func=cmd_runs_delete)
    q = runs.add_parser(
        "rename",
        formatter_class=_Help,
        help="give a run a label of your own (the dashboard's History shows it)",
        description=(
            "Give a stored run, live or ended, a label of your own: `runs list` and the "
            "dashboard's History show it, and its Filter finds it. An empty LABEL ('') clears "
            "it; a label is at most 80 characters. A server that is running shows "
            "a live run's new label once the run has ended. An unknown id: exit code 1."
        ),
    )
    q.add_argument("id", metavar="ID", help="the run's id (required)")
    q.add_argument(
        "label", nargs="+", metavar="LABEL", help="its label, one or more words (required; '' clears it)"
    )
    q.add_argument("--data-dir", metavar="DIR", help=data_dir_help)
    q.set_defaults(func=cmd_runs_rename)


def cmd_user_add(args: argparse.Namespace) -> int:
    """A new user with a new token: the token is printed once (stdout), its hash stored."""
    from server.users import UsersFileError, add_user

    path = args.users_file or os.environ.get("AUV_PPC_USERS_FILE") or None
    if path is None:
        return _fail("user add: which users file? give --users FILE (or set AUV_PPC_USERS_FILE)")
    try:
        token = add_user(Path(path), args.name)
    except UsersFileError as exc:
        return _fail(f"user add: {exc}")
    except OSError as exc:
        return _fail(f"user add: cannot write {path}: {exc.strerror or exc}", 1)
    print(token)
    _say(
        f"user {args.name} added to {path}; the line above is their token, shown only now "
        "(the file keeps its SHA-256): give it to them, and restart a running serve --users "
        f"{path} for it to know them"
    )
    return 0


def _add_user(add: AddParser) -> None:
    p = add(
        "user",
        formatter_class=_Help,
        help="add a user to a users file (serve --users): their own token, quotas and runs",
        description=(
            "Manage the users file that `auv-ppc serve --users FILE` reads (README, 'Security'). "
            "Each user gets a token of their own: it lets them in, their quotas are theirs, and "
            "they control the runs and studies they start with it."
        ),
    )
    sub = p.add_subparsers(dest="user_command", required=True, metavar="USER_COMMAND", help="add (required)")
    q = sub.add_parser(
        "add",
        formatter_class=_Help,
        help="a new user with a new random token, printed once",
        description=(
            "Add NAME with a new random token to the users file (made 0600 if need be). The "
            "token is printed on stdout once; the file keeps only its SHA-256. A name already "
            "there is refused: remove its line first to give that user a new token."
        ),
    )
    q.add_argument("name", metavar="NAME", help="1 to 64 letters, digits and _ . @ - (shown on the page)")
    q.add_argument(
        "--users",
        dest="users_file",
        default=None,
        metavar="FILE",
        help="the users file (default: AUV_PPC_USERS_FILE)",
    )
    q.set_defaults(func=cmd_user_add)


def _add_health(add: AddParser) -> None:
    p = add(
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


def _run_data_dir_option(p: argparse.ArgumentParser) -> None:
    from server.settings import default_data_dir

    p.add_argument(
        "--data-dir",
        default=None,
        metavar="DIR",
        help=(
            "directory of the run database runs.sqlite3, as `serve --data-dir` (default: "
            f"AUV_PPC_DATA_DIR if set, else {default_data_dir()})"
        ),
    )


def _source_options(p: argparse.ArgumentParser, command: str) -> None:
    """What ``animate`` and ``replay-html`` draw: a stored run, or a scenario simulated here."""
    p.add_argument(
        "run_id",
        nargs="?",
        metavar="RUN_ID",
        help="a stored run's id, the same as --run (GET /api/runs lists them; default: none)",
    )
    src = p.add_argument_group("what is drawn (one of --run, --preset, --scenario is required)")
    src.add_argument(
        "--run",
        metavar="ID",
        help="a stored run (an ended one; a run of a compare pair is drawn with its partner), "
        "read from the run database of --data-dir: no server needed; one source is required",
    )
    src.add_argument(
        "--preset",
        metavar="NAME",
        help="simulate a preset here first (names: `auv-ppc presets`; default: none)",
    )
    src.add_argument(
        "--scenario",
        metavar="FILE",
        help="simulate a Scenario JSON file here first (`auv-ppc presets NAME --json`; default: none)",
    )
    src.add_argument(
        "--set",
        action="append",
        metavar="PATH=VALUE",
        help="with --preset or --scenario: override a Scenario field by its dotted path, e.g. "
        "controller.gains.K2=1200; repeatable (default: none)",
    )
    src.add_argument(
        "--law", choices=tuple(LAWS), help="with --preset or --scenario: the law (default: the scenario's)"
    )
    src.add_argument(
        "--duration",
        type=float,
        metavar="SECONDS",
        help="with --preset or --scenario: simulated time to run, s (default: the scenario's)",
    )
    src.add_argument(
        "--compare",
        action="store_true",
        help="with --preset or --scenario: both laws on the same scenario, drawn together (default: one)",
    )
    _run_data_dir_option(p)


def _add_animate(add: AddParser) -> None:
    p = add(
        "animate",
        aliases=["video"],
        formatter_class=_Help,
        help="a run as an MP4, WebM or GIF video (the plane, the funnels, the caption); alias: video",
        description=(
            "Draw a run as a video: the plane from above (vehicle, reference, funnel region coloured "
            "by margin with its half-widths, trail), e_x, e_y and e_psi inside their bounds with a "
            "time cursor, the scenario (with what differs from its preset), the law(s), simulated "
            "time and speed; at a divergence its plain sentence. A compare pair is drawn in one video "
            "in the dashboard's colours. The run is a stored one (--run, read from --data-dir: no "
            "server needed) or a scenario simulated here first (--preset or --scenario). "
            "GET /api/runs/ID/animation.mp4 (.webm, .gif) is the same over the API. "
            "`auv-ppc video` is the older name of this command."
        ),
        epilog=(
            "examples:\n"
            "  auv-ppc animate --run 3f2a9c --from 0 --to 60 -o run.mp4\n"
            "  auv-ppc animate --preset paper-case-1 --set controller.gains.K2=1200 --to 30 -o k2.webm\n"
            "  auv-ppc animate --preset demo-sinusoid --compare --duration 40 --speed 4 -o pair.gif"
        ),
    )
    _source_options(p, "animate")
    p.add_argument(
        "-o", "--out", required=True, metavar="FILE", help="the video to write: .mp4, .webm, .gif (required)"
    )
    p.add_argument(
        "--from", dest="t_from", type=float, default=None, metavar="S", help="start, simulated s (default: 0)"
    )
    p.add_argument(
        "--to",
        dest="t_to",
        type=float,
        default=None,
        metavar="S",
        help="end, simulated s (default: the run's end)",
    )
    p.add_argument(
        "--fps", type=float, default=None, help="frames per second of video, 1 .. 60 (default: 30)"
    )
    p.add_argument(
        "--speed",
        type=float,
        default=None,
        help="simulated seconds per second of video, 0.1 .. 100 (default: 1)",
    )
    p.add_argument("--size", default="1280x720", metavar="WxH", help="pixels (default: %(default)s)")
    p.add_argument(
        "--format", choices=("mp4", "webm", "gif"), default=None, help="default: from the extension of -o"
    )
    p.add_argument(
        "--progress",
        action=argparse.BooleanOptionalAction,
        default=True,
        help="simulated time, then frames drawn, on stderr: a bar on a terminal, else a line per "
        "tenth (default: on)",
    )
    p.set_defaults(func=cmd_animate)


def _add_replay_html(add: AddParser) -> None:
    from web.share.replay_html import DEFAULT_FPS

    p = add(
        "replay-html",
        formatter_class=_Help,
        help="a run as one HTML file that replays its 3D scene offline",
        description=(
            "Record a run's 3D scene (vehicle, reference, funnel region, trail) with viser's scene "
            "serializer into one self-contained HTML file, with play, pause and a time slider; it "
            "opens from disk in a browser, with no server or network. The run is a stored one "
            "(--run) or a scenario simulated here first (--preset or --scenario). GET "
            "/api/runs/ID/replay.html is the same over the API."
        ),
    )
    _source_options(p, "replay-html")
    p.add_argument("-o", "--out", required=True, metavar="FILE", help="the HTML file to write (required)")
    p.add_argument(
        "--fps",
        type=float,
        default=DEFAULT_FPS,
        help="frames per simulated second the file holds, 1 .. 30 (default: %(default)s)",
    )
    p.add_argument(
        "--progress",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="simulated time on stderr while --preset or --scenario runs (default: on when stderr "
        "is a terminal)",
    )
    p.set_defaults(func=cmd_replay_html)


#: the commands in the order ``auv-ppc --help`` lists them
COMMANDS = (
    _add_presets,
    _add_run,
    _add_study,
    _add_tune,
    _add_reproduce,
    _add_robustness,
    _add_serve,
    _add_runs,
    _add_user,
    _add_health,
    _add_animate,
    _add_replay_html,
)


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(
        prog="auv-ppc", description=DESCRIPTION, epilog=EPILOG, formatter_class=_Help
    )
    sub = ap.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for add_command in COMMANDS:
        add_command(sub.add_parser)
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
