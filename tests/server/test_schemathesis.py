"""Property-based requests over the whole OpenAPI schema (schemathesis): no 5xx, ever.

A bounded number of examples per operation (25; ``SCHEMATHESIS_EXAMPLES=500`` for a longer
search), against a real server process; runs that the
generated requests start are refused (422, 429) or run on the server's one worker; the
controls generated without the run's token are refused (403).
"""

from __future__ import annotations

import os
import signal

import pytest
import schemathesis
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from schemathesis.checks import not_a_server_error

from server.app import create_app
from server.settings import Settings

from .conftest import JSON_HEADERS, ServerProcess

pytestmark = [pytest.mark.slow, pytest.mark.timeout(300)]


@pytest.fixture(scope="module")
def api_server(tmp_path_factory):
    d = tmp_path_factory.mktemp("schemathesis")
    server = ServerProcess(
        d / "data", d / "server.log", workers=1, max_queued_runs=10, cancel_grace_s=0.5, log_level="warning"
    )
    server.wait_ready()
    yield server
    server.stop(signal.SIGTERM)


# the schema the server serves (built without starting anything), one test per operation:
# schemathesis's own parametrize gives all its items one node id, and pytest-xdist, which
# schedules by node id, then runs one of them (tests/conftest.py refuses such a collection)
schema = schemathesis.openapi.from_dict(create_app(Settings(data_dir="/nonexistent", workers=1)).openapi())
OPERATIONS = {op.label: op for op in (result.ok() for result in schema.get_all_operations())}


@pytest.mark.parametrize("label", sorted(OPERATIONS))
@settings(
    max_examples=int(os.environ.get("SCHEMATHESIS_EXAMPLES", "25")),
    deadline=None,
    derandomize=True,
    suppress_health_check=list(HealthCheck),
)
@given(data=st.data())
def test_no_request_is_a_server_error(label, data, api_server):
    case = data.draw(OPERATIONS[label].as_strategy())
    # as clients must (server.security): a JSON content type, so state changes get past the
    # CSRF guard to the validation generated bodies are for
    case.call_and_validate(base_url=api_server.base, headers=JSON_HEADERS, checks=[not_a_server_error])


def test_the_server_is_still_healthy_and_logged_no_traceback(api_server):
    h = api_server.http.get("/api/health").json()
    assert h["workers"]["alive"] == 1
    log = api_server.log()
    assert "Traceback" not in log and "internal error" not in log, log[-4000:]
