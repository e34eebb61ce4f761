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
