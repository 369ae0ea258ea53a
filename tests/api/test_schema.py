"""schemathesis against the live OpenAPI schema: generated requests (a bounded number per
operation) never get a 5xx, and every response matches the schema (status codes, content types,
bodies). It runs on its own API and Redis database with no workers, so nothing it submits is
rendered. The event stream is left out: for a job that never runs it never ends (it is tested
in test_events.py).

Left out too: the "schema-valid request accepted" check. The API answers 422 to requests that are
well-formed but refused on their meaning (a scene id that does not exist, a bundle whose bytes
are not a scene), which a schema cannot express."""

from __future__ import annotations

import secrets

import pytest
import schemathesis
from hypothesis import HealthCheck, given, settings
from schemathesis.checks import positive_data_acceptance

from tests.api.conftest import ApiServer, create_token

MAX_EXAMPLES = 12
# POST /v1/scenes?wait=W holds the answer up to W seconds (at most 120) while the bundle is
# ingested. No worker ingests here, so a bundle that passes the upload checks stays "ingesting"
# and the request takes all W seconds: generated waits are cut to this, within the client's
# timeout (hypothesis once drew a valid zip with wait=119 against a 30 s timeout).
MAX_WAIT_S = 2.0
REQUEST_TIMEOUT_S = 30


@pytest.fixture(scope="session")
def fuzz_api(farm_env, tmp_path_factory):
    root = tmp_path_factory.mktemp("fuzz")
    env = {**farm_env, "HIVIZ_REDIS_URL": farm_env["HIVIZ_REDIS_URL"].rsplit("/", 1)[0] + "/1",
           "HIVIZ_STORAGE_URL": (root / "storage").as_uri(), "HIVIZ_TENANT_MAX_INFLIGHT": "1000"}
    server = ApiServer(env, root / "api.log")
    server.token = create_token(env["HIVIZ_REDIS_URL"], f"fuzz-{secrets.token_hex(3)}")
    yield server
    server.stop()


@pytest.fixture(scope="session")
def api_schema(fuzz_api):
    return schemathesis.openapi.from_url(fuzz_api.url + "/openapi.json").exclude(
        path_regex=r"/events$")


def test_api_conforms_to_its_schema(api_schema, fuzz_api):
    """Every operation, MAX_EXAMPLES generated cases each; all failures are listed at the end."""
    headers = {"Authorization": f"Bearer {fuzz_api.token}"}
    failures, operations = [], 0
    for result in api_schema.get_all_operations():
        operation = result.ok()
        operations += 1

        @given(case=operation.as_strategy())
        @settings(max_examples=MAX_EXAMPLES, deadline=None, database=None,
                  suppress_health_check=list(HealthCheck))
        def run(case):
            wait = (case.query or {}).get("wait")
            if isinstance(wait, (int, float)) and not isinstance(wait, bool) and wait > MAX_WAIT_S:
                case.query["wait"] = MAX_WAIT_S
            case.call_and_validate(base_url=fuzz_api.url, timeout=REQUEST_TIMEOUT_S, headers=headers,
                                   excluded_checks=[positive_data_acceptance])

        try:
            run()
        except Exception as exc:  # noqa: BLE001 - collected and reported below
            failures.append(f"{operation.label}: {exc}")
    assert operations >= 20
    assert not failures, "\n\n".join(failures)
