"""Wire schemas: round trips, and malformed or non-finite messages refused with the field named."""

import json

import jsonschema
import pytest

from flight import schemas as S


def _common(**kw):
    return dict(vehicle="x1", seq=3, t=12.5, wall=1.7e9, **kw)


def test_round_trip_and_json_schema():
    m = S.Mocap(**_common(t_capture=12.49, position=(1.0, 2.0, 3.0), q_wxyz=(1.0, 0.0, 0.0, 0.0)))
    back = S.decode(S.Mocap, S.encode(m))
    assert back == m
    jsonschema.validate(json.loads(S.encode(m)), S.json_schemas()["Mocap"])
    assert set(S.json_schemas()) >= {"State", "Telemetry", "Status", "Event", "CommandRequest", "CommandReply"}


@pytest.mark.parametrize(
    ("payload", "needle"),
    [
        (b"{nope", "not valid JSON"),
        (json.dumps({"verb": "fly"}), "field 'verb'"),
        (json.dumps({"verb": "arm", "extra": 1}), "field 'extra'"),
        ('{"verb": "arm", "args": {"x": NaN}}', "field 'args"),
    ],
)
def test_malformed_commands_are_refused_with_a_reason(payload, needle):
    with pytest.raises(S.SchemaError, match=needle):
        S.decode(S.CommandRequest, payload, "cmd")


def test_non_finite_numbers_and_bad_vehicle_ids_are_refused():
    with pytest.raises(S.SchemaError, match="field 'position.0'"):
        S.decode(S.Mocap, json.dumps(_common(t_capture=1.0, q_wxyz=[1, 0, 0, 0])).replace(
            "}", ', "position": [Infinity, 0, 0]}'))
    with pytest.raises(S.SchemaError, match="vehicle id 'X 1'"):
        S.key("X 1", "state")
    assert S.key("x1", "cmd/arm") == "xwing/x1/cmd/arm"


def test_every_topic_has_a_typed_encoding_naming_its_model():
    from flight.schemas import encoding_of, json_schemas

    names = set(json_schemas())
    cases = {"xwing/x1/state": "State", "xwing/x1/telemetry": "Telemetry", "xwing/x1/status": "Status",
             "xwing/x1/events": "Event", "xwing/x1/mocap": "Mocap", "xwing/x1/truth": "Truth",
             "xwing/x1/heartbeat/gcs": "Heartbeat", "xwing/x1/cmd/arm": "CommandRequest",
             "xwing/x1/sim/control": "SimControl"}
    for key, model in cases.items():
        assert encoding_of(key) == f"application/json;xwing.{model}" and model in names, key
    assert encoding_of("xwing/x1/cmd/takeoff", reply=True) == "application/json;xwing.CommandReply"
    assert encoding_of("xwing/x1/sim/control", reply=True) == "application/json;xwing.CommandReply"
    assert encoding_of("xwing/x1/bogus") is None and encoding_of("other/x1/state") is None
    assert encoding_of("xwing/x1/state", reply=True) is None  # a publication, never a reply


def test_xwing_schema_prints_one_model_all_or_the_topics_and_refuses_an_unknown_name(capsys):
    from flight.schemas import json_schemas
    from xwing.cli import main

    assert main(["schema", "State"]) == 0
    assert json.loads(capsys.readouterr().out) == json_schemas()["State"]
    assert main(["schema"]) == 0
    assert set(json.loads(capsys.readouterr().out)) == set(json_schemas())
    assert main(["schema", "--topics"]) == 0
    out = capsys.readouterr().out
    assert "xwing/<vehicle>/state" in out and "application/json;xwing.State" in out and "CommandReply" in out
    assert main(["schema", "Stat"]) == 2
    err = capsys.readouterr().err
    assert "unknown message 'Stat'" in err and "State" in err
