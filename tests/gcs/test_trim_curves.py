"""The trim curves the console draws beside the measured power (gcs/trim_curves.py): the shipped file is what the
plant trims today (a plant change that leaves it stale fails here), and ``GET /api/airframes/{name}/trim``
serves it over real HTTP, validated by its model, with the one error body for an unknown airframe."""

from __future__ import annotations

import httpx
import pytest
from gcs_rig import serve

from gcs.api import build_app
from gcs.api.errors import ErrorBody
from gcs.api.models import TrimCurve
from gcs.auth import Tokens
from gcs.mission import AIRFRAMES
from gcs.server import Gcs
from gcs.trim_curves import SPEEDS, compute, curves


def test_every_registered_airframe_has_a_curve_over_every_speed():
    c = curves()
    assert set(c) == set(AIRFRAMES)
    for curve in c.values():
        TrimCurve.model_validate(curve)
        assert [p["speed"] for p in curve["points"] if p] == [v for v, p in zip(SPEEDS, curve["points"], strict=True)
                                                               if p]
        assert curve["points"][0]["branch"] == "hover"
    # The efficiency table's headline numbers (docs/efficiency.md).
    naca = {p["speed"]: p for p in c["xwing-naca0015"]["points"]}
    assert naca[12.0]["branch"] == "wing-borne" and naca[12.0]["power"] == pytest.approx(184, abs=1)
    assert naca[10.0]["branch"] == "quad-like" and naca[10.0]["power"] == pytest.approx(545, abs=1)
    assert {p["branch"] for p in c["quad"]["points"][1:]} == {"quad-like"}


@pytest.mark.parametrize("name", AIRFRAMES)
def test_the_shipped_curve_is_what_the_plant_trims_today(name):
    """If this fails, the plant changed: regenerate with ``python -m gcs.trim_curves --write``."""
    speeds = (0.0, 9.0, 12.0)
    fresh = compute(name, speeds)["points"]
    shipped = {p["speed"]: p for p in curves()[name]["points"] if p}
    for p in fresh:
        s = shipped[p["speed"]]
        assert s["power"] == pytest.approx(p["power"], abs=0.5), (name, p, s)
        assert s["lift_share"] == pytest.approx(p["lift_share"], abs=0.005) and s["branch"] == p["branch"]


def test_the_route_serves_the_curve_and_refuses_an_unknown_airframe():
    with serve(build_app(Gcs(fleet=None, tokens=Tokens("o" * 16, "v" * 16)))) as url, \
            httpx.Client(base_url=url, timeout=30.0) as client:
        r = client.get("/api/airframes/xwing-ag25/trim")
        assert r.status_code == 200
        curve = TrimCurve.model_validate(r.json())
        assert curve.airframe == "xwing-ag25" and len(curve.points) == len(SPEEDS)
        assert curve.points[10].branch == "wing-borne" and curve.points[10].power == pytest.approx(115, abs=1)
        r = client.get("/api/airframes/nope/trim")
        assert r.status_code == 404
        d = ErrorBody.model_validate(r.json()).detail
        assert d.code == "not_found" and "no airframe 'nope'" in d.message and "xwing-naca0015" in d.message
