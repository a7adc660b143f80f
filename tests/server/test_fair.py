"""Issue 25 item 7: one client held the only study slot for hours (a valid 20,000-sample,
3,600 s study estimated at 14 h; every other client got 429 for studies and tunes alike),
with no time or CPU budget per study. Now the running studies take the study workers'
turns client by client (server.studies.fair), and each client's turns are charged to a
daily budget.

Issue 25 item 4: a tune ran its trials' scenarios on a pool of its own, taking no turn and
charged to no budget. Now each of its scenarios takes its client's turn too."""

from __future__ import annotations

import threading

import pytest

from server.app import create_app
from server.studies.fair import BudgetSpent, FairShare
from studies.engines import EngineStopped

from .conftest import DEMO, KeepingClient, PeerFromHeader, from_peer, http_from, test_settings, wait_for

pytestmark = pytest.mark.timeout(300)


def never() -> bool:
    return False


class Waiter(threading.Thread):
    """A client's study thread blocked for a turn (acquire with wait) until it gets one."""

    def __init__(self, share: FairShare, client: str):
        super().__init__(daemon=True)
        self.share, self.client = share, client
        self.got = threading.Event()
        self.error: BaseException | None = None

    def run(self) -> None:
        try:
            self.share.acquire(self.client, True, never)
            self.got.set()
        except BaseException as exc:
            self.error = exc
            self.got.set()


def _waiting(share: FairShare, client: str) -> Waiter:
    """A Waiter for a turn of ``client``, returned once it waits for one."""
    waiter = Waiter(share, client)
    waiter.start()
    wait_for(lambda: client in share._wanting, 10, 0.01, f"{client} waiting")
    return waiter


def test_a_free_turn_goes_to_the_waiting_client_served_longest_ago():
    share = FairShare(1, budget_s=1e9)
    assert share.acquire("a", True, never)  # alone: the turn is a's
    assert not share.acquire("b", False, never)  # none free
    b = _waiting(share, "b")
    share.release("a", 1.0)
    b.got.wait(10)
    assert share.held() == {"b": 1}
    # a asks again while b computes: it waits, and gets the turn b gives back
    a = _waiting(share, "a")
    # b asks for a second turn at once: none is free, and a waits for the next one
    assert not share.acquire("b", False, never)
    share.release("b", 1.0)
    a.got.wait(10)
    assert share.held() == {"a": 1}
    # with a waiting and b's turn back, b asking again does not jump a queue of one
    c = _waiting(share, "b")
    assert not share.acquire("a", False, never)  # a holds one; b, waiting, holds none
    share.release("a", 1.0)
    c.got.wait(10)
    assert share.held() == {"b": 1}


def test_with_two_workers_two_clients_hold_one_each_and_one_alone_holds_both():
    share = FairShare(2, budget_s=1e9)
    assert share.acquire("a", False, never) and share.acquire("a", False, never)
    assert not share.acquire("a", False, never)
    share.release("a", 0.5)
    b = Waiter(share, "b")
    b.start()
    b.got.wait(10)
    assert share.held() == {"a": 1, "b": 1}


def test_a_waiting_thread_leaves_when_its_engine_is_stopped():
    share = FairShare(1, budget_s=1e9)
    share.acquire("a", True, never)
    stopped = threading.Event()
    with pytest.raises(EngineStopped):
        threading.Timer(0.0, stopped.set).start()
        share.acquire("b", True, stopped.is_set)
    assert share.held() == {"a": 1} and share._wanting == {}


def test_a_client_over_its_budget_gets_no_turn_until_the_window_frees_it():
    now = [0.0]
    share = FairShare(1, budget_s=10.0, window_s=100.0, clock=lambda: now[0])
    share.acquire("a", False, never)
    share.release("a", 6.0)  # at t=0
    now[0] = 30.0
    share.acquire("a", False, never)
    share.release("a", 6.0)  # at t=30: 12 s in the window
    assert share.retry_after("b") is None and share.acquire("b", False, never)  # b has its own
    share.release("b", 0.0)
    with pytest.raises(BudgetSpent, match="study_cpu_budget_s = 10"):
        share.acquire("a", True, never)
    assert share.retry_after("a") == pytest.approx(70.0)  # the charge of t=0 leaves at t=100
    assert "used 12 s of study-worker time" in (share.over_budget("a") or "")
    now[0] = 100.5
    assert share.over_budget("a") is None and share.acquire("a", False, never)


# --- against a real server --------------------------------------------------------------------


def _study(n: int, seed: int, duration: float = 30.0) -> dict:
    return {
        "base": {"preset": DEMO, "set": {"duration": duration}},
        "axes": {"disturbance.speed": {"uniform": [0.0, 0.3]}},
        "samples": n,
        "seed": seed,
    }


def _stored(http, sid: str) -> dict:
    return http.get(f"/api/studies/{sid}").json()


@pytest.mark.slow
def test_a_second_clients_study_starts_and_takes_turns_with_a_long_one(server_factory, tmp_path):
    s = server_factory(tmp_path / "data", workers=1, warmup="false", dashboard="false", log_level="warning")
    s.wait_ready()
    other = http_from(s.base, "127.0.0.2", timeout=10)
    try:
        r = s.http.post("/api/studies", json=_study(5000, seed=1))  # hours of samples
        assert r.status_code == 201, r.text
        long_id, long_token = r.json()["id"], r.json()["control_token"]
        wait_for(lambda: _stored(s.http, long_id)["stored"] >= 8, 120, 0.05, "the long study's first batch")
        # another client's study is admitted while the long one runs (it was a 429)
        r = other.post("/api/studies", json=_study(40, seed=2))
        assert r.status_code == 201, r.text
        short_id = r.json()["id"]
        at_start = _stored(s.http, long_id)["stored"]
        # it runs to its end while the long one is still running, and the long one took
        # turns with it meanwhile (a batch between each of its own: at least 8 samples)
        short = wait_for(
            lambda: (v := _stored(other, short_id))["status"] != "running" and v, 240, 0.05, "the short study"
        )
        assert short["status"] == "finished" and short["stored"] == 40, short
        long_now = _stored(s.http, long_id)
        assert long_now["status"] == "running", long_now
        assert long_now["stored"] - at_start >= 8, (at_start, long_now["stored"])
        assert (
            s.http.post(f"/api/studies/{long_id}/cancel", headers={"X-Run-Token": long_token}).status_code
            == 200
        )
    finally:
        other.close()


@pytest.mark.slow
def test_a_client_over_its_study_budget_is_stopped_and_refused_others_are_not(server_factory, tmp_path):
    s = server_factory(
        tmp_path / "data",
        workers=1,
        warmup="false",
        dashboard="false",
        log_level="warning",
        study_cpu_budget_s=1,
    )
    s.wait_ready()
    other = http_from(s.base, "127.0.0.2", timeout=10)
    try:
        r = s.http.post("/api/studies", json=_study(5000, seed=3))
        assert r.status_code == 201, r.text
        sid = r.json()["id"]
        ended = wait_for(
            lambda: (v := _stored(s.http, sid))["status"] != "running" and v, 240, 0.05, "the study to stop"
        )
        assert ended["status"] == "interrupted" and 0 < ended["stored"] < 5000, ended
        assert "study_cpu_budget_s" in (ended["error"] or ""), ended
        r = s.http.post("/api/studies", json=_study(10, seed=4))
        assert r.status_code == 429 and r.json()["limit"] == "study_cpu_budget_s", r.text
        assert int(r.headers["retry-after"]) >= 1
        r = other.post("/api/studies", json=_study(2, seed=5, duration=1.0))  # its own budget
        assert r.status_code == 201, r.text
        wait_for(lambda: _stored(other, r.json()["id"])["status"] == "finished", 240, 0.05, "its study")
    finally:
        other.close()


# --- tunes (issue 25 item 4), on an app in this process ---------------------------------------

#: one trial a scenario of 3 simulated seconds
TUNE = {
    "scenarios": [{"preset": DEMO, "set": {"duration": 3}}],
    "params": {"controller.gains.K2": {"low": 20, "high": 200, "log": True}},
    "objective": "iae_norm",
    "trials": 3,
    "seed": 0,
}
#: the clients of these tests, by the address their requests come from
A, B = "10.0.0.1", "10.0.0.2"


@pytest.fixture
def tune_app(tmp_path):
    """A client of an app with one study worker, and the app's share of its turns; the app's
    settings are the test's (``tune_app(study_cpu_budget_s=...)``)."""
    clients: list[KeepingClient] = []

    def make(**overrides):
        settings = test_settings(tmp_path / "data", workers=1, warmup=False, study_workers=1, **overrides)
        app = create_app(settings)
        client = KeepingClient(PeerFromHeader(app))
        clients.append(client.__enter__())
        return client, app.state.studies.share

    yield make
    for client in clients:
        client.__exit__(None, None, None)


def _tune(client, tune_id: str) -> dict:
    return client.get(f"/api/tunes/{tune_id}").json()


def _ended(client, tune_id: str) -> dict:
    return wait_for(
        lambda: (v := _tune(client, tune_id))["status"] != "running" and v, 120, 0.05, "the tune to end"
    )


def test_a_tune_waits_for_its_clients_turn_and_its_cancel_stops_the_wait(tune_app):
    client, share = tune_app()
    assert share.acquire("other", False, never)  # another client's study holds the only worker
    r = client.post("/api/tunes", json=TUNE, headers=from_peer(A))
    assert r.status_code == 201, r.text
    tid, token = r.json()["id"], r.json()["control_token"]
    wait_for(lambda: f"addr:{A}" in share._wanting, 60, 0.01, "the tune to ask for a turn")
    assert _tune(client, tid)["trials_done"] == 0
    r = client.post(f"/api/tunes/{tid}/cancel", headers={"X-Run-Token": token, **from_peer(A)})
    assert r.status_code == 200 and r.json()["status"] == "cancelled", r.text
    assert share._wanting == {} and share.held() == {"other": 1}
    share.release("other", 0.0)


def test_a_tunes_scenarios_are_charged_to_its_client(tune_app):
    client, share = tune_app()
    r = client.post("/api/tunes", json=TUNE, headers=from_peer(A))
    assert r.status_code == 201, r.text
    ended = _ended(client, r.json()["id"])
    assert ended["status"] == "finished" and ended["trials_done"] == 3, ended
    assert share.spent(f"addr:{A}") > 0 and share.spent(f"addr:{B}") == 0
    assert share.held() == {}  # every turn given back


def test_a_tune_whose_client_spends_its_budget_ends_interrupted_with_its_trials(tune_app):
    client, share = tune_app(study_cpu_budget_s=0.001)  # spent by the first scenario
    r = client.post("/api/tunes", json={**TUNE, "trials": 10}, headers=from_peer(A))
    assert r.status_code == 201, r.text
    ended = _ended(client, r.json()["id"])
    assert ended["status"] == "interrupted", ended
    assert ended["error"].startswith("stopped: this client has used"), ended
    assert "study_cpu_budget_s" in ended["error"], ended
    assert 1 <= ended["trials_done"] < 10 and len(ended["trials"]) == ended["trials_done"], ended
    assert share.held() == {}
    r = client.post("/api/tunes", json=TUNE, headers=from_peer(A))  # its budget: refused
    assert r.status_code == 429 and r.json()["limit"] == "study_cpu_budget_s", r.text
    r = client.post("/api/tunes", json=TUNE, headers=from_peer(B))  # another's: admitted
    assert r.status_code == 201, r.text
    assert _ended(client, r.json()["id"])["status"] == "interrupted"  # (it spends its own too)
