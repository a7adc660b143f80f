"""A tab (web.session.Session) driven without a browser: a real run service and a real viser
server, the tab built on the server's shared GUI and scene (auv_ppc.bench.tabs.BenchClient)."""

from __future__ import annotations

import asyncio
import dataclasses
import time

import pytest
import viser

from auv_ppc.bench.tabs import BenchClient
from server.model import RunOptions, RunStatus
from server.service import RunService
from sim_core.presets import load_preset, with_overrides
from tests.server.conftest import test_settings
from web import live, panels, plain, sentences, wording
from web.app import viser_quiet
from web.columns import COL
from web.scene import SWAY_HALF_M
from web.session import Session

pytestmark = pytest.mark.timeout(180)


async def _until(pred, timeout: float, what: str) -> None:
    deadline = time.monotonic() + timeout
    while not pred():
        assert time.monotonic() < deadline, f"timed out waiting for {what}"
        await asyncio.sleep(0.02)


def _with_tab(tmp_path, body, demo: bool = False, client_key: str | None = None, **settings) -> None:
    async def main() -> None:
        service = RunService(test_settings(tmp_path, **{"workers": 1, "warmup": False, **settings}))
        await service.start()
        with viser_quiet():
            server = await asyncio.to_thread(viser.ViserServer, host="127.0.0.1", port=0, verbose=False)
        try:
            await _until(lambda: service.health().workers.ready == 1, 120, "the worker")
            session = Session(
                service, asyncio.get_running_loop(), BenchClient(server), demo=demo, client_key=client_key
            )
            try:
                await body(service, session)
            finally:
                await session.stop_runs()
                session.close()
        finally:
            with viser_quiet():
                await asyncio.to_thread(server.stop)
            await service.stop()

    asyncio.run(main())


def test_a_users_tab_says_who_they_are_and_starts_runs_as_them(tmp_path):
    # issue 25 item 3: the page shows who you are (a user of serve --users, server.users)
    async def body(service: RunService, session: Session) -> None:
        assert session.signed_in.visible and session.signed_in.content == "Signed in as **alice\\_1**"
        sc = with_overrides(load_preset("demo-circle"), {"duration": 30.0})
        runs = await session.play_scenario(sc, "mine")
        assert service.lifecycle.runs[runs[0].id].client == "user:alice_1"

    _with_tab(tmp_path, body, client_key="user:alice_1")


def test_a_tab_of_no_user_says_nothing_of_who_it_is(tmp_path):
    async def body(service: RunService, session: Session) -> None:
        assert not session.signed_in.visible and session.signed_in.content == ""

    _with_tab(tmp_path, body, client_key="addr:127.0.0.1")


def test_play_scenario_starts_the_scenario_as_the_tabs_own_live_run_under_its_label(tmp_path):
    async def body(service: RunService, session: Session) -> None:
        sc = with_overrides(load_preset("demo-circle"), {"duration": 30.0})
        runs = await session.play_scenario(sc, "Study 4, sample 7")
        assert len(runs) == 1
        stored = await service.get(runs[0].id)
        assert stored.scenario["name"] == "demo-circle" and stored.scenario["duration"] == 30.0
        assert session.ui.status_md.content == "Running **Study 4, sample 7**."
        track = session.tracks[runs[0].id]
        assert track.owned  # the tab's Stop steers it
        await _until(lambda: session.ui.sim_time.value > 0.0, 60, "the run to be drawn")
        await session.stop_runs()
        await _until(lambda: session.live.all_final, 30, "the run to stop")
        assert (await service.get(runs[0].id)).status == "cancelled"

    _with_tab(tmp_path, body)


def test_a_click_on_run_is_said_at_once_and_run_waits_while_the_service_answers(tmp_path):
    """Issue 20: in a full room a click waited seconds for the service, and the page went on
    saying "Ready." with Run offered. The click is taken on the loop's first turn: Run waits
    and the line says which run is asked for; a refusal offers Run again."""

    async def body(service: RunService, session: Session) -> None:
        answer = asyncio.Event()
        start = session.runs.start

        async def slow_start(*args, **kwargs):
            await answer.wait()  # the service has not answered yet
            return await start(*args, **kwargs)

        session.runs.start = slow_start  # type: ignore[method-assign]
        task = asyncio.get_running_loop().create_task(session._run())
        await _until(lambda: session.ui.status_md.content != "Ready.", 10, "the click to be said")
        assert session.ui.status_md.content.startswith("Starting **")
        assert session.ui.run_btn.disabled
        answer.set()
        await task
        assert session.ui.status_md.content.startswith("Running **")
        await session.stop_runs()

        async def refused(*args, **kwargs):
            raise RuntimeError("too many runs")

        session.runs.start = refused  # type: ignore[method-assign]
        with pytest.raises(RuntimeError):
            await session._run()
        assert not session.ui.run_btn.disabled  # Run is offered again; the bridge says why

    _with_tab(tmp_path, body)


def test_a_runs_first_movement_is_drawn_at_once_whatever_the_draw_budget(tmp_path, monkeypatch):
    """Issue 20: a run's first rows (its start, at t = 0) were drawn at once, its next ones
    only after the draw budget's interval: in a full room the first movement a person saw
    came seconds after the run had moved."""
    monkeypatch.setattr(live.DRAWS, "interval", lambda: 1e9)  # a room that never draws

    async def body(service: RunService, session: Session) -> None:
        sc = with_overrides(load_preset("demo-circle"), {"duration": 600.0})
        await session.play_scenario(sc, "mine")
        await _until(lambda: session.ui.sim_time.value > 0.0, 60, "the run's first movement")
        track = session.live.first
        assert track is not None and not track.final  # drawn live, not by the run's end

    _with_tab(tmp_path, body)


def test_a_played_scenario_shows_its_own_gains_in_the_gains_folder(tmp_path):
    # issue 22 item 2: "Run with these gains" (K2 = 116.9) left the K2 box at 50, and its
    # slider would have steered the run from there
    async def body(service: RunService, session: Session) -> None:
        sc = with_overrides(load_preset("demo-circle"), {"duration": 30.0, "controller.gains.K2": 116.9})
        await session.play_scenario(sc, "Tune 2, best trial")
        labels = [b.label for b in session.gains.boxes]
        k2 = session.gains.boxes[labels.index("K2 =")]
        assert k2.value == "116.9"
        assert session.form.gains.read()["K2"] == 116.9

    _with_tab(tmp_path, body)


def test_a_gain_box_reads_scientific_notation_as_written_and_names_what_it_refuses(tmp_path):
    # issue 22 item 1: "1e12" in the K2 box became 112 without a word
    async def body(service: RunService, session: Session) -> None:
        labels = [b.label for b in session.gains.boxes]
        k2 = session.gains.boxes[labels.index("K2 =")]
        k2.value = "1e12"  # as the browser sends it: through the box's callback
        session._entries.flush()
        assert k2.value == "50" and session.form.gains.read()["K2"] == 50.0
        assert "K2 = 1e12 not accepted" in session.gains.note.content
        k2.value = "twelve"
        session._entries.flush()
        assert k2.value == "50"
        assert "K2 = twelve not accepted:** 'twelve' is not a number" in session.gains.note.content
        k2.value = "1.2e3"
        session._entries.flush()
        assert session.form.gains.read()["K2"] == 1200.0
        assert session.gains.note.content == ""

    _with_tab(tmp_path, body)


def test_history_filters_its_runs_and_deletes_the_tabs_own_ended_run_only(tmp_path):
    # issue 22 item 12: History had no Delete, and no filter
    async def body(service: RunService, session: Session) -> None:
        tabs = session.tabs
        short = with_overrides(load_preset("demo-circle"), {"duration": 3.0})
        mine = await session.play_scenario(short, "mine")
        await _until(lambda: session.live.all_final, 120, "the tab's run to end")
        other = await service.create(
            with_overrides(load_preset("paper-case-1"), {"duration": 3.0}), RunOptions(speed="max")
        )
        while (await service.get(other.id)).status.live:
            await asyncio.sleep(0.05)
        tabs.history_filter.value = "circle"  # its callback refreshes the list
        await session.history.refresh()
        assert [r.id for r in session.history._listed.values()] == [mine[0].id]
        assert "1 of the newest 2 match the filter" in tabs.history_md.content
        tabs.history_filter.value = "Case 1  FINISHED"  # every word, in any case
        await session.history.refresh()
        assert [r.id for r in session.history._listed.values()] == [other.id]
        # another client's run: refused in words, kept
        tabs.run_id_in.value = other.id
        await session.history.delete()
        assert "was not started in this tab" in tabs.history_md.content
        assert (await service.get(other.id)).id == other.id
        # the tab's own: deleted, and gone from the list
        tabs.history_filter.value = ""
        tabs.run_id_in.value = mine[0].id
        await session.history.delete()
        assert tabs.history_md.content.startswith(f"Deleted run `{mine[0].id}`.")
        assert (await service.list_runs(0, 10)).count == 1
        assert mine[0].id not in [r.id for r in session.history._listed.values()]

    _with_tab(tmp_path, body)


def test_history_renames_the_tabs_own_run_and_its_label_is_listed_and_filtered(tmp_path):
    # issue 22 item 12: History had no Rename (a label of the person's own)
    async def body(service: RunService, session: Session) -> None:
        tabs, history = session.tabs, session.history
        short = with_overrides(load_preset("demo-circle"), {"duration": 3.0})
        mine = await session.play_scenario(short, "mine")
        await _until(lambda: session.live.all_final, 120, "the tab's run to end")
        other = await service.create(short, RunOptions(speed="max"))
        while (await service.get(other.id)).status.live:
            await asyncio.sleep(0.05)
        await history.refresh()
        picked = next(k for k, r in history._listed.items() if r.id == mine[0].id)
        tabs.history.value = picked  # its id into the Run id box
        assert tabs.run_id_in.value == mine[0].id and tabs.label_in.value == ""
        tabs.label_in.value = "  slow\nturn   A "
        await history.rename()
        assert tabs.history_md.content.startswith(f"Run `{mine[0].id}` is now “slow turn A”.")
        assert (await service.get(mine[0].id)).label == "slow turn A"
        assert tabs.label_in.value == "slow turn A"
        listed = next(k for k, r in history._listed.items() if r.id == mine[0].id)
        assert listed.startswith("“slow turn A” · ")
        tabs.history_filter.value = "TURN a"  # its callback refreshes the list
        await history.refresh()
        assert [r.id for r in history._listed.values()] == [mine[0].id]
        # picking it again puts its label in the box, to be edited
        tabs.label_in.value = ""
        assert tabs.history.value == listed
        history.chosen()  # (the dropdown's callback: its value is the one it holds already)
        assert tabs.label_in.value == "slow turn A"
        # another client's run: refused in words, its label unchanged
        tabs.run_id_in.value, tabs.label_in.value = other.id, "not mine"
        await history.rename()
        assert "was not started in this tab, so it cannot rename it" in tabs.history_md.content
        assert (await service.get(other.id)).label is None
        # too long: said, nothing stored
        tabs.run_id_in.value, tabs.label_in.value = mine[0].id, "x" * 81
        await history.rename()
        assert tabs.history_md.content == "Not renamed: a label is at most 80 characters; this one has 81."
        assert (await service.get(mine[0].id)).label == "slow turn A"
        # an empty label clears it
        tabs.label_in.value = " "
        await history.rename()
        assert tabs.history_md.content.startswith(f"Run `{mine[0].id}` has no label now.")
        assert (await service.get(mine[0].id)).label is None
        assert "(no run matches the filter)" in tabs.history.options

    _with_tab(tmp_path, body)


def test_an_out_of_range_entry_is_refused_and_the_input_keeps_its_value(tmp_path):
    async def body(service: RunService, session: Session) -> None:
        duration = session.scenario_in.duration
        before = duration.value
        duration.value = -3.0  # as the browser would send it: on the loop, through its callback
        session._entries.flush()  # what the settle timer does once typing pauses
        assert duration.value == before
        note = session.scenario_in.note.content
        assert "Duration (s): -3 not accepted" in note and "more than 0 and at most 3,600" in note
        # a refusal that is not a range (the funnel widens) stays, and Run starts nothing
        end = session.scenario_in.funnel["x"].end
        end.value = (5.0, 0.1)
        session._entries.flush()
        assert end.value == (5.0, 0.1)
        assert "A run would be refused" in session.scenario_in.note.content
        count = (await service.list_runs(0, 1)).count
        await session._run()
        assert session.ui.status_md.content.startswith("**Cannot run:** funnel.x: ebar_inf (5.0)")
        assert (await service.list_runs(0, 1)).count == count

    _with_tab(tmp_path, body)


def test_a_demo_divergence_puts_try_the_fix_under_the_plain_sentence_and_shortens_the_intro(tmp_path):
    """Demo mode's words after Case 1 is lost: the status holds the run and the plain sentence
    only, the button comes next, and what the fix does is said under the button (all of it
    in the status pushed the button below the fold at 1280x800); the intro has lost its
    "Press Run" once a run has played."""

    async def body(service: RunService, session: Session) -> None:
        ui = session.ui
        assert ui.caption.content == panels.DEMO_CAPTION
        ui.preset.value = plain.PLAIN_PRESET_LABELS["paper-case-1"]  # demo mode's words
        session.load_preset()  # what the dropdown's callback does
        session._set_speed_value("as fast as possible")  # the words, not the demo's pace
        await session._run()
        assert ui.caption.content == panels.DEMO_CAPTION_PLAYED
        await _until(lambda: session.live.all_final and ui.fix_btn.visible, 120, "Case 1 to end")
        status = ui.status_md.content
        assert status.startswith("**Paper, case 1, as published**")
        assert "The new controller lost the vehicle after 24 seconds" in status
        assert "Try the fix" not in status and "K2 = 1200" not in status
        assert ui.fix_md.content == sentences.fix_sentence(sentences.SWAY_FIX, plain=True)
        assert "docs/reproduction" not in ui.fix_md.content  # demo mode: no pointer to the notes
        assert ui.details_folder.visible and "|X_d2 - v|" in ui.details_md.content
        assert "Try the fix: K2 = 1200, delta = 0.02." in ui.details_md.content
        # the shorter intro stays while demo mode is toggled off and on again
        session.set_demo(False)
        assert ui.caption.content == panels.PLAIN_CAPTION
        session.set_demo(True)
        assert ui.caption.content == panels.DEMO_CAPTION_PLAYED
        # pressing the button sets the gains and takes its explanation away with it, and the
        # scene's sentence of the lost run (issue 22 item 6: it stayed)
        assert session.scene.divergence_marked
        session._apply_fix()
        assert not ui.fix_btn.visible and ui.fix_md.content == ""
        assert not session.scene.divergence_marked
        assert ui.status_md.content.startswith("The fix is set")

    _with_tab(tmp_path, body, demo=True)


def test_case_1_compared_the_ended_paper_law_is_said_to_have_ended_and_a_new_run_clears_it(tmp_path):
    """Case 1 beside the comparison law: the paper's law is lost at ~24 s, the comparison law
    runs on to the end. The tab's time and plots go on with it, and every panel's legend
    says the paper's law ended (its series is held at its last value); a new run clears it."""

    async def body(service: RunService, session: Session) -> None:
        ui, plots = session.ui, session.plots
        ui.preset.value = wording.PRESET_LABELS["paper-case-1"]
        session.load_preset()
        session._set_speed_value("as fast as possible")
        ui.compare.value = True
        said: list[str] = []  # every status the tab shows, in order
        say = session.say
        session.say = lambda text: (said.append(text), say(text))[1]  # type: ignore[method-assign]
        await session._run()
        await _until(lambda: session.live.all_final, 150, "the pair to end")
        ppc, com = session.tracks.values()
        # while the comparison law ran on, the status said that the paper's law had ended,
        # why and when (it said "Running ... beside the comparison law" to the pair's end)
        one_ended = [s for s in said if "runs on" in s]
        assert one_ended, said
        assert "The paper's law lost the vehicle" in one_ended[0], one_ended
        assert one_ended[0].endswith("The comparison law (51) runs on."), one_ended
        # at the pair's end: the comparison law ran to its end with its errors out of their
        # funnels (Case 1's e_x of about -2.5 m against bounds near 0), and is not said to
        # have held them
        assert com.margin is not None and com.margin < 0, com.metrics
        assert "The comparison law ran to the end" in ui.status_md.content, ui.status_md.content
        assert "left their funnels" in ui.status_md.content
        assert ppc.status == "diverged" and 20.0 < ppc.t < 30.0, (ppc.status, ppc.t)
        assert com.t > ppc.t + 60.0  # the comparison law ran on
        assert ui.sim_time.value == pytest.approx(com.t, abs=0.01)  # the time goes on with it
        assert plots.layers.ended == {"ppc": pytest.approx(ppc.t)}
        word = f"ended at {ppc.t:.1f} s"
        for key in ("e_x", "e_y", "e_psi", "tau", "pick1"):
            labels = [s["label"] for s in plots.panels[key].handle.series]
            assert any(word in lb and "paper (32)" in lb for lb in labels), (key, labels)
            assert not any("comparison (51)" in lb and "ended" in lb for lb in labels), (key, labels)
        e_y = plots.panels["e_y"].handle.data
        assert e_y[0][-1] == pytest.approx(com.t, abs=0.01)  # drawn to the comparison law's end
        # a new run alone: nothing ended in it
        ui.compare.value = False
        await session._run()
        assert plots.layers.ended == {}
        assert [s["label"] for s in plots.panels["e_y"].handle.series][1] == "e_y"

    _with_tab(tmp_path, body)


def test_a_run_that_waits_for_the_server_says_its_place_in_line_then_that_it_runs(tmp_path):
    """One worker whose paced runs may commit 0.01 cores: someone else's demo at 10x takes
    it (it commits about 0.2 alone), so the tab's run waits, and the tab says where it stands."""

    async def body(service: RunService, session: Session) -> None:
        other = await service.create(
            with_overrides(load_preset("demo-circle"), {"duration": 600.0}), RunOptions(speed=10)
        )
        await _until(
            lambda: service.lifecycle.runs[other.id].status == RunStatus.RUNNING, 60, "the other run"
        )
        runs = await session.play_scenario(
            with_overrides(load_preset("demo-circle"), {"duration": 30.0}), "Mine"
        )
        assert runs[0].status == RunStatus.QUEUED
        # said at once, from the run as created: it said "Running **Mine**." until the
        # queue's first status message came
        assert "Waiting for the server: **1st in line**" in session.ui.status_md.content
        await _until(lambda: "in line" in session.ui.status_md.content, 30, "the place in line")
        assert "Waiting for the server: **1st in line**" in session.ui.status_md.content
        await service.cancel(other.id)
        await _until(lambda: session.ui.status_md.content == "Running **Mine**.", 30, "the run to start")

    _with_tab(tmp_path, body, worker_load_limit=0.01)


@pytest.mark.parametrize("demo", [False, True])
def test_case_1_lost_to_the_sway_mismatch_shows_it_reach_k2_in_a_plot_and_at_the_hull(tmp_path, demo):
    """Issue 22 item 7: Case 1 is lost to |X_d2 - v| reaching K2 with every error inside its
    funnel, and nothing on screen showed it. Its rows carry X_d2 - v; at the loss the sway
    panel is shown above the funnels with its trace at the ±K2 line, and the sideways gauge
    at the hull is full and red."""

    async def body(service: RunService, session: Session) -> None:
        ui, plots, scene = session.ui, session.plots, session.scene
        ui.preset.value = wording.PRESET_LABELS["paper-case-1"]
        session.load_preset()
        session._set_speed_value("as fast as possible")
        await session._run()
        await _until(lambda: session.live.all_final, 150, "Case 1 to end")
        (track,) = session.tracks.values()
        assert track.end_cause == "sway_mismatch", track.reason
        rows = track.rows
        mismatch = rows[:, COL["sway_mismatch"]]
        assert abs(mismatch[-1]) >= 0.99 * 50.0 and abs(mismatch[-1]) < 50.0  # the last row recorded
        assert abs(rows[-1, COL["v"]]) < 0.1  # the vehicle hardly slides: X_d2 ran away
        # the plot: shown, above e_x, its trace at the bound
        assert plots.sway_shown and plots.panels["sway"].handle.visible
        assert plots.panels["sway"].order < plots.panels["e_x"].order
        t, trace, upper, lower = plots.panels["sway"].handle.data
        assert trace[-1] == pytest.approx(mismatch[-1]) and upper[-1] == 50.0 and lower[-1] == -50.0
        assert abs(trace[-1]) >= 0.99 * upper[-1]
        # the scene: the gauge full, red, and saying so in the tab's words
        fill = scene._sway["fill"]
        assert fill.dimensions[1] >= 0.99 * SWAY_HALF_M
        assert tuple(fill.color) == (220, 30, 30)
        label = (scene.sway_label or "").replace("\n", " ")
        if demo:
            assert label == "Sideways: 100% of what the controller can absorb", label
        else:
            assert "|X_d2 - v| is 100% of K2 = 50" in label, label
        # the next run: the panel goes until its own mismatch nears its limit
        session.reset_view()
        assert not plots.sway_shown

    _with_tab(tmp_path, body, demo=demo)


def _busy_frames(session: Session) -> None:
    """Every frame the tab's runs send says ``busy``, as a worker's frames do when it cannot
    keep the run's speed (``server.worker``: released later than BUSY_LATENESS_S)."""
    subscribe = session.runs.subscribe

    async def busy(run_id: str):
        sub = await subscribe(run_id)

        async def frames():
            async for msg in sub:
                yield dataclasses.replace(msg, busy=True) if msg.is_frames else msg

        return frames()

    session.runs.subscribe = busy  # type: ignore[method-assign]


async def _wait_run_ends(service: RunService, run_id: str) -> None:
    while (await service.get(run_id)).status.live:
        await asyncio.sleep(0.05)


@pytest.mark.parametrize("demo", [False, True])
def test_a_run_too_slow_for_its_speed_is_offered_and_plays_its_stored_recording_at_that_speed(tmp_path, demo):
    """Issue 22 item 10: a paper case asked for 10x played at 3x for minutes on a busy
    machine, and the tab offered nothing. A run busy for some seconds in a row is offered
    the stored run of the same scenario, which plays in the replay at the asked 10x."""
    sc = with_overrides(load_preset("demo-circle"), {"duration": 300.0})

    async def body(service: RunService, session: Session) -> None:
        stored = await service.create(sc, RunOptions(speed="max"))
        other = await service.create(with_overrides(sc, {"duration": 299.0}), RunOptions(speed="max"))
        await _wait_run_ends(service, stored.id)
        await _wait_run_ends(service, other.id)
        session._set_speed_value("10x")
        _busy_frames(session)
        (live,) = await session.play_scenario(sc, "slow")
        ui = session.ui
        await _until(lambda: ui.offer_btn.visible, 60, "the offer of a recording")
        # demo mode's large type cuts a button's label past about 22 characters
        assert ui.offer_btn.label == ("Play recording at 10x" if demo else "Play the recording at 10x")
        if demo:
            assert "too busy to show it at 10x" in ui.offer_md.content, ui.offer_md.content
        else:
            assert "The server cannot keep 10x" in ui.offer_md.content, ui.offer_md.content
        await session.offer.take()
        assert not ui.offer_btn.visible
        assert (await service.get(live.id)).status == RunStatus.CANCELLED  # the slow run stopped
        replay = session.replay
        assert replay is not None and replay.tracks[0].run_id == stored.id
        await _until(lambda: replay.player is not None, 30, "the replay to play")
        assert replay.speed == 10.0
        assert "10x" in ui.status_md.content

    _with_tab(tmp_path, body, demo=demo)


def test_a_run_too_slow_for_its_speed_without_a_recording_is_recorded_at_max_then_replayed(tmp_path):
    """Issue 22 item 10: no stored run of the scenario: the offer records it at "max",
    says how far it has got, and plays the recording in the replay at the asked speed."""
    sc = with_overrides(load_preset("demo-circle"), {"duration": 300.0})

    async def body(service: RunService, session: Session) -> None:
        session._set_speed_value("10x")
        _busy_frames(session)
        (live,) = await session.play_scenario(sc, "slow")
        ui = session.ui
        await _until(lambda: ui.offer_btn.visible, 60, "the offer to record")
        assert ui.offer_btn.label == "Record it, then play at 10x"
        assert 'speed "max"' in ui.offer_md.content
        said: list[str] = []
        say = session.say
        session.say = lambda text: (said.append(text), say(text))  # type: ignore[method-assign]
        await session.offer.take()
        assert (await service.get(live.id)).status == RunStatus.CANCELLED
        (rec_id,) = session.offer.recording
        assert service.lifecycle.runs[rec_id].speed == "max"
        await _until(lambda: session.replay is not None, 120, "the recording to be replayed")
        assert any(s.startswith('Recording at speed "max": ') and "of 300 s computed" in s for s in said)
        replay = session.replay
        assert replay is not None and replay.tracks[0].run_id == rec_id
        recorded = await service.get(rec_id)
        assert recorded.status == RunStatus.FINISHED and recorded.progress.t == pytest.approx(300.0)
        await _until(lambda: replay.player is not None, 30, "the replay to play")
        assert replay.speed == 10.0

    _with_tab(tmp_path, body)


def test_a_slow_run_steered_by_its_gains_is_no_longer_offered_a_recording(tmp_path):
    """A gain change makes the run other than its scenario as stored: the offer goes."""
    sc = with_overrides(load_preset("demo-circle"), {"duration": 300.0})

    async def body(service: RunService, session: Session) -> None:
        session._set_speed_value("10x")
        _busy_frames(session)
        (live,) = await session.play_scenario(sc, "slow")
        await _until(lambda: session.ui.offer_btn.visible, 60, "the offer to record")
        session._send_gains({"K2": 60.0})
        assert not session.ui.offer_btn.visible
        await session.offer.take()  # a press already on its way does nothing
        assert session.offer.recording == [] and session.replay is None
        assert (await service.get(live.id)).status == RunStatus.RUNNING

    _with_tab(tmp_path, body)
