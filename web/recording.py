"""A run that cannot keep its speed, played from a recording instead (issue 22 item 10).

On a busy machine a paper case asked to play at 10x plays at 3x for minutes. When the
server says a run of the tab is ``busy`` (its frames came late) for ``SLOW_AFTER_S`` wall
seconds in a row (``SlowWatch``), the run panel offers to play it from a recording at the
asked speed:

* a stored run of the same scenario that ran to its end without being steered
  (``find_recording``) is opened in the replay and played at the asked speed;
* without one, the same scenario is recorded at "max" (computed ahead as fast as the server
  can), its progress said as it goes (``recording_text``), and once it has ended it is played
  in the replay at the asked speed, at once: the person asked for exactly that by pressing
  "Record it, then play", so a second button would only ask the same thing again.

The words are plain in demo mode, technical otherwise. On the event loop only.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from typing import Any

from server.model import ControlKind, RunStatus, RunView
from sim_core.scenario import Scenario
from web.runs import Runs

#: a run busy this long in a row (wall s) is offered a recording; a one-frame blip is not
SLOW_AFTER_S = 3.0
#: how many stored runs (newest first) are looked through for a recording of a scenario
SEARCH_RUNS = 500
#: a stored run that ended so is a recording of its scenario: it ran to its own end
RECORDED = frozenset({RunStatus.FINISHED, RunStatus.DIVERGED})


class SlowWatch:
    """Whether the tab's run has been busy for ``after_s`` wall seconds in a row."""

    def __init__(self, after_s: float = SLOW_AFTER_S):
        self.after_s = after_s
        self._since: float | None = None  # when the current busy stretch began

    def frame(self, busy: bool, now: float) -> bool:
        """A frame arrived at ``now`` (monotonic s); True: busy for ``after_s`` in a row."""
        if not busy:
            self._since = None
            return False
        if self._since is None:
            self._since = now
        return now - self._since >= self.after_s

    def reset(self) -> None:
        self._since = None


def canonical(record: dict[str, Any] | Scenario) -> str:
    """A scenario as one canonical JSON text: two runs of the same scenario give the same
    text, whichever way their record was written (defaults filled in, keys sorted)."""
    sc = record if isinstance(record, Scenario) else Scenario.from_record(record)
    return json.dumps(sc.model_dump(mode="json"), sort_keys=True, separators=(",", ":"))


def is_recording_of(run: RunView, scenario: str, laws: int) -> bool:
    """Whether the stored ``run`` recorded ``scenario`` (canonical JSON) as it was set: it
    ran to its own end with no gain change (a pause or a speed change leaves its rows as
    they would be; a gain change does not), as one run of ``laws`` (1, or the compare pair)."""
    if run.live or run.status not in RECORDED:
        return False
    if any(e.type == ControlKind.SET_GAINS for e in run.events):
        return False
    if max(1, len(run.group_members)) != laws:
        return False
    try:
        return canonical(run.scenario) == scenario
    except Exception:  # a record this code no longer reads
        return False


async def find_recording(runs: Runs, scenario: Scenario, laws: int, search: int = SEARCH_RUNS) -> str | None:
    """The id of the newest stored recording of ``scenario`` (its first run, the paper's
    law of a pair), or None."""
    want = canonical(scenario)
    offset, page_size = 0, 100
    while offset < search:
        page = await runs.list_runs(offset, page_size)
        for run in page.data:
            if is_recording_of(run, want, laws):
                return run.group_members[0] if run.group_members else run.id
        if len(page.data) < page_size:
            return None
        offset += page_size
    return None


def speed_label(speed: float) -> str:
    """10.0 -> "10x"."""
    return f"{speed:g}x"


def offer_text(plain: bool, asked: float, found: bool) -> str:
    """The words above the offer's button (the speed it plays at is the Speed line's)."""
    if plain:
        if found:
            return (
                f"This computer is too busy to show it at {speed_label(asked)}. A recording of it is ready."
            )
        return (
            f"This computer is too busy to show it at {speed_label(asked)}. It can record it first, "
            "as fast as it can, then play the recording at that speed."
        )
    if found:
        return (
            f"The server cannot keep {speed_label(asked)}: a stored run of the same scenario "
            "ran to its end, and can be replayed at that speed."
        )
    return (
        f"The server cannot keep {speed_label(asked)}: no stored run of this scenario. It can "
        'be computed at speed "max" first, then replayed at the asked speed.'
    )


def offer_label(plain: bool, asked: float, found: bool) -> str:
    """The offer's button (demo mode's large type holds about 22 characters on it)."""
    speed = speed_label(asked)
    if plain:
        return f"Play recording at {speed}" if found else f"Record, play at {speed}"
    return f"Play the recording at {speed}" if found else f"Record it, then play at {speed}"


def recording_text(plain: bool, t: float, duration: float, asked: float) -> str:
    """What the tab says while a recording is computed: how far it has got."""
    if plain:
        return (
            f"Recording: {t:.0f} of {duration:.0f} s done. It will play at {speed_label(asked)} "
            "as soon as it is ready."
        )
    return (
        f'Recording at speed "max": {t:.0f} of {duration:.0f} s computed. The replay plays at '
        f"{speed_label(asked)} when it has ended."
    )


def playing_text(plain: bool, run_id: str, asked: float) -> str:
    """What the tab says as it plays a recording in the replay."""
    if plain:
        return f"Playing the recording at {speed_label(asked)}."
    return f"Replaying stored run `{run_id}` at {speed_label(asked)} (the timeline under the plots)."


def recording_failed(plain: bool, runs: Sequence[RunView]) -> str:
    """A recording that ended without reaching its end (cancelled, failed)."""
    run = runs[0]
    if plain:
        return "The recording stopped before its end, so there is nothing to play."
    return (
        f"Recording run `{run.id}` ended {run.status}: {run.reason or 'no reason given'}; nothing to replay."
    )
