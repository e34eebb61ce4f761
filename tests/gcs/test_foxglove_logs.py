"""Foxglove's schemas for xwing's messages (gcs/foxglove.py): the conversion's numbers, and `xwing logs export
--foxglove` on a log written the way the recorder wrote them before (unchunked, JSON channels only), read back
with the official reader's default calls and mcap-protobuf-support's decoder."""

from __future__ import annotations

import io
import json
import math
import subprocess
import sys

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap.writer import Writer
from mcap_protobuf.decoder import DecoderFactory

from flight import schemas as S
from flight.airframe import get_airframe
from gcs import foxglove as fox


def _rotate(q, v):
    """The quaternion (x, y, z, w) applied to the vector v."""
    x, y, z, w = q
    u = np.array([x, y, z])
    v = np.asarray(v, float)
    return 2 * u.dot(v) * u + (w * w - u.dot(u)) * v + 2 * w * np.cross(u, v)


@pytest.mark.parametrize("axis", [(1, 0, 0), (0, 0, 1), (0, 1, 0), (-1, 0, 0), (0.1, -0.2, 0.97), (-0.99, 0.1, 0.0)])
def test_an_arrow_points_along_its_motor_axis(axis):
    a = np.asarray(axis, float) / np.linalg.norm(axis)
    q = fox.quat_x_to(a)
    got = _rotate(q, (1.0, 0.0, 0.0))
    assert np.linalg.norm(got - a) < 1e-9, (got, a)
    assert abs(sum(c * c for c in q) - 1.0) < 1e-12


def _old_log(path, n_states: int = 300) -> list[dict]:
    """A log as the recorder wrote them before Foxglove's schemas: no chunks, JSON channels; states at 100 Hz
    along a circle with a yaw that turns, telemetry at 50 Hz, one status naming the airframe, a trajectory."""
    schemas = {name: json.dumps(s).encode() for name, s in S.json_schemas().items()}
    states = []
    with open(path, "wb") as fh:
        w = Writer(fh, use_chunking=False)
        w.start(profile="", library="xwing")
        ch = {}
        for kind, name in (("state", "State"), ("telemetry", "Telemetry"), ("status", "Status")):
            ch[kind] = w.register_channel(f"xwing/x1/{kind}", "json", w.register_schema(name, "jsonschema",
                                                                                       schemas[name]))
        ch["trajectory"] = w.register_channel("xwing/x1/trajectory", "json", w.register_schema("Trajectory",
                                                                                             "jsonschema", b"{}"))
        t0 = 1.8e9
        status = {"kind": "status", "vehicle": "x1", "airframe": "xwing-naca0015", "armed": True}
        w.add_message(ch["status"], log_time=int(t0 * 1e9), data=json.dumps(status).encode(), publish_time=0)
        from flight.traj.builtins import circle

        traj = circle(accel_g=1.0, radius=1.2, laps=1.0, altitude=1.2)
        w.add_message(ch["trajectory"], log_time=int(t0 * 1e9), data=json.dumps(traj.to_dict()).encode(),
                      publish_time=0)
        for i in range(n_states):
            t = t0 + 0.01 * (i + 1)
            yaw = 0.02 * i
            st = {"kind": "state", "vehicle": "x1", "wall": t, "position": [math.cos(yaw), math.sin(yaw), 1.2],
                  "q_wxyz": [math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)]}
            states.append(st)
            w.add_message(ch["state"], log_time=int(t * 1e9), data=json.dumps(st).encode(), publish_time=0)
            if i % 2 == 0:
                tel = {"kind": "telemetry", "vehicle": "x1", "wall": t, "motor_thrust": [6.0, 6.5, 7.0, 88.0],
                       "saturated": [False, False, False, True]}
                w.add_message(ch["telemetry"], log_time=int(t * 1e9), data=json.dumps(tel).encode(), publish_time=0)
        w.finish()
    return states


def test_export_adds_foxglove_schemas_to_an_older_log(tmp_path):
    src = tmp_path / "x1-20261201-120000.mcap"
    states = _old_log(src)
    run = subprocess.run([sys.executable, "-m", "xwing", "logs", "export", str(src), "--foxglove", "--json"],
                         capture_output=True, text=True, timeout=120)
    assert run.returncode == 0, run.stderr
    out = json.loads(run.stdout)
    dst = tmp_path / "x1-20261201-120000.foxglove.mcap"
    assert out["output"] == str(dst) and src.exists()
    assert out["messages"]["pose"] == out["messages"]["tf"] == out["messages"]["state"] == len(states)
    assert out["messages"]["thrust"] == out["messages"]["telemetry"] == 150 and out["messages"]["reference"] == 1
    reader = make_reader(io.BytesIO(dst.read_bytes()), decoder_factories=[DecoderFactory()])
    summary = reader.get_summary()
    assert {"foxglove.PoseInFrame", "foxglove.FrameTransform", "foxglove.SceneUpdate"} <= {
        sc.name for sc in summary.schemas.values()}
    assert summary.chunk_indexes and {ci.compression for ci in summary.chunk_indexes} == {"zstd"}
    poses = [m for _, _, _, m in reader.iter_decoded_messages(topics=["xwing/x1/foxglove/pose"])]
    assert len(poses) == len(states)
    for st, pose in zip(states, poses, strict=True):
        p, q = pose.pose.position, pose.pose.orientation
        assert math.dist((p.x, p.y, p.z), st["position"]) < 1e-12
        assert math.dist((q.w, q.x, q.y, q.z), st["q_wxyz"]) < 1e-12
        assert abs(pose.timestamp.seconds + pose.timestamp.nanos * 1e-9 - st["wall"]) < 1e-6
    tfs = [m for _, _, _, m in reader.iter_decoded_messages(topics=["xwing/x1/foxglove/tf"])]
    assert {(m.parent_frame_id, m.child_frame_id) for m in tfs} == {("world", "x1")}
    # The thrust arrows: one per motor at its position, 0.05 m + 0.4 m x thrust / max thrust, red at a bound.
    af = get_airframe("xwing-naca0015")
    scene = next(m for _, _, _, m in reader.iter_decoded_messages(topics=["xwing/x1/foxglove/thrust"]))
    arrows = scene.entities[0].arrows
    assert scene.entities[0].frame_id == "x1" and len(arrows) == 4
    for arrow, motor, f in zip(arrows, af.motors, (6.0, 6.5, 7.0, 88.0), strict=True):
        pos = arrow.pose.position
        assert math.dist((pos.x, pos.y, pos.z), motor.position) < 1e-9
        want = fox.ARROW_BASE + fox.ARROW_SPAN * f / af.max_thrust
        assert abs(arrow.shaft_length + arrow.head_length - want) < 1e-6
    assert [a.color.r > 0.9 for a in arrows] == [False, False, False, True]
    ref = next(m for _, _, _, m in reader.iter_decoded_messages(topics=["xwing/x1/foxglove/reference"]))
    pts = ref.entities[0].lines[0].points
    assert len(pts) > 50 and ref.entities[0].frame_id == "world"
    # The circle about the origin (radius 1.2, fitted by piecewise polynomials: within 2 cm), at 1.2 m.
    assert all(abs(math.hypot(p.x, p.y) - 1.2) < 0.02 and abs(p.z - 1.2) < 1e-6 for p in pts)


def test_export_refuses_what_is_not_a_log(tmp_path):
    bad = tmp_path / "notes.mcap"
    bad.write_text("not an mcap file")
    run = subprocess.run([sys.executable, "-m", "xwing", "logs", "export", str(bad), "--foxglove"],
                         capture_output=True, text=True, timeout=60)
    assert run.returncode == 2 and "not an MCAP file" in run.stderr, run.stderr
    assert not (tmp_path / "notes.foxglove.mcap").exists()
    run = subprocess.run([sys.executable, "-m", "xwing", "logs", "export", str(bad)], capture_output=True, text=True,
                         timeout=60)
    assert run.returncode == 2 and "--foxglove" in run.stderr, run.stderr
