"""The plant: rigid-body invariants, free fall, determinism, hover, actuators, battery, sensors, faults."""

import math

import pytest

from flight.airframe import RHO_AIR
from sim.plant import Plant, PlantConfig
from sim.sensors import SensorParams
from sim.trim import Trimmer
from sim.wind import Gust, WindParams

QUIET = SensorParams(noise=False)


def _vacuum(af, **kw):
    return Plant(af, PlantConfig(aero=False, ground=False, sensors=QUIET, **kw))


@pytest.mark.parametrize("name", ["xwing-ag25", "xwing-naca0015"])
def test_torque_free_rotation_conserves_energy_and_angular_momentum(name, request):
    af = request.getfixturevalue("ag25" if name == "xwing-ag25" else "naca")
    plant = _vacuum(af, gravity=False)
    plant.set_state(position=(0, 0, 10), omega_body=(2.0, -1.0, 3.0))
    e0 = plant.kinetic_energy()
    l0 = plant.angular_momentum_world()
    for _ in range(10_000):  # 10 s at 1 kHz, motors off
        plant.step((0.0, 0.0, 0.0, 0.0), armed=False)
    e1 = plant.kinetic_energy()
    l1 = plant.angular_momentum_world()
    assert abs(e1 - e0) / e0 < 1e-6
    assert math.dist(l0, l1) / math.hypot(*l0) < 1e-6
    # The motion is not trivial: the body rates did change (the intermediate axis tumbles).
    assert math.dist(plant.w, (2.0, -1.0, 3.0)) > 0.1
    q = plant.q
    assert sum(x * x for x in q) == pytest.approx(1.0, abs=1e-12)


def test_free_fall_matches_g(naca):
    plant = _vacuum(naca)
    plant.set_state(position=(0, 0, 100.0))
    for _ in range(2000):
        plant.step((0.0, 0.0, 0.0, 0.0), armed=False)
    t = plant.t
    assert t == pytest.approx(2.0, abs=1e-9)
    assert plant.v[2] == pytest.approx(-9.81 * t, abs=1e-9)
    assert plant.p[2] == pytest.approx(100.0 - 0.5 * 9.81 * t * t, abs=1e-9)
    # The accelerometer reads zero specific force in free fall.
    assert max(abs(a) for a in plant.sensors.imu.accel) < 1e-9


def _busy_config(seed):
    wind = WindParams(constant=(2.0, -1.0, 0.0), turbulence=0.8, turbulence_time=0.5,
                      gusts=(Gust(0.3, 0.4, (0.0, 4.0, 0.0)),))
    return PlantConfig(seed=seed, wind=wind, sensors=SensorParams(mocap_dropout=0.1), ground=False)


def _run(af, seed, steps=1500):
    plant = Plant(af, _busy_config(seed))
    plant.set_state(position=(0, 0, 5))
    u = 0.42
    samples = []
    for i in range(steps):
        plant.step((u, u + 0.01 * math.sin(i * 0.01), u, u))
        if plant.sensors.mocap_new:
            samples.append(plant.sensors.mocap)
    return plant.truth(), plant.sensors.imu, plant.sensors.esc, samples


def test_same_seed_same_run_bit_for_bit(naca):
    a = _run(naca, seed=7)
    b = _run(naca, seed=7)
    assert a == b  # dataclass equality compares every float exactly
    c = _run(naca, seed=8)
    assert c[0].position != a[0].position and c[1] != a[1]


def test_hover_trim_holds_in_the_plant(naca):
    """Trimmed hover commands keep the vehicle still: vertical acceleration under 0.5 % of g."""
    pt = Trimmer(naca).best(0.0)
    assert sum(pt.motor_thrust) * math.cos(math.radians(5)) == pytest.approx(naca.weight, rel=0.005)
    plant = Plant(naca, PlantConfig(ground=False, sensors=QUIET))
    plant.set_state(position=(0, 0, 3))
    k = naca.thrust_map.krpm_for_thrust(pt.motor_thrust[0])
    plant.spin_up(k)
    plant.battery.voltage = naca.params.rotor.v_ref  # command computed at the reference voltage
    u = naca.thrust_map.command_for_krpm(k, naca.params.rotor.v_ref)
    plant.step((u, u, u, u))
    assert abs(plant.a[2]) < 0.005 * 9.81
    assert math.hypot(plant.a[0], plant.a[1]) < 1e-9
    assert max(abs(w) for w in plant.w) < 1e-9


def _electrical(rp, shaft: float, omega: float) -> float:
    """One motor's battery power for a shaft power at a speed, by hand: DC motor and ESC losses."""
    kt = 60.0 / (2.0 * math.pi * rp.motor_kv)
    omega_10 = 10.0 / kt
    p_iron = rp.motor_no_load_current * 10.0 * (omega / omega_10) ** 1.5
    amps = (shaft + p_iron) / omega / kt
    return (shaft + p_iron + amps**2 * rp.motor_resistance) / rp.esc_efficiency + rp.esc_fixed_power


def test_hover_power_is_momentum_theory_with_the_figure_of_merit(naca):
    pt = Trimmer(naca).best(0.0)
    rp = naca.params.rotor
    area = math.pi * (rp.prop_diameter / 2) ** 2
    t = pt.motor_thrust[0]
    shaft = t**1.5 / (rp.figure_of_merit * math.sqrt(2 * RHO_AIR * area))
    omega = naca.thrust_map.krpm_for_thrust(t) * 1000 * 2 * math.pi / 60
    p_total = 4 * _electrical(rp, shaft, omega) + naca.params.battery.avionics_power
    assert pt.electrical_power == pytest.approx(p_total, rel=0.005)
    # The loss model's defaults keep the hover efficiency where the constant 0.78 had it.
    assert 4 * shaft / (pt.electrical_power - naca.params.battery.avionics_power) == pytest.approx(0.78, abs=0.01)
    # Reaction torque per thrust at hover is what the allocation matrix assumes.
    assert (shaft / omega) / t == pytest.approx(naca.drag_torque_ratio, rel=1e-6)


def test_motor_and_esc_efficiency_fall_at_light_load(naca):
    """At light load the no-load and ESC losses weigh more (docs/model.md): 1 N static (4 % of the motor's 24 N)
    gives 0.47 against 0.78 at hover; in wing-borne cruise at 12 m/s the props make about 1.3 N each but their
    shaft power is 4x the static one (the inflow), and the efficiency is 0.69. The plant's figure is the hand one."""
    rp = naca.params.rotor
    effs = {}
    for thrust in (1.0, 6.1):
        plant = Plant(naca, PlantConfig(ground=False, gravity=False, aero=False, sensors=QUIET))
        k = naca.thrust_map.krpm_for_thrust(thrust)
        plant.spin_up(k)
        plant.battery.voltage = rp.v_ref
        u = naca.thrust_map.command_for_krpm(k, rp.v_ref)
        plant.step((u, u, u, u))
        omega = plant.rotors.krpm[0] * 1000 * 2 * math.pi / 60
        shaft = sum(plant.rotors.shaft_power)
        elec = plant.power - naca.params.battery.avionics_power
        assert elec == pytest.approx(4 * _electrical(rp, shaft / 4, omega), rel=1e-6)
        effs[thrust] = shaft / elec
    assert effs[1.0] == pytest.approx(0.47, abs=0.02)
    assert effs[6.1] == pytest.approx(0.78, abs=0.01)
    tr = Trimmer(naca)
    cruise = tr.best(12.0)
    assert cruise.lift_share > 0.9
    tr.loads(12.0, 0.0, math.radians(cruise.pitch_deg), math.radians(cruise.roll_deg), cruise.motor_thrust)
    shaft = sum(tr.rotors.shaft_power)
    assert shaft / (cruise.electrical_power - naca.params.battery.avionics_power) == pytest.approx(0.69, abs=0.02)


def test_body_drag_depends_on_the_direction_and_the_density(naca):
    """Air along body z meets the hub's face and the batteries (0.025 m^2), across it the hub's side (0.012)."""
    forces = {}
    for rho in (1.17, 1.225):
        for axis in range(3):
            plant = Plant(naca, PlantConfig(ground=False, gravity=False, sensors=QUIET, air_density=rho))
            plant.wings = None  # the body's drag alone
            v = [0.0, 0.0, 0.0]
            v[axis] = 10.0
            plant.set_state(velocity=v)
            plant.step((0.0, 0.0, 0.0, 0.0), armed=False)
            forces[rho, axis] = plant.a[axis] * plant.mass
    for rho in (1.17, 1.225):
        assert forces[rho, 0] == pytest.approx(-0.5 * rho * 0.012 * 100.0, rel=1e-9)
        assert forces[rho, 1] == pytest.approx(-0.5 * rho * 0.012 * 100.0, rel=1e-9)
        assert forces[rho, 2] == pytest.approx(-0.5 * rho * 0.025 * 100.0, rel=1e-9)
    with pytest.raises(ValueError, match="air_density"):
        PlantConfig(air_density=float("nan"))


def test_the_thrust_map_holds_at_its_density_and_scales_with_it(naca):
    """Static thrust at a speed is the map's at RHO_AIR and rho / RHO_AIR of it elsewhere; hover shaft power at
    a thrust goes as 1 / sqrt(rho) (momentum theory)."""
    k = naca.thrust_map.krpm_for_thrust(6.0)
    thrust, shaft = {}, {}
    for rho in (RHO_AIR, 1.10):
        plant = Plant(naca, PlantConfig(ground=False, gravity=False, aero=False, sensors=QUIET, air_density=rho))
        plant.spin_up(k)
        plant.battery.voltage = naca.params.rotor.v_ref
        u = naca.thrust_map.command_for_krpm(k, naca.params.rotor.v_ref)
        plant.step((u, u, u, u))
        thrust[rho], shaft[rho] = plant.rotors.thrust[0], plant.rotors.shaft_power[0]
    assert thrust[RHO_AIR] == pytest.approx(6.0, rel=1e-6)
    assert thrust[1.10] == pytest.approx(6.0 * 1.10 / RHO_AIR, rel=1e-6)
    # Same speed, less thrust: P ~ T^1.5 / sqrt(rho) ~ rho^1.5 / rho^0.5 = rho.
    assert shaft[1.10] / shaft[RHO_AIR] == pytest.approx(1.10 / RHO_AIR, rel=1e-6)


def test_motor_speed_is_a_first_order_lag(naca):
    plant = Plant(naca, PlantConfig(ground=True, sensors=QUIET))
    tau = naca.params.rotor.time_constant
    steps = int(round(tau / plant.dt))
    for _ in range(steps):
        plant.step((0.3, 0.3, 0.3, 0.3))
    k_ss = naca.thrust_map.krpm_steady(0.3, plant.battery.voltage)
    # After one time constant 63.2 % of the way (voltage sags a little while spinning up).
    assert plant.rotors.krpm[0] / k_ss == pytest.approx(1 - math.exp(-1), abs=0.01)


def test_battery_sags_under_load_and_drains(naca):
    plant = Plant(naca, PlantConfig(ground=True, sensors=QUIET))
    v_rest = plant.battery.voltage
    for _ in range(500):
        plant.step((0.9, 0.9, 0.9, 0.9))
    b = plant.battery
    assert b.current > 50.0
    assert b.voltage == pytest.approx(b.ocv() - b.current * naca.params.battery.internal_resistance, rel=1e-4)
    assert b.voltage < v_rest - 1.0
    assert b.soc < 1.0
    assert plant.energy > 0.0
    # Charge used matches the integral of current: capacity * (1 - soc).
    assert (1.0 - b.soc) * b.capacity_c == pytest.approx(b.used_coulombs, rel=1e-9)


def test_esc_telemetry_is_delayed_and_mocap_runs_at_200_hz(naca):
    plant = Plant(naca, PlantConfig(ground=True, sensors=QUIET))
    arrivals = []
    for _ in range(1000):
        plant.step((0.5, 0.5, 0.5, 0.5))
        if plant.sensors.mocap_new:
            arrivals.append((plant.t, plant.sensors.mocap.t))
    assert len(arrivals) == pytest.approx(200, abs=1)
    assert all(abs((t - ts) - 0.004) < 1.5e-3 for t, ts in arrivals)
    esc = plant.sensors.esc
    assert plant.t - esc.t == pytest.approx(0.004, abs=0.0025)


def test_mocap_loss_fault_stops_samples(naca):
    plant = Plant(naca, PlantConfig(ground=True, sensors=QUIET))
    plant.sensors.mocap_lost = True
    n = 0
    for _ in range(200):
        plant.step((0.0, 0.0, 0.0, 0.0))
        n += plant.sensors.mocap_new
    assert n == 0


def test_motor_thrust_loss_fault_rolls_the_vehicle(naca):
    plant = Plant(naca, PlantConfig(ground=False, aero=False, sensors=QUIET))
    plant.set_state(position=(0, 0, 10))
    k = naca.thrust_map.krpm_for_thrust(naca.hover_thrust)
    plant.spin_up(k)
    plant.rotors.thrust_loss[1] = 0.5  # front-right motor loses half its thrust
    u = naca.thrust_map.command_for_krpm(k, plant.battery.voltage)
    for _ in range(50):
        plant.step((u, u, u, u))
    assert plant.rotors.thrust[1] == pytest.approx(0.5 * plant.rotors.thrust[0], rel=0.01)
    # Front-right is low: the right side drops (positive x rate in FLU) and the nose drops (positive y rate).
    assert plant.w[0] > 0.05 and plant.w[1] > 0.05


def test_gust_pushes_a_hovering_vehicle_downwind(naca):
    gust = Gust(start=0.1, duration=1.0, peak=(0.0, 6.0, 0.0))
    plant = Plant(naca, PlantConfig(ground=False, wind=WindParams(gusts=(gust,)), sensors=QUIET))
    plant.set_state(position=(0, 0, 5))
    plant.spin_up(naca.thrust_map.krpm_for_thrust(naca.hover_thrust))
    u = naca.thrust_map.command_for_thrust(naca.hover_thrust, plant.battery.voltage)
    peak = 0.0
    for _ in range(700):
        plant.step((u, u, u, u))
        peak = max(peak, plant.wind_now[1])
    assert peak == pytest.approx(6.0, abs=0.01)
    assert plant.v[1] > 0.2  # pushed along +y by drag on the broadside wings


def test_vehicle_stands_on_the_ground_until_thrust_exceeds_weight(naca):
    plant = Plant(naca, PlantConfig(sensors=QUIET))
    for _ in range(300):
        plant.step((0.2, 0.2, 0.2, 0.2))
    assert plant.on_ground and plant.p[2] == pytest.approx(plant.rest_height)
    assert plant.sensors.imu.accel[2] == pytest.approx(9.81, abs=1e-9)
    for _ in range(500):
        plant.step((0.8, 0.8, 0.8, 0.8))
    assert not plant.on_ground and plant.p[2] > plant.rest_height + 0.2


@pytest.mark.parametrize("bad", [(float("nan"), 0, 0, 0), (0, 0, 1.2, 0), (0, -0.1, 0, 0), (0, 0, 0, float("inf"))])
def test_non_finite_or_out_of_range_commands_are_refused(naca, bad):
    plant = Plant(naca)
    with pytest.raises(ValueError, match=r"motor commands must be finite and in \[0, 1\]"):
        plant.step(bad)
    assert plant.t == 0.0  # nothing half-applied


def test_bad_plant_settings_are_refused(naca):
    with pytest.raises(ValueError, match=r"dt must be in \[1e-5, 0.02\]"):
        PlantConfig(dt=0.5)
    with pytest.raises(ValueError, match=r"wind.turbulence must be in \[0, 10\]"):
        WindParams(turbulence=-1.0)
    with pytest.raises(ValueError, match="sensors.accel_noise must be finite"):
        SensorParams(accel_noise=float("nan"))
    with pytest.raises(ValueError, match="gust.shape"):
        Gust(0.0, 1.0, (1.0, 0.0, 0.0), shape="square")
    with pytest.raises(ValueError, match="gust.duration"):
        Gust(0.0, 0.0, (1.0, 0.0, 0.0))
