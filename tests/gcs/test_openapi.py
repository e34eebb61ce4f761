"""The API's contract as /openapi.json states it (gcs/api/): every route under /api has a typed 2xx, declares the
errors it can answer, all with the one error model, and the operator routes the bearer scheme; and, over real
HTTP (uvicorn in this process, a real Fleet on a loopback Zenoh session), every refusal has that
shape: FastAPI's own 404/405/422, the routes' 401/403/404/409 and the guards' 401/413."""

from __future__ import annotations

import httpx
import pytest
from gcs_rig import loopback_fleet, serve

from gcs.api import build_app
from gcs.api.errors import ErrorBody, ErrorDetail
from gcs.auth import Tokens
from gcs.server import BODY_MAX, Gcs

OPERATOR, VIEWER = "o" * 16, "v" * 16
READ_ONLY_POSTS = {"/api/plan", "/api/viser/session"}
"""POST routes anyone (planning) or a viewer (the 3D view's cookie) may use."""
ERROR_REF = "#/components/schemas/ErrorBody"


@pytest.fixture(scope="module")
def spec() -> dict:
    return build_app(Gcs(fleet=None, tokens=Tokens(OPERATOR, VIEWER))).openapi()


def _operations(spec: dict):
    for path, ops in spec["paths"].items():
        for method, op in ops.items():
            yield method, path, op


def test_every_route_under_api_has_a_typed_success(spec):
    ops = list(_operations(spec))
    assert len(ops) >= 30 and all(p.startswith("/api/") for _, p, _ in ops), [p for _, p, _ in ops]
    for method, path, op in ops:
        ok = {c: r for c, r in op["responses"].items() if c.startswith("2")}
        assert len(ok) == 1, (method, path, ok)
        code, resp = next(iter(ok.items()))
        if code == "204":  # the 3D view's cookie: no body
            assert "content" not in resp, (method, path)
            continue
        (media,) = resp["content"].values()
        assert media["schema"] not in ({}, {"type": "object"}), (method, path, media)


def test_operation_ids_are_the_route_names(spec):
    ids = [op["operationId"] for _, _, op in _operations(spec)]
    assert len(set(ids)) == len(ids) and {"vehicles", "vehicle_detail", "cmd_arm", "upload", "plan"} <= set(ids), ids


def test_every_error_response_refers_to_the_one_error_model(spec):
    seen = set()
    for method, path, op in _operations(spec):
        for code, resp in op["responses"].items():
            if code[0] in "45":
                seen.add(code)
                assert resp["content"]["application/json"]["schema"] == {"$ref": ERROR_REF}, (method, path, code)
    assert {"401", "403", "404", "409", "413", "422", "429", "504"} <= seen, seen
    schemas = spec["components"]["schemas"]
    assert "HTTPValidationError" not in schemas and "ValidationError" not in schemas
    detail = schemas["ErrorDetail"]
    assert detail["required"] == ["code", "message"] and "not_found" in detail["properties"]["code"]["enum"]


def test_operator_routes_declare_401_403_and_the_bearer_scheme(spec):
    schemes = spec["components"]["securitySchemes"]
    assert schemes["bearer"] == {"type": "http", "scheme": "bearer", "description": schemes["bearer"]["description"]}
    assert schemes["xwingToken"]["in"] == "header" and schemes["xwingToken"]["name"] == "X-Xwing-Token"
    changing = [(m, p, op) for m, p, op in _operations(spec) if m in ("post", "delete") and p not in READ_ONLY_POSTS]
    assert len(changing) >= 15, [p for _, p, _ in changing]
    for method, path, op in changing:
        assert {"401", "403", "404"} <= set(op["responses"]), (method, path, sorted(op["responses"]))
        assert op["security"] == [{"bearer": []}, {"xwingToken": []}], (method, path, op.get("security"))
    # Planning and whoami take a token optionally; reads take none.
    assert {} in spec["paths"]["/api/plan"]["post"]["security"]
    assert "security" not in spec["paths"]["/api/vehicles"]["get"]
    assert "429" in spec["paths"]["/api/plan"]["post"]["responses"]
    assert "413" in spec["paths"]["/api/vehicles/{vid}/trajectory"]["post"]["responses"]


def test_success_schemas_name_their_models(spec):
    def ref(path: str, method: str = "get") -> str:
        return spec["paths"][path][method]["responses"]["200"]["content"]["application/json"]["schema"]

    assert ref("/api/vehicles") == {"type": "array", "items": {"$ref": "#/components/schemas/VehicleSummary"},
                                    "title": ref("/api/vehicles")["title"]}
    assert ref("/api/vehicles/{vid}")["$ref"].endswith("/VehicleDetail")
    assert ref("/api/vehicles/{vid}/arm", "post")["$ref"].endswith("/CommandReply")
    assert ref("/api/plan", "post")["$ref"].endswith("/PlanResponse")
    assert ref("/api/logs/{name}/replay")["$ref"].endswith("/ReplayData")


# ---- the shape, over real HTTP ------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def client():
    """The app served by uvicorn in this process over a real Fleet on loopback Zenoh that knows vehicle x1."""
    with loopback_fleet(("x1",)) as fleet, serve(build_app(Gcs(fleet=fleet, tokens=Tokens(OPERATOR, VIEWER)))) as url:
        with httpx.Client(base_url=url, timeout=30.0) as c:
            yield c


def _detail(r) -> dict:
    """The body's detail, checked against the one error model."""
    assert r.headers["content-type"] == "application/json", r.text
    return ErrorBody.model_validate(r.json()).detail.model_dump(exclude_none=True)


def test_every_refusal_has_the_one_shape(client):
    op, viewer = {"Authorization": f"Bearer {OPERATOR}"}, {"X-Xwing-Token": VIEWER}
    cases = [
        ("GET", "/api/vehicles/nope", {}, None, 404, "not_found", "no vehicle 'nope' (known: x1)"),
        ("GET", "/api/no-such-route", {}, None, 404, "not_found", "Not Found"),
        ("PUT", "/api/vehicles", {}, None, 405, "method_not_allowed", "Method Not Allowed"),
        ("POST", "/api/vehicles/x1/arm", {}, None, 401, "unauthorized", "send the operator token"),
        ("POST", "/api/vehicles/x1/arm", viewer, None, 403, "forbidden", "viewer token is read-only"),
        ("POST", "/api/vehicles/x1/params", op, {}, 422, "invalid", "give controller and/or supervisor"),
        ("POST", "/api/vehicles/x1/arm?token=abc", {}, None, 401, "unauthorized", "not accepted on the API"),
        ("POST", "/api/plan", op, {"builtin": "hover", "junk": 1}, 422, "invalid", "junk: Extra inputs"),
        ("GET", "/api/logs/nope.mcap/replay", {}, None, 404, "not_found", "no flight log 'nope.mcap'"),
    ]
    for method, path, headers, body, status, code, text in cases:
        r = client.request(method, path, headers=headers, json=body)
        d = _detail(r)
        assert r.status_code == status and d["code"] == code and text in d["message"], (method, path, d)
    d = _detail(client.post("/api/plan", json={"builtin": "hover", "junk": 1}))
    assert d["errors"][0]["loc"] == ["body", "junk"] and d["errors"][0]["type"] == "extra_forbidden", d
    r = client.post("/api/plan", content=b"x" * (BODY_MAX + 1), headers={"Content-Type": "application/json"})
    assert r.status_code == 413 and _detail(r)["code"] == "too_large"


def test_openapi_json_is_the_documented_one(client, spec):
    assert client.get("/openapi.json").json() == spec


def test_the_control_lease_refusal_names_the_holder(client):
    a = {"Authorization": f"Bearer {OPERATOR}", "X-Xwing-Console": "console-a"}
    b = {"Authorization": f"Bearer {OPERATOR}", "X-Xwing-Console": "console-b"}
    assert client.post("/api/vehicles/x1/control", headers=a).json() == {"vehicle": "x1", "controlled_by": "console-a"}
    try:
        r = client.post("/api/vehicles/x1/heartbeat", headers=b, json={"on": False})
        d = _detail(r)
        assert r.status_code == 409 and d["code"] == "controlled_by_other" and d["holder"] == "console-a", d
        assert "takeover: true" in d["message"] and d["reason"] == d["message"]
        assert ErrorDetail.model_validate(r.json()["detail"]).holder == "console-a"
    finally:
        assert client.delete("/api/vehicles/x1/control", headers=a).json()["released"] is True
