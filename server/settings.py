"""Settings of the run service: every one can be set as ``AUV_PPC_<NAME>`` in the environment.

``auv-ppc serve --host/--port/--data-dir`` override the environment for those three. The
limits are here too: every one is enforced as a clear 4xx (or a websocket ``error``
message), never as a crash.
"""

from __future__ import annotations

import math
import os
from pathlib import Path
from typing import Annotated, Any, Literal

from pydantic import Field, field_validator, model_validator
from pydantic_settings import BaseSettings, NoDecode, SettingsConfigDict

from server.model import MIN_FRAME_RATE

CGROUP_ROOT = Path("/sys/fs/cgroup")
PROC_SELF_CGROUP = Path("/proc/self/cgroup")


def _read(path: Path) -> str | None:
    try:
        return path.read_text().strip()
    except OSError:
        return None


def _own_cgroup(proc_cgroup: Path, controller: str | None) -> str:
    """This process's cgroup path from ``/proc/self/cgroup``: the unified (v2) line's for
    ``controller=None``, else the v1 line that lists ``controller`` (``"/"`` if none)."""
    for line in (_read(proc_cgroup) or "").splitlines():
        if line.count(":") < 2:
            continue
        _, controllers, path = line.split(":", 2)
        names = controllers.split(",") if controllers else []
        if (controller is None and not names) or (controller is not None and controller in names):
            return path or "/"
    return "/"


def _dirs(mount: Path, cgroup: str) -> list[Path]:
    """The cgroup's directory and its ancestors' up to the mount, innermost first. In a
    container the mount is its own cgroup (a cgroup namespace), and ``cgroup`` may not exist
    below it: then only the mount's own directory counts."""
    parts = [p for p in cgroup.split("/") if p]
    dirs = [mount.joinpath(*parts[:i]) for i in range(len(parts), 0, -1)]
    return [d for d in dirs if d.is_dir()] + [mount]


def cpu_quota(cgroup_root: Path = CGROUP_ROOT, proc_cgroup: Path = PROC_SELF_CGROUP) -> float | None:
    """CPUs the CFS bandwidth limit allows this process (quota / period), or None for none.

    cgroup v2: ``cpu.max`` (``"max 100000"`` or ``"150000 100000"``); v1: ``cpu.cfs_quota_us``
    (``-1`` for none) over ``cpu.cfs_period_us`` in the ``cpu`` hierarchy. A limit anywhere
    from the process's cgroup up to the mount applies, so the smallest is taken.
    """
    quotas: list[float] = []
    unified = cgroup_root / "cgroup.controllers"
    if unified.exists():  # v2 mounted at the root
        for d in _dirs(cgroup_root, _own_cgroup(proc_cgroup, None)):
            fields = (_read(d / "cpu.max") or "").split()
            if len(fields) == 2 and fields[0] != "max":
                try:
                    quota, period = float(fields[0]), float(fields[1])
                except ValueError:
                    continue
                if quota > 0 and period > 0:
                    quotas.append(quota / period)
    else:  # v1: the cpu controller's own mount ("cpu" or the joined "cpu,cpuacct")
        mounts = [cgroup_root / n for n in ("cpu", "cpu,cpuacct", "cpuacct,cpu")]
        for mount in (m for m in mounts if m.is_dir()):
            for d in _dirs(mount, _own_cgroup(proc_cgroup, "cpu")):
                try:
                    quota = float(_read(d / "cpu.cfs_quota_us") or "-1")
                    period = float(_read(d / "cpu.cfs_period_us") or "0")
                except ValueError:
                    continue
                if quota > 0 and period > 0:
                    quotas.append(quota / period)
            break
    return min(quotas) if quotas else None


def default_workers(affinity: int | None = None, quota: float | None = None) -> int:
    """One worker per CPU this process may use: the CPUs it may run on (``sched_getaffinity``:
    a ``--cpuset-cpus`` or ``taskset``), capped by the CPU quota (a ``--cpus``), at least one.

    A fractional quota is rounded down: each worker simulates flat out, so a worker more than
    the quota pays for would only slow every run (the kernel throttles them all), and the rest
    of the quota is left to the web process. ``None`` reads this process's affinity and cgroup.
    """
    if affinity is None:
        affinity = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1
    if quota is None:
        quota = cpu_quota()
    cpus = affinity if quota is None else min(affinity, math.floor(quota))
    return max(1, cpus)


#: host names that are this machine's loopback interface
LOOPBACK_HOSTS = ("localhost", "127.0.0.1", "::1")
#: bind addresses meaning every interface
ANY_HOSTS = ("", "0.0.0.0", "::")


def is_loopback(host: str) -> bool:
    """``host`` (a bind address or a name) is this machine's loopback interface only."""
    h = host.strip().strip("[]").lower()
    return h in LOOPBACK_HOSTS or h.startswith("127.")


def default_data_dir() -> Path:
    """``$XDG_DATA_HOME/auv-ppc`` (``~/.local/share/auv-ppc``)."""
    base = os.environ.get("XDG_DATA_HOME") or Path.home() / ".local" / "share"
    return Path(base) / "auv-ppc"


class Settings(BaseSettings):
    """The service's configuration (environment prefix ``AUV_PPC_``)."""

    model_config = SettingsConfigDict(env_prefix="AUV_PPC_", extra="ignore", frozen=True)

    # --- where ------------------------------------------------------------------------
    host: str = Field("127.0.0.1", description="interface to listen on")
    port: int = Field(8000, ge=0, le=65535, description="TCP port (0: any free port)")
    data_dir: Path = Field(
        default_factory=default_data_dir, description="directory of the SQLite database (runs.sqlite3)"
    )
    log_level: Literal["critical", "error", "warning", "info", "debug"] = "info"
    demo_mode: Literal["first-visit", "always", "never"] = Field(
        "first-visit",
        description=(
            "which new dashboard tabs start in demo mode (plain words, paced runs): a browser's "
            "first visit only, or always (a presenter's server: a rehearsal does not turn it "
            "off), or never; a visitor's /?demo=1 or /?demo=0 wins, and is kept"
        ),
    )

    # --- access (server.security: README "Security") ---------------------------------
    token: str | None = Field(
        None,
        min_length=8,
        max_length=512,
        description=(
            "the server's token, which lets a client in: required off loopback; `auv-ppc serve` "
            "generates one when it is required and not given; also the admin's unless admin_token is set"
        ),
    )
    admin_token: str | None = Field(
        None,
        min_length=8,
        max_length=512,
        description=(
            "a token that may control and delete every run, and lets its holder in; when set, the "
            "server token no longer does: each client controls the runs it started (their control "
            "tokens). Unset: the server token is the admin's (one user, as in Jupyter)"
        ),
    )
    users_file: Path | None = Field(
        None,
        description=(
            "a users file (server.users: NAME and the SHA-256 of their token a line, made by "
            "`auv-ppc user add NAME`): each user's token lets them in, and is their own client for "
            "the quotas and the owner of the runs and studies they start; read at start"
        ),
    )
    open_on_loopback: bool = Field(
        True, description="a server bound to a loopback address needs no token (unless one is given)"
    )
    allowed_hosts: Annotated[list[str], NoDecode] = Field(
        default_factory=list,
        description=(
            "Host header names accepted besides the bind address, localhost, 127.0.0.1 and ::1 "
            "(comma-separated; '*' any; '.example.org' that domain and its subdomains); a server "
            "bound to every interface accepts any Host unless this is set"
        ),
    )
    allowed_origins: Annotated[list[str], NoDecode] = Field(
        default_factory=list,
        description=(
            "origins (scheme://host[:port]) whose pages may open the websockets and send "
            "state-changing requests, besides the server's own (comma-separated; '*' any)"
        ),
    )

    # --- connections (server.listener, under `auv-ppc serve`) --------------------------
    max_connections: int = Field(
        2048,
        ge=1,
        le=1_000_000,
        description=(
            "open connections in all; beyond, a new one is reset as soon as it is accepted "
            "(lowered at start to fit the file-descriptor limit, whose soft value is raised to "
            "the hard one)"
        ),
    )
    max_connections_per_address: int = Field(
        128,
        ge=1,
        le=1_000_000,
        description="open connections from one peer address; beyond, a new one is reset as it is accepted",
    )
    header_read_timeout_s: float = Field(
        10.0,
        gt=0,
        le=3600,
        description=(
            "seconds a request's line and headers may take to arrive, counted from the "
            "connection's start or the previous response; beyond, a 408 and the connection closed"
        ),
    )
    body_read_timeout_s: float = Field(
        30.0,
        gt=0,
        le=3600,
        description=(
            "seconds a request's body may take to arrive after its headers; beyond, the connection is closed"
        ),
    )

    # --- workers and runs -------------------------------------------------------------
    workers: int = Field(
        default_factory=default_workers,
        ge=1,
        le=256,
        description=(
            "worker processes, each hosting many live runs (default: the CPUs this process may "
            "use, its affinity capped by the cgroup's CPU quota, rounded down, at least 1)"
        ),
    )
    max_runs_per_worker: int = Field(
        64,
        ge=1,
        le=10_000,
        description="live runs one worker hosts at most (each holds its recorded series in memory)",
    )
    worker_nice: int = Field(
        5,
        ge=0,
        le=19,
        description=(
            "how much lower the run workers' CPU priority is than the server's (a nice "
            "increment): when the cores are full, the server's event loop (health, controls, "
            "the frames it relays) is scheduled first, the simulations a moment later; 0 "
            "gives them the same priority"
        ),
    )
    worker_load_limit: float = Field(
        0.8,
        gt=0,
        le=1.0,
        description=(
            "cores of a worker that paced runs may commit (speed x measured CPU per simulated "
            "second); a run that would go beyond on every worker waits in the queue"
        ),
    )
    chunk_budget_s: float = Field(
        0.25,
        gt=0,
        le=600,
        description=(
            "CPU seconds one chunk of a run (1 / frame_rate simulated s) may take; a run that "
            "needs more is ended (end cause chunk_budget) so it cannot hold up the others"
        ),
    )
    max_queued_runs: int = Field(
        16, ge=0, le=10_000, description="runs waiting for CPU on a worker before POST is a 429"
    )
    max_rows_per_run: int = Field(
        360_000, ge=1, le=2_000_000, description="duration x record_rate of one run, rows"
    )
    max_events_per_run: int = Field(1000, ge=1, le=1_000_000, description="control messages recorded per run")
    frame_rate: float = Field(
        30.0,
        ge=MIN_FRAME_RATE,
        le=1000,
        description="default frames per simulated second (= per wall second at speed 1x)",
    )
    max_frame_rate: float = Field(
        120.0, ge=MIN_FRAME_RATE, le=1000, description="largest frame_rate a run may ask"
    )
    max_speed: float = Field(
        1000.0, ge=0.1, le=1e6, description="largest finite speed factor; 'max' (unpaced) is always allowed"
    )
    cancel_grace_s: float = Field(
        1.0,
        gt=0,
        le=60,
        description="a worker that has not stopped a cancelled run by then is killed and replaced",
    )
    control_timeout_s: float = Field(
        2.0, gt=0, le=60, description="REST controls wait this long for the worker's ack"
    )
    shutdown_grace_s: float = Field(
        3.0, gt=0, le=120, description="at shutdown, live runs get this long to save"
    )
    warmup: bool = Field(True, description="workers compile the simulation before taking runs")
    pause_timeout_s: float = Field(
        600.0,
        gt=0,
        le=7 * 86_400,
        description="a run paused this long is cancelled (end cause paused_timeout), freeing its worker",
    )

    # --- per client (server.quotas.client_key: a user, a known token, else the address) ---
    max_runs_per_client: int = Field(
        4, ge=1, le=10_000, description="queued, running and paused runs of one client; beyond, a 429"
    )
    spec_check_budget_s: float = Field(
        10.0,
        gt=0,
        le=600,
        description=(
            "seconds a study spec's per-value checks (a Scenario validation per axis value, run "
            "in a checker process, never by the server's interpreter) may take; beyond, the "
            "checker is killed and the answer is a 422 naming the budget"
        ),
    )
    spec_checkers: int = Field(
        2,
        ge=1,
        le=64,
        description=(
            "checker processes that check study specs' values at once (server.studies.checks); "
            "more specs wait for a free one, their budget counting from when it starts"
        ),
    )
    max_bad_tokens_per_minute: int = Field(
        10,
        ge=1,
        le=10_000,
        description=(
            "wrong tokens one address may send in a minute; beyond, every request of that "
            "address that needs the token is a 429 (Retry-After) until the minute has passed"
        ),
    )
    max_creations_per_minute: float = Field(
        30.0, gt=0, le=1e6, description="runs one client may start per minute (token bucket), on average"
    )
    creation_burst: int = Field(
        10,
        ge=1,
        le=10_000,
        description="runs one client may start at once before the per-minute rate holds",
    )

    # --- exports and replays ----------------------------------------------------------
    max_concurrent_exports: int = Field(
        8, ge=1, le=1000, description="CSV/JSON downloads streaming at once; beyond, a 429"
    )
    read_chunk_rows: int = Field(
        2048,
        ge=16,
        le=1_000_000,
        description="rows an export or a replay reads from storage at a time (its memory: ~160 B a row)",
    )

    # --- shared outputs: videos, replay files, summaries (web.share) --------------------
    max_concurrent_renders: int = Field(
        1,
        ge=1,
        le=64,
        description=(
            "videos, replay files and run summaries drawn at once (each on a thread of its own, "
            "off the event loop); beyond, a 429 (one already cached is served at once)"
        ),
    )
    max_video_frames: int = Field(
        18_000,
        ge=1,
        le=1_000_000,
        description="frames one video may have ((to - from) / speed x fps); beyond, a 422",
    )
    render_cache_mb: float = Field(
        512.0,
        ge=0,
        le=2**24,
        description=(
            "disk the rendered outputs may use in DATA_DIR/renders, MiB; beyond, the least recently "
            "served are deleted (0: none is kept)"
        ),
    )

    # --- disk -------------------------------------------------------------------------
    max_storage_mb: float = Field(
        2048.0, gt=0, le=2**24, description="storage quota: the database's pages in use, MiB"
    )
    storage_policy: Literal["refuse", "retire"] = Field(
        "refuse",
        description=(
            "at the quota: refuse new runs (507), or retire (delete) the oldest ended runs to make room"
        ),
    )

    # --- studies and tuning (server.studies) -------------------------------------------
    study_workers: int = Field(
        1,
        ge=1,
        le=256,
        description=(
            "processes of the local pool a study (or a tune) runs its samples on, besides the run "
            "workers; unused when dask_scheduler is set"
        ),
    )
    dask_scheduler: str | None = Field(
        None,
        max_length=500,
        description=(
            "a Dask scheduler (tcp://HOST:PORT) that runs the studies' samples instead of the local "
            "pool (the environment's AUV_PPC_DASK_SCHEDULER, as for `auv-ppc study run`)"
        ),
    )
    max_study_samples: int = Field(
        20_000,
        ge=1,
        le=100_000,
        description="samples one study may have (grid points x samples); beyond, a 422",
    )
    max_tune_trials: int = Field(200, ge=1, le=10_000, description="trials one tune may ask; beyond, a 422")
    max_concurrent_studies: int = Field(
        4,
        ge=1,
        le=64,
        description=(
            "studies and tunes running at once (server-wide); beyond, a 429 with Retry-After. "
            "Running studies and tunes share the study_workers' turns, client by client "
            "(server.studies.fair)"
        ),
    )
    max_studies_per_client: int = Field(
        1, ge=1, le=64, description="studies and tunes one client may have running; beyond, a 429"
    )
    study_cpu_budget_s: float = Field(
        14_400.0,
        gt=0,
        le=365 * 86_400,
        description=(
            "seconds of study-worker time one client's studies and tunes may use in any 24 h; beyond, "
            "its running study or tune ends interrupted and a new one is a 429 with Retry-After"
        ),
    )

    # --- dashboard --------------------------------------------------------------------
    dashboard: bool = Field(
        True, description="serve the viser dashboard at / (its viser server listens on loopback only)"
    )
    dashboard_port: int = Field(
        0, ge=0, le=65535, description="loopback port of the viser server (0: any free port)"
    )

    # --- websockets -------------------------------------------------------------------
    max_clients_per_run: int = Field(32, ge=1, le=10_000)
    max_ws_message_bytes: int = Field(
        65_536, ge=256, le=16 * 2**20, description="largest client message; larger ones get an error"
    )
    ws_queue_messages: int = Field(
        64, ge=2, le=100_000, description="outgoing messages queued per client before conflation"
    )
    ws_conflated_rows: int = Field(
        64, ge=2, le=100_000, description="rows kept when a slow client's frames are conflated"
    )
    ws_drop_after_s: float = Field(
        5.0,
        gt=0,
        le=3600,
        description="a client behind (conflated, queue never drained) for this long is dropped",
    )
    history_rows: int = Field(
        3000, ge=1, le=1_000_000, description="rows a client joining a run late gets first"
    )
    history_message_rows: int = Field(500, ge=1, le=100_000, description="rows per history frames message")
    max_request_bytes: int = Field(1_048_576, ge=1024, le=2**30, description="largest REST request body")

    @field_validator("token", "admin_token", "dask_scheduler", "users_file", mode="before")
    @classmethod
    def _empty_token_is_none(cls, v: Any) -> Any:
        return None if isinstance(v, str) and not v.strip() else v

    @field_validator("allowed_hosts", "allowed_origins", mode="before")
    @classmethod
    def _comma_separated(cls, v: Any) -> Any:
        """A list, or a string (the environment's): comma-separated, or a JSON list."""
        if isinstance(v, str):
            text = v.strip()
            if text.startswith("["):
                import json

                return json.loads(text)
            return [p.strip() for p in text.split(",") if p.strip()]
        return v

    @property
    def token_required(self) -> bool:
        """Off loopback always; on loopback if ``open_on_loopback`` is off or a token was given."""
        return self.token is not None or not self.open_on_loopback or not is_loopback(self.host)

    @model_validator(mode="after")
    def _frame_rate_in_range(self):
        if self.frame_rate > self.max_frame_rate:
            raise ValueError(
                f"frame_rate ({self.frame_rate}) must be <= max_frame_rate ({self.max_frame_rate})"
            )
        return self

    @model_validator(mode="after")
    def _two_tokens(self):
        if self.admin_token is not None and self.admin_token == self.token:
            raise ValueError(
                "admin_token must differ from token (one token for both: leave admin_token unset)"
            )
        return self

    @property
    def database_path(self) -> Path:
        return Path(self.data_dir) / "runs.sqlite3"

    @property
    def render_cache_dir(self) -> Path:
        """Where rendered videos, replay files and summaries are kept (web.share)."""
        return Path(self.data_dir) / "renders"

    @property
    def study_database_path(self) -> Path:
        """The study database: the file `auv-ppc study` uses in the same data directory."""
        return Path(self.data_dir) / "studies.sqlite3"
