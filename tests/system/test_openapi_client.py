"""A Python client generated from the gcs's own /openapi.json (openapi-python-client) reads the API into typed
objects: the vehicles, one vehicle's status, and the one error model of a 404, a 401, a 403 and a 504. The
gcs is real (uvicorn on loopback in this process, a real Fleet on a loopback Zenoh session whose vehicles
joined by publishing their status); the generator is its command line, as a user runs it."""

from __future__ import annotations

import importlib
import shutil
import subprocess
import sys

import httpx
import pytest
from gcs_rig import loopback_fleet, serve

from gcs.api import build_app
from gcs.auth import Tokens
from gcs.server import Gcs

pytestmark = pytest.mark.sitl  # it starts the generator's process

OPERATOR, VIEWER = "o" * 16, "v" * 16
PACKAGE = "xwing_api_generated"


@pytest.fixture(scope="module")
def gcs_url():
    with loopback_fleet(("x1", "x2")) as fleet, serve(build_app(Gcs(fleet=fleet, tokens=Tokens(OPERATOR, VIEWER)))) \
            as url:
        yield url


@pytest.fixture(scope="module")
def api(gcs_url, tmp_path_factory):
    """The client package generated from the running gcs's /openapi.json, imported."""
    exe = shutil.which("openapi-python-client")
    if exe is None:
        pytest.fail("openapi-python-client missing: pip install -e '.[test]'")
    root = tmp_path_factory.mktemp("client")
    (root / "openapi.json").write_bytes(httpx.get(f"{gcs_url}/openapi.json").raise_for_status().content)
    run = subprocess.run([exe, "generate", "--path", str(root / "openapi.json"), "--output-path",
                          str(root / PACKAGE), "--meta", "none", "--fail-on-warning"],
                         capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, run.stdout + run.stderr
    sys.path.insert(0, str(root))
    try:
        yield importlib.import_module(PACKAGE)
    finally:
        sys.path.remove(str(root))
        for name in [m for m in sys.modules if m == PACKAGE or m.startswith(PACKAGE + ".")]:
            del sys.modules[name]


def _module(api, path: str):
    return importlib.import_module(f"{api.__name__}.{path}")


def test_the_vehicles_come_back_as_typed_objects(api, gcs_url):
    models = _module(api, "models")
    listing = _module(api, "api.vehicles.vehicles")
    detail = _module(api, "api.vehicles.vehicle_detail")
    with api.Client(base_url=gcs_url) as client:
        got = listing.sync(client=client)
        assert isinstance(got, list) and len(got) == 2
        assert all(isinstance(v, models.VehicleSummary) for v in got), [type(v) for v in got]
        assert [v.id for v in got] == ["x1", "x2"] and got[0].mode == "disarmed" and got[0].controlled_by is None
        one = detail.sync("x1", client=client)
        assert isinstance(one, models.VehicleDetail) and isinstance(one.status, models.Status), one
        assert one.status.airframe == "xwing-naca0015" and one.heartbeat is True and one.events == []


def test_errors_come_back_as_the_one_error_model(api, gcs_url):
    models = _module(api, "models")
    detail = _module(api, "api.vehicles.vehicle_detail")
    arm = _module(api, "api.control.cmd_arm")
    with api.Client(base_url=gcs_url) as client:
        r = detail.sync_detailed("nope", client=client)
        assert r.status_code == 404 and isinstance(r.parsed, models.ErrorBody), r
        assert r.parsed.detail.code == models.ErrorDetailCode.NOT_FOUND
        assert r.parsed.detail.message == "no vehicle 'nope' (known: x1, x2)"
    # The bearer scheme: no token, the viewer's, the operator's (the test's vehicle answers no command: 504).
    for token, status, code in ((None, 401, "unauthorized"), (VIEWER, 403, "forbidden"), (OPERATOR, 504, "timeout")):
        client = api.AuthenticatedClient(base_url=gcs_url, token=token) if token else api.Client(base_url=gcs_url)
        with client:
            r = arm.sync_detailed("x1", client=client)
        assert r.status_code == status and isinstance(r.parsed, models.ErrorBody), (token, r)
        assert r.parsed.detail.code.value == code, r.parsed.detail
    assert "did not answer 'arm'" in r.parsed.detail.message
