"""Issue 25's study items against a real server (``python -m auv_ppc serve``, uvicorn on an
ephemeral port, real HTTP): an ended study is deleted over REST with its samples, by its
control token and by nobody else (item 6; until now tested through the in-process client
only), and a study over the sample limit is refused naming the field and the limit as this
server has set it (item 11: the 10 x 1,000 grid got ``loc ["body"]`` and quoted 100,000
where the server's limit was 20,000)."""

from __future__ import annotations

import httpx
import pytest

from studies.store import StudyStore

from .conftest import DEMO, JSON_HEADERS, wait_for

pytestmark = [pytest.mark.slow, pytest.mark.timeout(300)]


def _spec(samples: int, seed: int) -> dict:
    return {
        "base": {"preset": DEMO, "set": {"duration": 2.0}},
        "axes": {"disturbance.speed": {"uniform": [0.0, 0.3]}},
        "samples": samples,
        "seed": seed,
    }


def test_a_real_server_quotes_its_own_sample_limit_and_deletes_an_ended_study(server_factory, tmp_path):
    data = tmp_path / "data"
    s = server_factory(data, workers=1, dashboard="false", max_study_samples=7, study_workers=1)
    s.wait_ready()
    r = s.http.post("/api/studies", json=_spec(8, seed=1))
    assert r.status_code == 422, r.text
    [d] = r.json()["detail"]
    assert d["loc"] == ["body", "samples"] and "at most 7 (max_study_samples)" in d["msg"], d

    r = s.http.post("/api/studies", json=_spec(3, seed=2))
    assert r.status_code == 201, r.text
    sid, token = r.json()["id"], r.json()["control_token"]
    wait_for(
        lambda: s.http.get(f"/api/studies/{sid}").json()["status"] == "finished", 120, 0.2, "the study to end"
    )
    with httpx.Client(base_url=s.base, headers=JSON_HEADERS, timeout=10.0) as other:
        refused = other.delete(f"/api/studies/{sid}")  # no token: another client
    assert refused.status_code == 403, refused.text
    r = s.http.delete(f"/api/studies/{sid}", headers={"X-Run-Token": token})
    assert r.status_code == 204, r.text
    assert s.http.get(f"/api/studies/{sid}").status_code == 404
    assert sid not in [v["id"] for v in s.http.get("/api/studies").json()["data"]]
    with StudyStore(data / "studies.sqlite3") as store:
        assert sid not in store.ids() and store.count(sid) == 0
