"""Airframe files: validation names the field and the limit; derived geometry and inertia are right."""

import math
import tomllib

import pytest

from flight.airframe import (
    AIRFRAME_DIR,
    AirframeError,
    available_airframes,
    derive,
    load_airframe,
    parse_airframe,
)


def _data(name="xwing-naca0015"):
    return tomllib.loads((AIRFRAME_DIR / f"{name}.toml").read_text())


def test_shipped_airframes_load_with_thesis_masses():
    assert available_airframes() == ["quad", "xwing-ag25", "xwing-naca0015"]
    masses = {n: derive(load_airframe(n)).mass for n in available_airframes()}
    assert masses["xwing-naca0015"] == pytest.approx(2.5, abs=1e-9)
    assert masses["xwing-ag25"] == pytest.approx(2.2, abs=1e-9)
    # DESIGN section 5: the quad is the baseline without the wings' 0.70 kg.
    assert masses["quad"] == pytest.approx(2.5 - 0.70, abs=0.005)


@pytest.mark.parametrize(
    ("section", "field", "value", "needle"),
    [
        ("mass", "wing", -0.1, "greater than or equal to 0"),
        ("geometry", "chord", 5.0, "less than or equal to 1"),
        ("rotor", "figure_of_merit", 1.5, "less than or equal to 0.9"),
        ("battery", "cells", 0, "greater than or equal to 1"),
        ("wing", "airfoil", "naca2412", "naca0015"),
    ],
)
def test_bad_value_is_refused_naming_field_and_limit(section, field, value, needle):
    data = _data()
    data[section][field] = value
    with pytest.raises(AirframeError) as exc:
        parse_airframe(data, "test.toml")
    msg = str(exc.value)
    assert f"field '{section}.{field}'" in msg
    assert needle in msg


def test_unknown_field_and_unknown_name_are_refused():
    data = _data()
    data["mass"]["hubb"] = 0.5
    with pytest.raises(AirframeError, match=r"mass\.hubb"):
        parse_airframe(data)
    with pytest.raises(AirframeError, match="unknown airframe 'nope'; known: quad"):
        load_airframe("nope")


def test_too_heavy_airframe_is_refused_with_the_limit():
    data = _data()
    data["mass"]["hub"] = 9.0
    with pytest.raises(AirframeError, match=r"thrust-to-weight 0\.\d\d .* below the limit 1\.2"):
        parse_airframe(data)


def test_unreadable_file_is_refused(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("name = [unclosed")
    with pytest.raises(AirframeError, match="not valid TOML"):
        load_airframe(bad)


def test_geometry_betaflight_quad_x(naca):
    names = [m.name for m in naca.motors]
    assert names == ["rear-right", "front-right", "rear-left", "front-left"]
    # 1.1 m motor-to-motor diagonal (thesis 5.1.1).
    p1, p4 = naca.motors[0].position, naca.motors[3].position
    assert math.dist(p1[:2], p4[:2]) == pytest.approx(1.1, abs=1e-9)
    # 1 and 4 clockwise, 2 and 3 counter-clockwise; tilt leans thrust so tilt and drag torque add in yaw.
    assert [m.spin for m in naca.motors] == [1.0, -1.0, -1.0, 1.0]
    for m in naca.motors:
        t = m.thrust_axis
        assert math.degrees(math.acos(t[2])) == pytest.approx(5.0, abs=1e-9)
        yaw_lever = m.position[0] * t[1] - m.position[1] * t[0]
        assert yaw_lever * m.spin > 0.0
    # Motors ahead of the leading edge: prop plane above the quarter chord by c/4 + gap.
    assert naca.motors[0].position[2] - naca.quarter_chord_z == pytest.approx(0.25 * 0.25 + 0.03)


def test_cg_at_quarter_chord_and_symmetric_inertia(naca, ag25):
    for af in (naca, ag25):
        assert af.quarter_chord_z == pytest.approx(0.0, abs=1e-12)
        J = af.inertia
        for i in range(3):
            for j in range(3):
                assert J[i][j] == pytest.approx(J[j][i], abs=1e-12)
        assert abs(J[0][1]) < 1e-12 and abs(J[0][2]) < 1e-12 and abs(J[1][2]) < 1e-12
    # +-45 deg X: roll and pitch inertia almost equal (only the hub/battery boxes differ); yaw larger.
    Jn = naca.inertia
    assert Jn[0][0] == pytest.approx(Jn[1][1], rel=0.02)
    assert Jn[2][2] > 1.5 * Jn[0][0]
    # +-20 deg AG25: the arms lie near the body y axis, so roll inertia far exceeds pitch inertia.
    assert ag25.inertia[0][0] > 3.0 * ag25.inertia[1][1]


def test_inertia_hand_calculation_of_point_masses(naca):
    """Ixx + Iyy - Izz = 2 sum m z^2: a check on the parallel-axis bookkeeping (thin bodies aside)."""
    J = naca.inertia
    p = naca.params
    z_m = naca.motors[0].position[2]
    z_w = -0.25 * p.geometry.chord
    # Hub and battery boxes contribute 2 * m * (h^2/12 + z^2) each; plates m c^2/12 in the span plane.
    hub_z = naca.hub_z
    boxes = 2 * p.mass.hub * (0.08**2 / 12 + hub_z**2) + 2 * p.mass.battery * (0.05**2 / 12 + hub_z**2)
    plates = 4 * 2 * p.mass.wing * (p.geometry.chord**2 / 12 + z_w**2)
    motors = 4 * 2 * p.mass.motor * z_m**2
    assert J[0][0] + J[1][1] - J[2][2] == pytest.approx(boxes + plates + motors, rel=1e-9)


def test_allocation_matrix_roll_pitch_yaw_signs(naca):
    G = naca.allocation_matrix()
    # Row 0: thrust along z per motor = cos 5 deg.
    assert all(g == pytest.approx(math.cos(math.radians(5))) for g in G[0])
    # Roll (tau_x): right motors (1, 2) push the right side up -> negative tau_x... left positive.
    assert G[1][0] < 0 and G[1][1] < 0 and G[1][2] > 0 and G[1][3] > 0
    # Pitch (tau_y): front motors (2, 4) raise the nose -> negative tau_y in FLU.
    assert G[2][1] < 0 and G[2][3] < 0 and G[2][0] > 0 and G[2][2] > 0
    # Yaw: clockwise props (1, 4) give +z; lever of the tilt r sin 5 deg plus the drag torque ratio.
    lever = 0.55 * math.sin(math.radians(5)) + naca.drag_torque_ratio * math.cos(math.radians(5))
    assert G[3][0] == pytest.approx(lever, rel=1e-6) and G[3][3] == pytest.approx(lever, rel=1e-6)
    assert G[3][1] == pytest.approx(-lever, rel=1e-6)
