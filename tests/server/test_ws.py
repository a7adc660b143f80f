"""The websocket protocol (README "Run service") with a real app and real workers."""

from __future__ import annotations

import json

import numpy as np
import pytest

from sim_core.simulate import COLUMNS

from .conftest import DEMO, start, wait_for, wait_status

pytestmark = pytest.mark.timeout(90)


def recv(ws) -> dict:
    """The next message as a dict, or {"type": "_closed", "code": ...} when the server closed."""
    m = ws.receive()
    if m["type"] == "websocket.close":
        return {"type": "_closed", "code": m.get("code"), "reason": m.get("reason")}
    return json.loads(m["text"])


def until(ws, pred, limit: int = 100_000) -> list[dict]:
    """Messages up to and including the first for which pred is true."""
    out = []
    for _ in range(limit):
        m = recv(ws)
        out.append(m)
        if pred(m) or m["type"] == "_closed":
            return out
    raise AssertionError("no such message")


def final(m) -> bool:
    return m["type"] == "status" and m["final"]


def frame_times(msgs) -> np.ndarray:
    return np.concatenate([m["data"]["t"] for m in msgs if m["type"] == "frames"] or [[]])


def test_a_stream_is_hello_frames_then_the_final_status_then_close(client):
    run = start(client, overrides={"duration": 2}, speed=4)
    with client.websocket_connect(f"/ws/runs/{run['id']}") as ws:
        msgs = until(ws, final)
        closed = recv(ws)
    hello = msgs[0]
    assert hello["type"] == "hello" and hello["protocol"] == 1 and hello["run_id"] == run["id"]
    assert hello["columns"] == list(COLUMNS) and hello["scenario"]["duration"] == 2
    assert hello["frame_rate"] == 30 and hello["speed"] == 4
    assert hello["end_cause"] is None and hello["group_members"] == []
    assert [m["seq"] for m in msgs] == list(range(len(msgs)))
    frames = [m for m in msgs if m["type"] == "frames"]
    assert all(list(f["data"]) == list(COLUMNS) and len(f["data"]["x"]) == f["rows"] for f in frames)
    t = frame_times(msgs)
    assert t[0] == 0.0 and t[-1] == pytest.approx(2.0)
    assert np.all(np.diff(t) > 0)
    # 30 frames per simulated second, decimated from the 100 Hz record grid
    assert len(t) == pytest.approx(61, abs=2) and np.diff(t).max() <= 0.04 + 1e-9
    end = msgs[-1]
    assert end["status"] == "finished" and end["metrics"]["iae_norm"] > 0
    assert end["end_cause"] == "completed"
    assert closed == {"type": "_closed", "code": 1000, "reason": ""}


def test_a_late_joiner_gets_the_history_first_then_live_frames_without_a_gap(client):
    run = start(client, overrides={"duration": 8}, speed=4)
    wait_for(lambda: client.get(f"/api/runs/{run['id']}").json()["progress"]["t"] >= 2.0)
    with client.websocket_connect(f"/ws/runs/{run['id']}") as ws:
        msgs = until(ws, final)
    assert msgs[0]["type"] == "hello" and msgs[0]["t"] >= 2.0
    frames = [m for m in msgs if m["type"] == "frames"]
    history = [f for f in frames if f["history"]]
    live = [f for f in frames if not f["history"]]
    assert history and live
    # history strictly before live, in order
    assert frames[: len(history)] == history
    t_hist, t = frame_times(history), frame_times(frames)
    assert t_hist[0] == 0.0 and t_hist[-1] >= 2.0 - 0.05
    assert np.all(np.diff(t) > 0), "a row twice or out of order at the junction"
    assert np.diff(t).max() <= 0.04 + 1e-9, "a gap between history and live frames"
    assert t[-1] == pytest.approx(8.0)


def test_a_live_gain_change_shows_in_the_frames_after_its_event(client):
    """Two runs of the same scenario; one gets K3 changed mid-run. Runs are deterministic and
    advance in the same chunks whatever their speed, so the frames agree exactly up to the
    event's simulation time and differ right after it."""
    body = {"preset": DEMO, "overrides": {"duration": 4}}
    base = start(client, **body, speed=4)
    live = start(client, **body, speed=2)
    # both streamed live (float64 frames; a replay from storage would be float32)
    with (
        client.websocket_connect(f"/ws/runs/{base['id']}") as ref_ws,
        client.websocket_connect(f"/ws/runs/{live['id']}") as ws,
    ):
        msgs = until(ws, lambda m: m["type"] == "frames" and m["data"]["t"][-1] >= 1.0)
        ws.send_json({"type": "set_gains", "gains": {"K3": [50, 40, 50, 40, 30]}, "id": "k3"})
        msgs += until(ws, final)
        ref = until(ref_ws, final)
    kinds = [m["type"] for m in msgs]
    i_event = kinds.index("event")
    event = msgs[i_event]["event"]
    assert event["type"] == "set_gains" and event["changes"] == {"K3": [50, 40, 50, 40, 30]}
    ack = next(m for m in msgs if m["type"] == "ack")
    assert ack["id"] == "k3" and ack["applied"] and ack["event"]["t"] == event["t"]
    assert 1.0 <= event["t"] < 4.0

    def table(ms):
        rows = {}
        for m in ms:
            if m["type"] == "frames":
                for k, t in enumerate(m["data"]["t"]):
                    rows[t] = [m["data"][c][k] for c in COLUMNS]
        return rows

    before, after = table(msgs[:i_event]), table(msgs[i_event + 1 :])
    ref_rows = table(ref)
    assert max(before) <= event["t"] < min(after)  # frames stay on their side of the event
    for t, row in before.items():
        assert row == ref_rows[t], f"differs before the gain change at t = {t}"
    first_after = min(after)
    j_tau_u, j_tau_r = COLUMNS.index("tau_u"), COLUMNS.index("tau_r")
    d = [abs(after[first_after][j] - ref_rows[first_after][j]) for j in (j_tau_u, j_tau_r)]
    assert max(d) > 1e-3, f"no effect in the first frame after the event ({d})"
    stored = client.get(f"/api/runs/{live['id']}").json()["events"]
    assert stored[0]["t"] == event["t"] and stored[0]["changes"]["K3"] == [50, 40, 50, 40, 30]


def test_pause_and_resume_over_the_websocket(client):
    run = start(client, overrides={"duration": 30}, speed=2)
    with client.websocket_connect(f"/ws/runs/{run['id']}") as ws:
        until(ws, lambda m: m["type"] == "frames" and m["data"]["t"][-1] > 0.2)
        ws.send_json({"type": "pause", "id": 1})
        msgs = until(ws, lambda m: m["type"] == "ack")
        ev_pause = next(m for m in msgs if m["type"] == "event")["event"]
        assert ev_pause["type"] == "pause"
        st = next(m for m in msgs if m["type"] == "status")
        assert st["status"] == "paused" and not st["final"]
        ws.send_json({"type": "resume", "id": 2})
        msgs = until(ws, lambda m: m["type"] == "ack")
        # nothing was streamed while paused, and no simulated time passed
        assert [m["type"] for m in msgs if m["type"] == "frames"] == []
        ev_resume = next(m for m in msgs if m["type"] == "event")["event"]
        assert ev_resume["type"] == "resume" and ev_resume["t"] == ev_pause["t"]
        more = until(ws, lambda m: m["type"] == "frames")
        assert more[-1]["data"]["t"][0] > ev_pause["t"]
        ws.send_json({"type": "speed", "speed": "max"})
        rest = until(ws, final)
    assert rest[-1]["status"] == "finished"
    events = client.get(f"/api/runs/{run['id']}").json()["events"]
    assert [e["type"] for e in events] == ["pause", "resume", "speed"]


def test_invalid_client_messages_get_an_error_and_the_socket_stays_open(client):
    run = start(client, overrides={"duration": 30}, speed=1)
    big = json.dumps({"type": "pause", "id": "x" * 70_000})
    with client.websocket_connect(f"/ws/runs/{run['id']}") as ws:
        until(ws, lambda m: m["type"] == "frames")
        cases = [
            ("not json", "invalid_message", "not JSON"),
            ("[1, 2]", "invalid_message", "JSON object"),
            ('{"type": "fly"}', "invalid_message", "type"),
            ('{"type": "set_gains", "gains": {"K2": -1}, "id": 7}', "invalid_message", "K2"),
            ('{"type": "set_gains", "gains": {"K9": 1}}', "invalid_message", "K9"),
            ('{"type": "speed", "speed": 0.001}', "invalid_message", "speed"),
            ('{"type": "speed", "speed": 5000}', "invalid_message", "1000"),
            ('{"type": "resume", "id": "r"}', "conflict", "not paused"),
            (big, "message_too_large", "65536"),
        ]
        for text, code, words in cases:
            ws.send_text(text)
            err = until(ws, lambda m: m["type"] == "error")[-1]
            assert err["code"] == code, (text[:50], err)
            assert words in json.dumps(err), (text[:50], err)
        ws.send_bytes(b"\x00\x01")
        err = until(ws, lambda m: m["type"] == "error")[-1]
        assert err["code"] == "invalid_message" and "binary" in err["message"]
        # still connected and served: a valid message is applied and acknowledged
        ws.send_json({"type": "set_gains", "gains": {"K2": 80}, "id": "ok"})
        ack = until(ws, lambda m: m["type"] == "ack")[-1]
        assert ack["id"] == "ok" and ack["event"]["gains"]["K2"] == 80
        assert until(ws, lambda m: m["type"] == "frames")[-1]["type"] == "frames"


def test_clients_per_run_are_limited(client):
    run = start(client, overrides={"duration": 30}, speed=1)
    url = f"/ws/runs/{run['id']}"
    with (
        client.websocket_connect(url) as a,
        client.websocket_connect(url) as b,
        client.websocket_connect(url) as c,
    ):
        for ws in (a, b, c):
            assert recv(ws)["type"] == "hello"
        wait_for(lambda: client.get(f"/api/runs/{run['id']}").json()["progress"]["clients"] == 3)
        with client.websocket_connect(url) as d:
            err = recv(d)
            assert err["type"] == "error" and err["code"] == "too_many_clients"
            assert recv(d) == {"type": "_closed", "code": 4429, "reason": err["message"][:120]}
        assert until(a, lambda m: m["type"] == "frames")[-1]["type"] == "frames"


def test_unknown_runs_and_protocol_versions_are_refused_with_a_message(client):
    with client.websocket_connect("/ws/runs/nope") as ws:
        err = recv(ws)
        assert err["type"] == "error" and err["code"] == "not_found"
        assert recv(ws)["code"] == 4404
    run = start(client, overrides={"duration": 0.5}, speed="max")
    with client.websocket_connect(f"/ws/runs/{run['id']}?v=2") as ws:
        err = recv(ws)
        assert err["code"] == "unsupported_protocol"
        assert recv(ws)["code"] == 4400


def test_a_finished_run_is_replayed_from_storage(client):
    run = start(client, overrides={"duration": 3}, speed="max")
    wait_status(client, run["id"], "finished")
    wait_for(lambda: client.get(f"/api/runs/{run['id']}").json()["progress"]["rows"] == 301)
    with client.websocket_connect(f"/ws/runs/{run['id']}") as ws:
        msgs = until(ws, final)
        assert recv(ws)["code"] == 1000
    assert msgs[0]["type"] == "hello" and msgs[0]["status"] == "finished"
    t = frame_times(msgs)
    assert t[0] == 0 and t[-1] == pytest.approx(3.0) and np.all(np.diff(t) > 0)
    assert all(m["history"] for m in msgs if m["type"] == "frames")
    assert msgs[-1]["metrics"]["iae_norm"] > 0


def test_the_run_service_is_usable_in_process(client):
    """The dashboard (web/) consumes the same broker from Python, without a websocket."""
    from server.model import ControlKind, RunOptions
    from sim_core.presets import load_preset, with_overrides

    service = client.app.state.service

    async def watch():
        sc = with_overrides(load_preset(DEMO), {"duration": 3})
        run = await service.create(sc, RunOptions(speed=3))
        sub = await service.subscribe(run.id)
        msgs, acked = [], None
        async for msg in sub:
            msgs.append(msg.to_dict())
            if acked is None and msg.type == "frames" and msg.t_sim and msg.t_sim > 0.5:
                acked = await service.control(run.id, ControlKind.SET_GAINS, {"K2": 75.0})
        return msgs, acked

    msgs, result = client.portal.call(watch)
    applied, event = result.applied, result.event.model_dump(mode="json")
    assert applied and event["gains"]["K2"] == 75.0
    assert msgs[0]["type"] == "hello" and msgs[-1]["type"] == "status" and msgs[-1]["final"]
    assert any(m["type"] == "event" and m["event"]["t"] == event["t"] for m in msgs)
    assert frame_times(msgs)[-1] == pytest.approx(3.0)
