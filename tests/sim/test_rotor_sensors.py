"""Rotor physics and sensor statistics: known numbers with stated tolerances."""

import math
import statistics

import pytest

from flight.airframe import RHO_AIR
from sim.battery import Battery, cell_ocv
from sim.plant import Plant, PlantConfig
from sim.rotor import Rotors, induced_velocity
from sim.sensors import SensorParams
from sim.wind import Wind, WindParams


def test_glauert_induced_velocity_limits():
    area, t = 0.0248, 6.0
    vh = math.sqrt(t / (2 * RHO_AIR * area))
    assert induced_velocity(t, 0.0, 0.0, area) == pytest.approx(vh, rel=1e-9)
    # Fast edgewise flight: v_i -> T / (2 rho A V).
    assert induced_velocity(t, 0.0, 30.0, area) == pytest.approx(t / (2 * RHO_AIR * area * 30.0), rel=0.01)
    # Axial climb at V: v_i = -V/2 + sqrt(V^2/4 + v_h^2).
    v = 5.0
    assert induced_velocity(t, v, 0.0, area) == pytest.approx(-v / 2 + math.sqrt(v * v / 4 + vh * vh), rel=1e-6)


def test_blade_element_thrust_in_inflow_at_fixed_speed(naca):
    """Thrust at a held speed: the static map in hover; axial inflow lowers it to zero at the pitch speed
    J_0 n D, less than linearly (the induced velocity falls with it, as measured C_T(J) curves do); edgewise
    flow raises it (translational lift: thrust coefficients "stay constant or grow with increasing advance
    ratio" at inflow angles of 0-15 deg to the disc, Int. J. Aerospace Eng. 2018, 2560370)."""
    rot = Rotors(naca)
    k = 12.0
    static = naca.thrust_map.thrust(k)
    j0 = naca.params.rotor.zero_thrust_advance_ratio
    pitch_speed = j0 * naca.params.rotor.prop_diameter * k * 1000 / 60
    assert rot.steady_thrust(k, 0.0, 0.0) == pytest.approx(static, rel=1e-9)
    last = static
    for frac in (0.1, 0.25, 0.5, 0.75):
        t = rot.steady_thrust(k, frac * pitch_speed)
        assert static * (1 - frac) < t < last  # falls, but less than the linear law 1 - J/J_0
        last = t
    assert rot.steady_thrust(k, 0.5 * pitch_speed) / static == pytest.approx(0.589, abs=0.005)
    assert rot.steady_thrust(k, pitch_speed) == pytest.approx(0.0, abs=1e-9)
    assert rot.steady_thrust(k, pitch_speed + 1.0) == pytest.approx(0.0, abs=1e-9)
    # Edgewise: +4 % at 5 m/s, +13 % at 10 m/s near hover speed; 15 deg of axial inflow at 10 m/s: about level.
    assert rot.steady_thrust(k, 0.0, 5.0) / static == pytest.approx(1.038, abs=0.003)
    assert rot.steady_thrust(k, 0.0, 10.0) / static == pytest.approx(1.130, abs=0.003)
    a15 = math.radians(15.0)
    assert rot.steady_thrust(k, 10.0 * math.sin(a15), 10.0 * math.cos(a15)) / static == pytest.approx(1.0, abs=0.02)
    # The fixed point holds: T = T_0 f(v_i(T)).
    t = rot.steady_thrust(k, 3.0, 8.0)
    vi = induced_velocity(t, 3.0, 8.0, naca.rotor_area)
    assert t == pytest.approx(static * rot.inflow_factor(k, static, 3.0, vi), rel=1e-9)
    # The inverse used by trim finds the speed that gives a thrust in inflow.
    for thrust in (2.0, 6.0, 20.0):
        kk = rot.krpm_for_thrust(thrust, 3.0, 8.0)
        assert rot.steady_thrust(kk, 3.0, 8.0) == pytest.approx(thrust, rel=1e-6)


def test_rotor_step_settles_on_the_steady_inflow_thrust(naca):
    """The per-tick model (last tick's induced velocity) converges to the steady fixed point."""
    rot = Rotors(naca)
    rot.set_speeds(15.0)
    u = naca.thrust_map.command_for_krpm(15.0, naca.params.rotor.v_ref)
    axis = naca.motors[0].thrust_axis
    # Body airspeed 9 m/s along x: mostly edgewise, a little axial on the 5 deg tilted axes.
    for _ in range(300):
        rot.step((u,) * 4, True, naca.params.rotor.v_ref, 0.001, 9.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    va = 9.0 * axis[0]
    ve = math.sqrt(9.0 ** 2 - va * va)
    assert rot.krpm[0] == pytest.approx(15.0, rel=1e-9)
    assert rot.thrust[0] == pytest.approx(rot.steady_thrust(15.0, va, ve), rel=1e-6)
    assert rot.thrust[0] > naca.thrust_map.thrust(15.0)  # mostly edgewise here: more than static


def test_too_low_a_pitch_speed_is_refused(naca):
    rp = naca.params.rotor.model_copy(update={"zero_thrust_advance_ratio": 0.2})
    bad = naca.params.model_copy(update={"rotor": rp})
    from flight.airframe import derive
    with pytest.raises(ValueError, match="zero_thrust_advance_ratio 0.2 gives a pitch speed"):
        Rotors(derive(bad))


def test_h_force_opposes_edgewise_flow(naca):
    rot = Rotors(naca)
    rot.set_speeds(12.0)
    u = naca.thrust_map.command_for_krpm(12.0, naca.params.rotor.v_ref)
    fx, fy, *_ = rot.step((u,) * 4, True, naca.params.rotor.v_ref, 0.001, 8.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    c_h = naca.params.rotor.h_force_coeff
    expected_x = expected_y = 0.0
    for m, t in zip(naca.motors, rot.thrust, strict=True):
        a = m.thrust_axis
        va = 8.0 * a[0]
        edge = (8.0 - va * a[0], -va * a[1])  # airspeed in the disc plane
        expected_x += t * a[0] - c_h * t * edge[0]
        expected_y += t * a[1] - c_h * t * edge[1]
    assert fx == pytest.approx(expected_x, rel=1e-9)
    assert fy == pytest.approx(expected_y, abs=1e-9)
    assert fx < -0.5  # about -c_H T V = -1.4 N: the disc's drag against the flow


def test_yaw_reaction_torque_signs_in_the_plant(naca):
    """Spinning up the clockwise props 1 and 4 more than 2 and 3 yaws the body to +z (counter-clockwise)."""
    plant = Plant(naca, PlantConfig(ground=False, aero=False, gravity=False, sensors=SensorParams(noise=False)))
    for _ in range(100):
        plant.step((0.6, 0.3, 0.3, 0.6))
    assert plant.w[2] > 0.05
    assert abs(plant.w[0]) < 1e-6 and abs(plant.w[1]) < 1e-6  # diagonal pairs: no roll or pitch


def test_imu_noise_statistics(naca):
    sp = SensorParams(accel_vibration=0.0, gyro_vibration=0.0, accel_bias_walk=0.0, gyro_bias_walk=0.0)
    plant = Plant(naca, PlantConfig(sensors=sp, seed=3))
    ax, gz = [], []
    for _ in range(4000):
        plant.step((0.0, 0.0, 0.0, 0.0), armed=False)
        ax.append(plant.sensors.imu.accel[0])
        gz.append(plant.sensors.imu.gyro[2])
    assert statistics.pstdev(ax) == pytest.approx(sp.accel_noise, rel=0.05)
    assert statistics.pstdev(gz) == pytest.approx(sp.gyro_noise, rel=0.05)
    assert abs(statistics.fmean(ax)) < 4 * sp.accel_noise / math.sqrt(4000)


def test_imu_vibration_grows_with_motor_speed(naca):
    sp = SensorParams(accel_noise=0.0, gyro_noise=0.0, accel_bias_walk=0.0, gyro_bias_walk=0.0)
    quiet = Plant(naca, PlantConfig(sensors=sp))
    loud = Plant(naca, PlantConfig(sensors=sp))
    spread = []
    for plant, u in ((quiet, 0.1), (loud, 0.4)):
        xs = []
        for _ in range(600):
            plant.step((u, u, u, u))
            xs.append(plant.sensors.imu.accel[0])
        spread.append(statistics.pstdev(xs[300:]))
    assert spread[1] > 2.0 * spread[0] > 0.0


def test_mocap_noise_and_dropout_rate(naca):
    sp = SensorParams(mocap_dropout=0.25)
    plant = Plant(naca, PlantConfig(sensors=sp, seed=5))
    xs, n = [], 0
    for _ in range(20_000):
        plant.step((0.0, 0.0, 0.0, 0.0), armed=False)
        if plant.sensors.mocap_new:
            n += 1
            xs.append(plant.sensors.mocap.position[0])
    assert n / 4000 == pytest.approx(0.75, abs=0.03)  # 4000 captures in 20 s, a quarter lost
    assert statistics.pstdev(xs) == pytest.approx(sp.mocap_position_noise, rel=0.1)


def test_turbulence_has_the_stated_intensity():
    wind = Wind(WindParams(turbulence=1.5, turbulence_time=0.2), seed=9)
    ys = [wind.sample(i * 0.001, 0.001)[1] for i in range(200_000)]
    assert statistics.pstdev(ys[5000:]) == pytest.approx(1.5, rel=0.1)


def test_battery_open_circuit_curve_and_resistance():
    assert cell_ocv(1.0) == pytest.approx(4.20) and cell_ocv(0.0) == pytest.approx(3.27)
    assert cell_ocv(0.55) == pytest.approx(0.5 * (3.79 + 3.82))
    b = Battery(6, 2800.0, 0.02, soc=0.5)
    v = b.step(500.0, 0.01)
    e = 6 * cell_ocv(0.5)
    assert v * b.current == pytest.approx(500.0, rel=1e-9)  # the load gets its power
    assert v == pytest.approx(e - 0.02 * b.current, rel=1e-9)
