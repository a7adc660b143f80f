"""The runs a shared output draws, and the checks of what a request asks of them.

A run of a compare pair is drawn with its partner (the other runs of its group, the paper's
law first), as the dashboard replays it. Only an ended run can be shared: a queued or live
one is refused (409) with a sentence, before anything is drawn or written.

Three ways in: :func:`load` through the run service (the REST endpoints),
:func:`read_stored` from a data directory's database without a server, and
:func:`simulated`, scenarios run here and now (the CLI's ``--preset`` and ``--scenario``).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationError

from server.exceptions import Conflict, InvalidInput, NotFound
from server.model import RunStatus, RunView
from server.replay import stored_view
from server.service import RunService
from server.storage import Storage
from sim_core.errors import sentence
from sim_core.scenario import Scenario
from sim_core.simulate import COLUMNS, Simulation, chunk_seconds
from web import refusal, sentences
from web.columns import COL

#: the statuses of a run still going (nothing to share yet)
LIVE = (RunStatus.QUEUED, RunStatus.RUNNING, RunStatus.PAUSED)


@dataclass(frozen=True)
class RunRecord:
    """One stored run: its view and its recorded rows (n, len(COLUMNS))."""

    view: RunView
    rows: np.ndarray

    @property
    def law(self) -> str:
        return self.view.law

    @property
    def t_end(self) -> float:
        """The simulated time of its last recorded row, s (0 without rows)."""
        return float(self.rows[-1, COL["t"]]) if len(self.rows) else 0.0

    def index_at(self, t: float) -> int:
        """The index of the last row at or before ``t`` (0 before the first)."""
        return max(0, int(np.searchsorted(self.rows[:, COL["t"]], t, side="right")) - 1)

    @property
    def margin(self) -> float | None:
        m = (self.view.metrics or {}).get("min_funnel_margin")
        return float(m) if isinstance(m, int | float) else None

    @property
    def lost(self) -> bool:
        """It diverged: the frames from its end on say why."""
        return self.view.status == RunStatus.DIVERGED

    def plain_end(self) -> str:
        """How it ended in plain words (the dashboard's demo-mode sentence), else the
        dashboard's technical one."""
        t = self.view.progress.t
        return sentences.plain_end(self.view.end_cause, t, self.law, self.margin) or self.technical_end()

    def technical_end(self) -> str:
        return sentences.status_sentence(
            self.view.status, self.view.reason, self.view.progress.t, self.law, self.margin
        )


#: the runs drawn together: the one asked for and its group's others, the paper's law first
Shared = tuple[RunRecord, ...]


def t_end(shared: Shared) -> float:
    """The end of the longest run drawn, s."""
    return max(r.t_end for r in shared)


def check_ended(v: RunView) -> None:
    """Conflict (409) for a run that has not ended: there is nothing whole to share yet."""
    if v.status in LIVE:
        raise Conflict(
            f"run {v.id} is {v.status}: a video, replay or summary is made of an ended run; "
            f"try again once it has ended (GET /api/runs/{v.id} says when)"
        )


def _members(asked: RunView, group: list[RunView]) -> list[RunView]:
    """The runs drawn for ``asked``: its group's (the paper's law first), or itself."""
    runs = group if asked.group and group else [asked]
    runs = sorted(runs, key=lambda r: r.law != "ppc")[:2]
    return runs if any(r.id == asked.id for r in runs) else [asked]


async def load(service: RunService, run_id: str, keep: int | None = None) -> Shared:
    """The run ``run_id`` and its partners, read through the run service (NotFound 404,
    Conflict 409 for one not ended); ``keep``: at most this many rows of each."""
    asked = await service.get(run_id)
    check_ended(asked)
    group = await service.group(asked.group) if asked.group else []
    out = []
    for member in _members(asked, group):
        check_ended(member)
        stored, rows = await service.series(member.id, keep=keep)
        out.append(RunRecord(stored, np.asarray(rows, dtype=np.float64)))
    return tuple(out)


def read_stored(data_dir: Path, run_id: str) -> Shared:
    """The same from a data directory's database, without a server (``auv-ppc video``).

    NotFound names the database when there is none or it has no such run."""
    path = Path(data_dir) / "runs.sqlite3"
    if not path.exists():
        raise NotFound(f"no run database at {path} (--data-dir names the directory of runs.sqlite3)")
    storage = Storage(path)  # read only: no migration, no writer
    try:
        record = storage.get_run(run_id)
        if record is None:
            raise NotFound(f"no run with id {run_id!r} in {path}")
        members = storage.group_members(record["group"]) if record["group"] else []
        asked = stored_view(record, members)
        check_ended(asked)
        group = []
        for mid in members:
            other = storage.get_run(mid)
            if other is not None:
                group.append(stored_view(other, members))
        out = []
        for member in _members(asked, group):
            check_ended(member)
            rows = storage.read_series(member.id, float(member.scenario["record_rate"]))
            out.append(RunRecord(member, np.asarray(rows, dtype=np.float64)))
        return tuple(out)
    finally:
        storage.close()


def simulated(scenarios: list[Scenario], progress: Callable[[float, float], None] | None = None) -> Shared:
    """Each scenario (one, or a compare pair: the paper's law first) simulated in this
    process and held as a run would be stored: ids ``local-<law>``, no event log.
    ``progress(simulated s so far, in all)`` after each chunk."""
    total = sum(sc.duration for sc in scenarios)
    done, out = 0.0, []
    now = time.time()
    group = "local" if len(scenarios) > 1 else None
    ids = [f"local-{sc.controller.law}" for sc in scenarios]
    for sc, run_id in zip(scenarios, ids):
        sim = Simulation(sc)
        while not sim.done:
            sim.advance(chunk_seconds(sc.duration))
            if progress is not None:
                progress(done + sim.t, total)
        res = sim.result()
        done += sc.duration
        rows = np.column_stack([res.data[c] for c in COLUMNS])
        record: dict[str, Any] = {
            "id": run_id,
            "status": res.status,
            "end_cause": res.end_cause,
            "reason": res.reason,
            "created": now,
            "started": now,
            "finished": time.time(),
            "group": group,
            "scenario": sc.model_dump(mode="json"),
            "metrics": res.metrics,
            "rows": len(rows),
            "t_end": res.t_end,
            "events": [],  # nothing steers a run made here
        }
        out.append(RunRecord(stored_view(record, ids), np.asarray(rows, dtype=np.float64)))
    return tuple(sorted(out, key=lambda r: r.law != "ppc"))


# --- what a request may ask ---------------------------------------------------------------

#: each bounded option: (smallest, largest, unit in words); the refusals name them
BOUNDS: dict[str, tuple[float, float, str]] = {
    "fps": (1, 60, "frames per second"),
    "speed": (0.1, 100, "simulated seconds per second of video"),
    "width": (320, 1920, "pixels"),
    "height": (240, 1080, "pixels"),
    "replay_fps": (1, 30, "frames per simulated second"),
}


class VideoOptions(BaseModel):
    """What a video shows and how: the window of simulated time, its pace and its size."""

    model_config = ConfigDict(frozen=True, populate_by_name=True, extra="forbid")

    t_from: float = Field(0.0, alias="from", description="start of the window, simulated s")
    t_to: float | None = Field(None, alias="to", description="its end, simulated s (None: the run's end)")
    fps: float = Field(30.0, ge=BOUNDS["fps"][0], le=BOUNDS["fps"][1])
    speed: float = Field(1.0, ge=BOUNDS["speed"][0], le=BOUNDS["speed"][1])
    width: int = Field(1280, ge=BOUNDS["width"][0], le=BOUNDS["width"][1])
    height: int = Field(720, ge=BOUNDS["height"][0], le=BOUNDS["height"][1])
    format: Literal["mp4", "webm", "gif"] = "mp4"

    def window(self, end: float) -> tuple[float, float]:
        """(from, to) in simulated s, checked against the run's end ``end``."""
        return check_window(self.t_from, self.t_to, end)

    def times(self, end: float) -> np.ndarray:
        """The simulated time of each frame: from ``from`` in steps of speed / fps, while
        before ``to`` (the last frame at most one step short of it)."""
        a, b = self.window(end)
        step = self.speed / self.fps
        n = max(1, math.floor((b - a) / step + 1e-9))
        return a + step * np.arange(n)

    def key(self) -> str:
        """The options as a cache key's part (every field, in a fixed order)."""
        return ",".join(f"{k}={v}" for k, v in sorted(self.model_dump(by_alias=True).items()))


def _range_text(name: str) -> str:
    lo, hi, unit = BOUNDS[name]
    return f"{refusal.fmt_bound(lo)} .. {refusal.fmt_bound(hi)} {unit}"


def bounded(name: str, value: float, loc: tuple[str, ...]) -> float:
    """``value`` if it lies in ``BOUNDS[name]``, else InvalidInput at ``loc`` naming the range."""
    lo, hi, _ = BOUNDS[name]
    if not (math.isfinite(value) and lo <= value <= hi):
        raise InvalidInput([(loc, f"must be within {_range_text(name)} (got {value:g})")])
    return float(value)


def video_options(raw: dict[str, object], prefix: tuple[str, ...] = ("query",)) -> VideoOptions:
    """``raw`` (query parameters, the CLI's options) as VideoOptions, or InvalidInput (422)
    naming each field (under ``prefix``), its allowed range and the value given."""
    try:
        return VideoOptions.model_validate({k: v for k, v in raw.items() if v is not None})
    except ValidationError as exc:
        errors = []
        for e in exc.errors():
            field = str(e["loc"][0]) if e["loc"] else ""
            field = {"t_from": "from", "t_to": "to"}.get(field, field)
            if field in BOUNDS:
                msg = f"must be within {_range_text(field)} (got {e['input']!r})"
            else:
                msg = sentence(e)
            errors.append(((*prefix, field), msg))
        raise InvalidInput(errors) from None


def check_window(
    t_from: float, t_to: float | None, end: float, prefix: tuple[str, ...] = ("query",)
) -> tuple[float, float]:
    """(from, to) of a window of simulated time within a run that ends at ``end`` s:
    InvalidInput naming ``from`` or ``to`` and the range allowed when it is not."""
    to = end if t_to is None else t_to
    allowed = f"0 .. {end:.2f} s, the run's recorded time"
    errors = []
    if not math.isfinite(t_from) or not 0 <= t_from < end:
        errors.append(((*prefix, "from"), f"must be within {allowed}, and before its end (got {t_from:g})"))
    if not math.isfinite(to) or not 0 < to <= end + 1e-9:
        errors.append(((*prefix, "to"), f"must be within {allowed} (got {to:g})"))
    if not errors and t_from >= to:
        errors.append(((*prefix, "from"), f"must be before to = {to:g} s (got from = {t_from:g} s)"))
    if errors:
        raise InvalidInput(errors)
    return float(t_from), float(min(to, end))
