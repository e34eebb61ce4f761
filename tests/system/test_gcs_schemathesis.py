"""schemathesis over every route of a real ``xwing gcs`` (uvicorn on loopback): generated inputs, positive and
negative, with NaN, Infinity, 1e308, 2**64, 300-character strings and paths mixed in (tests/api_fuzz.py). No
response may be a server error or missing, and every response is one the route documents or a 4xx.

Before the HTTP limits of issue 14, 149 of ~3600 such requests in 60 s gave 500: the default 422 handler
echoed a NaN input it could not serialise, a 1e308 start point or geofence planned to infinity, a 300-character
airframe name failed to open as a file. tests/system/test_gcs_fuzz.py runs the schemathesis CLI against a real vehicle.
"""

from __future__ import annotations

import time

import pytest
from api_fuzz import fuzz
from gcs_rig import GcsRig

pytestmark = [pytest.mark.sitl, pytest.mark.slow]

FUZZ_SECONDS = 55.0
"""The fuzzing itself; with the gcs's start and stop the test takes about 70 s on the 2-core machine."""


@pytest.fixture(scope="module")
def rig(tmp_path_factory):
    r = GcsRig(tmp_path_factory.mktemp("fuzz"), vehicles=0, command="gcs")
    try:
        yield r
    finally:
        r.close()


def test_no_input_gives_a_server_error(rig, record_property):
    t0 = time.monotonic()
    stats = fuzz(rig.url, rig.operator, FUZZ_SECONDS, examples=10, seed=14)
    took = time.monotonic() - t0
    print(f"schemathesis: {stats.summary()} in {took:.0f} s")
    record_property("fuzz_requests", stats.requests)
    record_property("fuzz_5xx", stats.count_5xx)
    assert stats.count_5xx == 0, "\n".join(stats.server_errors + stats.dropped)
    assert not stats.undocumented, "\n".join(stats.undocumented)
    # It reached every route, and more than the 404 of a vehicle that is not there.
    assert stats.operations >= 30 and stats.requests > 20 * stats.operations, stats.summary()
    assert stats.statuses[200] > 50 and stats.statuses[422] > 100, stats.summary()
    assert took < FUZZ_SECONDS + 15
