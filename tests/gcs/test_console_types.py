"""The console's types: web/types/wire.d.ts is what the pydantic models give now (gcs/webtypes.py), `tsc -p web`
is clean against it and fails on a wrong field or a drifted schema, and the limits the console colours by come
from the Python constants (GET /api/vehicles/{vid}/limits).

tsc is the one `npm ci` installs (node_modules/.bin/tsc, .ci/run); this file installs nothing."""

from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

import pytest
from gcs_rig import GcsRig

from flight.airframe import get_airframe
from flight.supervisor import SupervisorParams
from gcs import server, webtypes
from gcs.trim_curves import WING_BORNE
from gcs.up import DEFAULT_FENCE
from sim.battery import OCV_POINTS

ROOT = Path(__file__).resolve().parents[2]
WEB = ROOT / "web"
TSC = ROOT / "node_modules" / ".bin" / "tsc"


def tsc(project: Path) -> subprocess.CompletedProcess:
    if not TSC.exists():
        pytest.fail(f"{TSC} missing: run `npm ci` at the repository root (.ci/run does)")
    return subprocess.run([str(TSC), "-p", "."], cwd=project, capture_output=True, text=True, timeout=300)


def error_lines(run: subprocess.CompletedProcess) -> list[str]:
    return [line for line in run.stdout.splitlines() if ": error TS" in line]


@pytest.fixture
def web_copy(tmp_path: Path) -> Path:
    """A copy of web/ (its JS, tsconfig and types) to break on purpose."""
    dst = tmp_path / "web"
    shutil.copytree(WEB, dst, ignore=shutil.ignore_patterns("*.html", "*.css", "*.md"))
    return dst


# ---- the generated declarations ----------------------------------------------------------------------------
def test_committed_wire_types_are_what_the_models_give():
    text = webtypes.render()
    assert webtypes.OUT.read_text() == text, "web/types/wire.d.ts is stale: run `python -m gcs.webtypes`"
    # Every model, and the models they contain (Band in ConsoleLimits, LimitsModel in PlanRequest, Report in
    # PlanResponse, ErrorDetail in ErrorBody, ...).
    nested = {"Band", "BusCounts", "ErrorDetail", "LimitsModel", "LoadedTrajectory", "Preview", "ReplayEvent",
              "ReplayMode", "ReplayState", "ReplayTelemetry", "ReplayTrajectory", "Report", "ScenePose",
              "TrimPoint", "ValidationItem", "Violation"}
    models = len(webtypes.RECEIVED) + len(webtypes.SENT) + len(webtypes.PARTIAL)
    assert text.count("export interface ") == models + len(nested) == 49
    assert all(f"export interface {n} {{" in text for n in nested)
    assert "  controlled_by: string | null;" in text  # a REST answer (VehicleSummary): every field present
    assert "  holder?: string | null;" in text  # the error body: an extra that does not apply is left out
    assert "  position: [number, number, number];" in text  # a Vec3 is a 3-tuple
    assert '  kind: "state";' in text and '  level: "info" | "warning" | "error";' in text
    assert "  traj_time: number | null;" in text  # received: present even where Python has a default
    assert "  wind?: [number, number, number] | null;" in text  # sent: may be left out
    assert "each -30.0 <= x <= 30.0" in text  # a tuple's item bounds in its comment


def test_check_exits_1_on_a_stale_file_and_0_on_a_fresh_one(tmp_path, capsys):
    out = tmp_path / "wire.d.ts"
    assert webtypes.main(["--check", "--out", str(out)]) == 1
    assert "missing" in capsys.readouterr().err
    assert webtypes.main(["--out", str(out)]) == 0 and out.read_text() == webtypes.render()
    assert webtypes.main(["--check", "--out", str(out)]) == 0
    out.write_text(out.read_text().replace("battery_voltage", "battery_volts"))
    assert webtypes.main(["--check", "--out", str(out)]) == 1
    assert "stale" in capsys.readouterr().err


def test_json_schema_to_typescript():
    t = webtypes.ts_type
    assert t({"type": "integer"}) == "number"
    assert t({"anyOf": [{"type": "number"}, {"type": "null"}]}) == "number | null"
    assert t({"type": "array", "items": {"type": "string"}}) == "string[]"
    union = {"anyOf": [{"type": "number"}, {"type": "string"}]}
    assert t({"type": "array", "items": union}) == "Array<number | string>"
    assert t({"type": "array", "prefixItems": [{"type": "integer"}, {"type": "number"}]}) == "[number, number]"
    assert t({"enum": ["a", "b"], "type": "string"}) == '"a" | "b"'
    assert t({"type": "object", "additionalProperties": {"type": "number"}}) == "Record<string, number>"
    assert t({"$ref": "#/$defs/Band"}) == "Band"
    with pytest.raises(ValueError, match="inline object"):
        t({"type": "object", "properties": {"x": {"type": "number"}}})


# ---- tsc ---------------------------------------------------------------------------------------------------
def test_tsc_is_clean_on_the_console():
    run = tsc(WEB)
    assert run.returncode == 0 and error_lines(run) == [], run.stdout[-3000:]


def test_tsc_fails_on_a_field_the_wire_message_does_not_have(web_copy):
    app = web_copy / "app.js"
    src = app.read_text()
    assert src.count("st.fc_link_age") == 1
    app.write_text(src.replace("st.fc_link_age", "st.fc_link_ag"))
    run = tsc(web_copy)
    errors = error_lines(run)
    assert run.returncode != 0 and len(errors) == 1, run.stdout
    assert errors[0].startswith("app.js(") and "Property 'fc_link_ag' does not exist on type 'Status'" in errors[0]


def test_tsc_fails_when_a_python_field_is_renamed(web_copy):
    """A schema change on the Python side (Telemetry.battery_voltage renamed) breaks the console's check."""
    wire = web_copy / "types" / "wire.d.ts"
    wire.write_text(wire.read_text().replace("  battery_voltage: number;", "  battery_volts: number;"))
    run = tsc(web_copy)
    errors = error_lines(run)
    assert run.returncode != 0 and errors, run.stdout
    assert all("'battery_voltage'" in e for e in errors) and any(e.startswith("app.js(") for e in errors), errors


def test_tsc_fails_on_a_wrong_annotation(web_copy):
    (web_copy / "wrong.js").write_text(
        '/** @type {import("./types/wire").SimControl} */\n'
        'export const body = { wind: [1, 2] };\n'  # a 2-tuple where SimControl has a 3-vector
        '/** @type {import("./types/wire").State} */\n'
        'export const state = { kind: "status" };\n')
    run = tsc(web_copy)
    errors = [e for e in error_lines(run) if e.startswith("wrong.js")]
    assert run.returncode != 0 and len(errors) == 2, run.stdout
    assert errors[0].startswith("wrong.js(2,") and errors[1].startswith("wrong.js(4,"), errors


# ---- the limits the console colours by ---------------------------------------------------------------------
def test_console_limits_follow_the_supervisor_and_the_airframe():
    lim = server.console_limits("x1", "xwing-ag25", {})
    sp = SupervisorParams()
    assert lim.cells == get_airframe("xwing-ag25").params.battery.cells == 6
    assert (lim.cell_empty, lim.cell_full) == (sp.battery_low_cell, OCV_POINTS[-1]) == (3.5, 4.2)
    assert (lim.fc_link_age.bad, lim.mocap_age.bad, lim.gcs_age.bad) == (sp.fc_heartbeat_timeout, sp.estimate_timeout,
                                                                          sp.gcs_timeout) == (1.5, 0.25, 0.5)
    assert (lim.fc_link_age.warn, lim.mocap_age.warn, lim.gcs_age.warn) == (1.2, 0.1, 0.3)
    assert (lim.indi_residual.warn, lim.indi_residual.bad) == (server.INDI_RESIDUAL_WARN, server.INDI_RESIDUAL_BAD)
    # A lower supervisor limit pulls the amber band down with it; an unknown airframe has no cell count.
    low = server.console_limits("x1", "someone-elses", {"gcs_timeout": 0.2, "battery_low_cell": 3.4})
    assert low.cells is None and low.cell_empty == 3.4 and (low.gcs_age.warn, low.gcs_age.bad) == (0.2, 0.2)


@pytest.fixture(scope="module")
def rig(tmp_path_factory):
    r = GcsRig(tmp_path_factory.mktemp("gcs"))
    try:
        r.wait_vehicle("x1")
        yield r
    finally:
        r.close()


@pytest.mark.sitl
def test_limits_route_serves_the_vehicles_limits(rig):
    c = rig.http(rig.operator, "limits")
    lim = c.get("/api/vehicles/x1/limits").json()
    sp = SupervisorParams()
    airframe = c.get("/api/vehicles/x1").json()["airframe"]
    af = get_airframe(airframe)
    fence = list(DEFAULT_FENCE)  # xwing up's, given to every vehicle it starts
    assert lim == {"vehicle": "x1", "cells": get_airframe(airframe).params.battery.cells,
                   "cell_empty": sp.battery_low_cell, "cell_full": OCV_POINTS[-1],
                   "fc_link_age": {"warn": 1.2, "bad": sp.fc_heartbeat_timeout},
                   "mocap_age": {"warn": 0.1, "bad": sp.estimate_timeout},
                   "gcs_age": {"warn": 0.3, "bad": sp.gcs_timeout},
                   "indi_residual": {"warn": server.INDI_RESIDUAL_WARN, "bad": server.INDI_RESIDUAL_BAD},
                   "max_thrust_per_motor": pytest.approx(af.thrust_map.max_thrust(af.params.rotor.v_ref), rel=1e-12),
                   "wing_lift_share_borne": WING_BORNE, "geofence": fence}
    assert c.get("/api/vehicles/nope/limits").status_code == 404
    schema = c.get("/openapi.json").json()["paths"]["/api/vehicles/{vid}/limits"]["get"]["responses"]["200"]
    assert schema["content"]["application/json"]["schema"] == {"$ref": "#/components/schemas/ConsoleLimits"}
    # Parameters set through the gcs move the bands the console shows.
    r = c.post("/api/vehicles/x1/params", json={"supervisor": {"gcs_timeout": 0.8, "battery_low_cell": 3.4}})
    assert r.status_code == 200 and r.json()["accepted"], r.text
    try:
        lim = c.get("/api/vehicles/x1/limits").json()
        assert lim["gcs_age"] == {"warn": 0.3, "bad": 0.8} and lim["cell_empty"] == 3.4
    finally:
        c.post("/api/vehicles/x1/params", json={"supervisor": {"gcs_timeout": sp.gcs_timeout,
                                                               "battery_low_cell": sp.battery_low_cell}})
