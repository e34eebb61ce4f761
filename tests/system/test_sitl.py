"""Software in the loop: `xwing sim` and `xwing flight` as real processes, MAVLink over real UDP, Zenoh
sessions on loopback (multicast scouting off, explicit endpoints), driven by a test ground station."""

from __future__ import annotations

import json
import math
import os
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import pytest
from busy import busy_loop
from gcs_rig import socket_inodes

from flight.bus import Bus
from flight.busauth import BusAuth, ensure_key, load_key
from flight.traj import builtins

pytestmark = pytest.mark.sitl


def _free_port(kind=socket.SOCK_STREAM) -> int:
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


BEAT = """
import sys, time
from flight import schemas as S
from flight.bus import Bus
from flight.busauth import BusAuth, load_key
bus = Bus(connect=[sys.argv[2]], auth=BusAuth(load_key(sys.argv[1]), "gcs"))
seq = 0
while True:
    seq += 1
    bus.publish("xwing/x1/heartbeat/gcs", S.encode(S.Heartbeat(vehicle="x1", seq=seq, t=time.monotonic(),
                                                             wall=time.time(), operator="test")))
    time.sleep(0.1)
"""
"""The test ground station's heartbeat at 10 Hz, sealed with the bus key: ``python -c BEAT KEY_FILE ENDPOINT``."""


class Rig:
    """One simulated vehicle: sim + flight processes, and a ground-station session that records everything."""

    def __init__(self, sim_args=(), flight_args=()):
        self.p_sim, self.p_fl = _free_port(), _free_port()
        fc = f"udp:127.0.0.1:{_free_port(socket.SOCK_DGRAM)}"
        self.fc_port = int(fc.rsplit(":", 1)[1])
        py = [sys.executable, "-m", "xwing"]
        # This rig is the vehicle's gcs: it holds the bus key it hands the processes.
        self.key_dir = tempfile.TemporaryDirectory(prefix="xwing-sitl-")
        key_file = Path(self.key_dir.name) / "bus.key"
        ensure_key(key_file)
        key = ["--bus-key-file", str(key_file)]
        self.sim_argv = [*py, "sim", "--fc", fc, "--zenoh-listen", f"tcp/127.0.0.1:{self.p_sim}", *key, *sim_args]
        self.sim = subprocess.Popen(self.sim_argv, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        self.fl_argv = [*py, "flight", "--fc", fc, "--zenoh-listen", f"tcp/127.0.0.1:{self.p_fl}",
                        "--zenoh-connect", f"tcp/127.0.0.1:{self.p_sim}", *key, *flight_args]
        self.fl = subprocess.Popen(self.fl_argv, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        self.bus = Bus(connect=[f"tcp/127.0.0.1:{self.p_sim}", f"tcp/127.0.0.1:{self.p_fl}"],
                       auth=BusAuth(load_key(key_file), "gcs"))
        self.log = {k: [] for k in ("status", "state", "telemetry", "events", "truth")}
        for k in self.log:
            self.bus.subscribe(f"xwing/x1/{k}",
                               lambda _k, p, k=k: self.log[k].append((time.monotonic(), json.loads(p))))
        # The gcs heartbeat comes from a process of its own, as a gcs's would: a thread of this one competes for
        # the GIL with the callbacks that record 300 messages a second, and on a starved host (--slow-host) it
        # was once late by more than the vehicle's 0.5 s timeout.
        self._hb = subprocess.Popen([sys.executable, "-c", BEAT, str(key_file), f"tcp/127.0.0.1:{self.p_fl}"])
        self._beating = True

    @property
    def heartbeat(self) -> bool:
        return self._beating

    @heartbeat.setter
    def heartbeat(self, on: bool) -> None:
        """Off: the heartbeat process is stopped (SIGSTOP) at once; on: it goes on."""
        self._hb.send_signal(signal.SIGCONT if on else signal.SIGSTOP)
        self._beating = on

    def cmd(self, verb, payload=None, **args):
        body = payload if payload is not None else json.dumps({"verb": verb, "args": args}).encode()
        r = self.bus.query(f"xwing/x1/cmd/{verb}", body, timeout=5.0)
        assert r, f"no reply to {verb}"
        return json.loads(r[0])

    def sim_control(self, **kw):
        # The flight process may report before the sim is up: its queryable answers once its truth flows.
        assert self.wait(lambda: self.log["truth"], 20.0), "the sim published no truth in 20 s"
        r = self.bus.query("xwing/x1/sim/control", json.dumps(kw).encode(), timeout=5.0)
        assert r, f"no reply to sim/control {kw}"
        return json.loads(r[0])

    def restart_flight(self):
        """kill -9 the flight process and start a new one on the same ports (a companion computer's crash and
        reboot): it comes up disarmed, with a new FC socket."""
        self.fl.kill()
        self.fl.communicate(timeout=10)
        self.fl = subprocess.Popen(self.fl_argv, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)

    def restart_sim(self):
        """kill -9 the sim and start a new one on the same ports: a fresh plant, on the ground, FC disarmed."""
        self.sim.kill()
        self.sim.communicate(timeout=10)
        self.sim = subprocess.Popen(self.sim_argv, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)

    def last(self, kind):
        return self.log[kind][-1][1] if self.log[kind] else None

    def wait(self, pred, timeout, step=0.02):
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            if pred():
                return time.monotonic()
            time.sleep(step)
        return None

    def mode(self):
        s = self.last("status")
        return s["mode"] if s else None

    def ready(self):
        return self.wait(lambda: (s := self.last("status")) is not None and s["mode"] == "disarmed"
                         and not s["arming_failures"], 20.0)

    def airborne(self):
        assert self.ready(), f"not ready: {self.last('status')}"
        assert self.cmd("arm")["accepted"]
        assert self.cmd("takeoff")["accepted"]
        assert self.wait(lambda: self.mode() == "hold", 15.0), f"no hold: {self.last('status')}"

    def close(self):
        self._hb.send_signal(signal.SIGCONT)
        self._hb.terminate()
        self._hb.wait(5)
        for p in (self.fl, self.sim):
            if p.poll() is None:
                p.terminate()
        for p in (self.fl, self.sim):
            try:
                p.communicate(timeout=5)
            except subprocess.TimeoutExpired:
                p.kill()
        self.bus.close()
        self.key_dir.cleanup()


@pytest.fixture
def rig():
    r = Rig()
    yield r
    r.close()


def test_takeoff_hover_circle_land_disarm(rig, record_property):
    rig.airborne()
    time.sleep(10.0)  # hover 10 s
    hover = [m["position_error"] for t, m in rig.log["state"][-500:] if m["mode"] == "hold"]
    assert len(hover) > 100 and max(hover) < 0.05
    p = rig.last("state")["position"]
    circle = builtins.circle(accel_g=1.0, radius=1.5, laps=2, altitude=p[2], center=(p[0] - 1.5, p[1]))
    r = rig.cmd("load", trajectory=circle.to_dict())
    assert r["accepted"], r
    t_start = time.monotonic()
    r = rig.cmd("start")
    assert r["accepted"], (r, [e["text"] for _, e in rig.log["events"]])
    assert rig.wait(lambda: rig.mode() == "tracking", 2.0)
    assert rig.wait(lambda: rig.mode() == "hold", circle.duration + 10.0), [e["text"] for _, e in rig.log["events"]]
    flown = time.monotonic() - t_start  # before the lockstep reference run below, which takes its own time
    m = circle.metadata
    t_ramp = 2.0 * m["ramp_laps"] * m["perimeter"] / m["speed"]
    errs = [s["position_error"] for t, s in rig.log["state"] if s["mode"] == "tracking"
            and s["traj_time"] is not None and t_ramp <= s["traj_time"] <= circle.duration - t_ramp]
    rms = math.sqrt(sum(e * e for e in errs) / len(errs))
    from sim.lab.experiment import ExperimentSpec, run

    lock = run(ExperimentSpec(name="circle", accel_g=1.0, radius=1.5, laps=2)).rms_position_error
    tel = rig.last("telemetry")
    diag = {"rms": rms, "lockstep": lock, "events": [e["text"] for _, e in rig.log["events"]],
            "imu_missed": tel["imu_missed"], "p99_ms": tel["loop_p99_ms"],
            "err_profile": [round(s["position_error"], 3) for _, s in rig.log["state"]
                            if s["mode"] == "tracking"][::50]}
    record_property("hover_max_error_m", max(hover))
    record_property("circle_rms_m", rms)
    record_property("lockstep_rms_m", lock)
    assert rms <= 2.0 * lock + 0.005, diag  # estimate-based error against the lockstep's truth-based
    assert flown < circle.duration + 10.0
    assert rig.cmd("land")["accepted"]
    assert rig.wait(lambda: rig.mode() == "disarmed", 20.0)
    # The disarm reaches the FC within a few ms; truth comes every 10 ms.
    assert rig.wait(lambda: rig.last("truth")["motor_command"] == [0.0, 0.0, 0.0, 0.0], 1.0)
    assert rig.wait(lambda: rig.last("truth")["on_ground"], 1.0)


def test_arming_refused_with_every_reason_when_mocap_missing_and_battery_low():
    r = Rig(sim_args=("--battery-soc", "0.04"))
    try:
        # The test gcs's heartbeat is heard first (its process starts beside the vehicle's, slowly on a starved
        # host): only the two reasons of the test remain.
        assert r.wait(lambda: (s := r.last("status")) is not None and s["gcs_age"] is not None
                      and s["gcs_age"] < 0.3, 30.0), r.last("status")
        assert r.sim_control(mocap_lost=True)["accepted"]
        time.sleep(1.0)
        reply = r.cmd("arm")
        assert not reply["accepted"]
        names = sorted(f.split(":")[0] for f in reply["failing"])
        assert names == ["battery", "estimate"], reply["failing"]
    finally:
        r.close()


def test_gcs_heartbeat_loss_holds_within_half_a_second(rig, record_property):
    rig.airborne()
    rig.heartbeat = False
    assert rig.wait(lambda: rig.mode() == "failsafe-hold", 3.0, step=0.005)
    # The status message of the switch carries how long the gcs had been silent on the vehicle's clock.
    first = next(m for _, m in rig.log["status"] if m["mode"] == "failsafe-hold")
    record_property("hold_at_gcs_age_s", first["gcs_age"])
    assert first["gcs_age"] <= 0.5 + 0.01
    # Still silent: land 5 s after the hold.
    assert rig.wait(lambda: rig.mode() == "failsafe-land", 7.0)
    land = next(m for _, m in rig.log["status"] if m["mode"] == "failsafe-land")
    record_property("land_at_gcs_age_s", land["gcs_age"])
    assert 5.5 <= land["gcs_age"] <= 5.5 + 0.03


def test_mocap_loss_lands(rig, record_property):
    rig.airborne()
    assert rig.sim_control(mocap_lost=True)["accepted"]
    assert rig.wait(lambda: rig.mode() == "failsafe-land", 3.0, step=0.005)
    first = next(m for _, m in rig.log["status"] if m["mode"] == "failsafe-land")
    record_property("land_at_mocap_age_s", first["mocap_age"])
    assert 0.25 <= first["mocap_age"] <= 0.25 + 0.03  # the 250 ms threshold + loop jitter, vehicle clock
    assert rig.wait(lambda: rig.mode() == "disarmed", 20.0)  # blind descent to the floor
    assert rig.wait(lambda: rig.last("truth")["on_ground"], 1.0)


def _sim_time_of_zero_motors(rig, after_index):
    """Plant time of the first truth message after ``after_index`` with the FC's motor output at zero."""
    for _, m in rig.log["truth"][after_index:]:
        if m["motor_command"] == [0.0, 0.0, 0.0, 0.0]:
            return m["t"]
    return None


def test_kill_stops_the_motors_within_20_ms(rig, record_property):
    rig.airborne()
    i0 = len(rig.log["truth"])
    t_before = rig.log["truth"][-1][1]["t"]  # plant time just before the command
    w0 = time.monotonic()
    assert rig.cmd("kill")["accepted"]
    reply_s = time.monotonic() - w0  # the command's round trip, for the message below
    assert rig.wait(lambda: _sim_time_of_zero_motors(rig, i0) is not None, 2.0)
    # Measured on the plant's clock: from the last truth before the command to the first at zero. Truth
    # comes every 10 ms, so the bound includes one period.
    record_property("kill_to_zero_s", _sim_time_of_zero_motors(rig, i0) - t_before)
    assert _sim_time_of_zero_motors(rig, i0) - t_before <= 0.020 + 0.010, {
        "reply_s": reply_s, "truth_after": [(m["t"], m["motor_command"]) for _, m in rig.log["truth"][i0:i0 + 30]]}
    assert rig.mode() == "killed"


def _tilt_deg(q) -> float:
    w, x, y, z = q
    return math.degrees(math.acos(max(-1.0, min(1.0, 1.0 - 2.0 * (x * x + y * y)))))


def _fc_landing(rig, i0: int, timeout: float = 15.0) -> dict:
    """After truth sample ``i0``: wait until the FC has landed and stopped its motors; how it came down."""
    assert rig.wait(lambda: any(m["on_ground"] and m["motor_command"] == [0.0, 0.0, 0.0, 0.0]
                                for _, m in rig.log["truth"][i0:]), timeout), rig.log["truth"][-1][1]
    after = [m for _, m in rig.log["truth"][i0:]]
    end = next(k for k, m in enumerate(after) if m["on_ground"] and m["motor_command"] == [0.0, 0.0, 0.0, 0.0])
    down = after[:end + 1]
    return {"min_vz": min(m["velocity"][2] for m in down), "max_tilt_deg": max(_tilt_deg(m["q_wxyz"]) for m in down),
            "drift_m": math.dist(down[0]["position"][:2], down[-1]["position"][:2]),
            "seconds": down[-1]["t"] - down[0]["t"]}


NO_FALL_VZ = -0.8
"""No fall: the FC's descent is 0.5 m/s; a fall from 1.2 m hits at 4.9 m/s [m/s]."""


def test_kill_9_of_the_flight_process_hands_the_vehicle_to_the_fc_failsafe(rig, record_property):
    """The flight process dies hovering: the FC's own failsafe takes over at its 100 ms timeout (its commands,
    not the last held ones, from then), levels, descends and disarms on the ground: no fall."""
    rig.airborne()
    i0 = len(rig.log["truth"])
    os.kill(rig.fl.pid, signal.SIGKILL)
    landing = _fc_landing(rig, i0)
    truth = [m for _, m in rig.log["truth"][i0:]]
    # The flight process's commands change every tick; after the kill the FC holds the last one until its
    # timeout (a run of equal truth samples), then its failsafe's own commands follow.
    k_held = next(k for k in range(1, len(truth) - 6)
                  if all(truth[k + d]["motor_command"] == truth[k]["motor_command"] for d in range(1, 6)))
    k_fc = next(k for k in range(k_held + 1, len(truth)) if truth[k]["motor_command"] != truth[k_held]["motor_command"])
    takeover = truth[k_fc]["t"] - truth[k_held]["t"]
    print(f"FC failsafe after the flight process's kill: took over {takeover * 1e3:.0f} ms after the last "
          f"command, landed in {landing['seconds']:.1f} s, slowest {landing['min_vz']:.2f} m/s, tilt max "
          f"{landing['max_tilt_deg']:.1f} deg, drift {landing['drift_m']:.2f} m")
    record_property("fc_takeover_s", takeover)
    record_property("fc_landing_min_vz", landing["min_vz"])
    # On the plant's clock: the 100 ms timeout plus one truth period on either side.
    assert 0.100 - 0.012 <= takeover <= 0.100 + 0.010 + 0.005, [(m["t"], m["motor_command"]) for m in truth[:20]]
    assert landing["min_vz"] >= NO_FALL_VZ and landing["max_tilt_deg"] <= 20.0, landing


def _fc_answers(port: int, timeout: float = 30.0) -> float:
    """The monotonic time the FC on ``port`` first answers a REQUEST_MESSAGE for its heartbeat (polled every
    20 ms from a socket of the test's own)."""
    from flight.mavlink_bridge import AckMsg, HeartbeatMsg, MavCodec
    from flight.mavlink_wire import DEFS, mavlink

    codec = MavCodec(255, 190)
    probe = codec.command(mavlink.MAV_CMD_REQUEST_MESSAGE, DEFS["HEARTBEAT"].id)
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        s.settimeout(0.02)
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            s.sendto(probe, ("127.0.0.1", port))
            try:
                data = s.recv(65535)
            except (TimeoutError, ConnectionRefusedError):
                continue
            if any(isinstance(m, (AckMsg, HeartbeatMsg)) for m in codec.feed(data)):
                return time.monotonic()
    raise AssertionError(f"the FC on port {port} did not answer within {timeout} s")


def _link_back(rig, t_start: float, timeout: float = 30.0) -> tuple[float, float]:
    """After a restart at ``t_start`` (monotonic): (seconds until the new flight process's first status, seconds
    from it to the first status with the FC link and the IMU fresh: the link back)."""
    def first(pred):
        return next((w for w, st in rig.log["status"] if w > t_start and pred(st)), None)

    assert rig.wait(lambda: first(lambda st: True) is not None, timeout), "no status from the new process"
    up = first(lambda st: True)
    fresh = lambda st: (st["fc_link_age"] is not None and st["fc_link_age"] < 1.5 and  # noqa: E731
                        st["imu_age"] is not None and st["imu_age"] < 0.1)
    assert rig.wait(lambda: first(fresh) is not None, timeout), rig.last("status")
    return up - t_start, first(fresh) - up


def test_restarting_either_end_of_the_fc_link_five_times_mid_hover(rig, record_property):
    """Five times: hovering, the flight process is killed and started again; the FC's failsafe lands the
    vehicle without a fall, the new process hears the FC at once, and the next flight takes off. Then five
    times: hovering, the sim (the FC) is killed and started again; the flight process hears the new FC at once,
    lands or disarms (the new plant sits on the ground) and flies again."""
    rows = []
    for n in range(5):
        rig.airborne()
        time.sleep(1.0)
        i0 = len(rig.log["truth"])
        t0 = time.monotonic()
        rig.restart_flight()
        landing = _fc_landing(rig, i0)
        up_s, back_s = _link_back(rig, t0)
        rows.append(("flight", n + 1, up_s, back_s, landing["min_vz"], landing["max_tilt_deg"]))
        assert landing["min_vz"] >= NO_FALL_VZ and landing["max_tilt_deg"] <= 20.0, (n, landing)
        assert back_s <= 1.0, (n, back_s)
        assert rig.ready(), rig.last("status")  # both disarmed, checks pass: the next flight can go
    for n in range(5):
        rig.airborne()
        t0 = time.monotonic()
        rig.restart_sim()
        fc_up = _fc_answers(rig.fc_port)  # the new FC is up: it answers a REQUEST_MESSAGE

        def aged(w, st, t0=t0):
            return w > t0 and st["fc_link_age"] is not None and st["fc_link_age"] > 0.5

        assert rig.wait(lambda: any(aged(w, st) for w, st in rig.log["status"]), 10.0)  # the old FC went quiet
        lost = next(w for w, st in rig.log["status"] if aged(w, st))

        def fresh(w, st, lost=lost):
            return w > lost and st["fc_link_age"] < 0.5 and st["imu_age"] is not None and st["imu_age"] < 0.1

        assert rig.wait(lambda: any(fresh(w, st) for w, st in rig.log["status"]), 30.0), rig.last("status")
        back = next(w for w, st in rig.log["status"] if fresh(w, st))
        rows.append(("sim", n + 1, fc_up - t0, back - fc_up, None, None))
        assert back - fc_up <= 1.0, (n, back - fc_up)
        assert rig.wait(lambda: rig.mode() in ("disarmed", "killed"), 15.0), rig.last("status")
        if rig.mode() == "killed" or rig.last("status")["latched"]:
            assert rig.cmd("reset")["accepted"], rig.last("status")
    for end, n, up_s, back_s, vz, tilt in rows:
        extra = f", slowest {vz:.2f} m/s, tilt {tilt:.1f} deg" if vz is not None else ""
        print(f"restart {n} of the {end}: up in {up_s:.2f} s, FC link back {back_s:.2f} s after{extra}")
    record_property("fc_link_back_max_s", max(r[3] for r in rows))


def test_malformed_commands_are_rejected_with_a_reason(rig):
    rig.wait(lambda: rig.last("status") is not None, 20.0)
    for payload, needle in ((b"{not json", "not valid JSON"), (b'{"verb": "arm", "args": {"x": NaN}}', "finite"),
                            (b'{"verb": "fly"}', "field 'verb'"), (b'{"verb": "takeoff"}', "sent to cmd/arm")):
        r = rig.cmd("arm", payload=payload)
        assert not r["accepted"] and needle in r["reason"], r
    r = rig.cmd("load", trajectory={"format": "nope"})
    assert not r["accepted"] and "field" in r["reason"]


def test_fc_link_loss_is_reported_and_lands(rig, record_property):
    rig.airborne()
    i0 = len(rig.log["truth"])
    assert rig.sim_control(link_lost=True)["accepted"]
    assert rig.wait(lambda: any("FC link lost" in e["text"] for _, e in rig.log["events"]), 3.0)
    assert rig.wait(lambda: rig.mode() == "failsafe-land", 1.0)
    first = next(m for _, m in rig.log["status"] if m["mode"] == "failsafe-land")
    # Never later than the IMU threshold (plus the 20 ms idle tick); often earlier: without motor commands
    # the vehicle drops and the mocap-estimate divergence (0.5 m) may fire first.
    record_property("land_at_imu_age_s", first["imu_age"])
    assert first["imu_age"] <= 0.5 + 0.03
    # Without commands the FC's own failsafe flies it down (level, descending) and disarms on the ground.
    landing = _fc_landing(rig, i0)
    print(f"the FC's failsafe after the link's loss: {landing}")
    assert landing["min_vz"] >= NO_FALL_VZ and landing["max_tilt_deg"] <= 20.0, landing


def test_sixty_seconds_of_real_time_flight_no_missed_imu_and_a_loop_that_keeps_up(rig, record_property):
    """The tick times are the host's (bench/ measures them as ratios): what must hold on any machine is that
    no IMU sample is lost, the median tick fits the 2 ms period (else the backlog grows without bound), and
    the vehicle holds within 5 cm with no failsafe."""
    rig.airborne()
    i0 = len(rig.log["state"])
    tel0, plant0, wall0 = rig.last("telemetry"), rig.last("truth")["t"], time.monotonic()
    time.sleep(60.0)
    tel, st = rig.last("telemetry"), rig.last("status")
    # On a starved host the sim slows its plant rather than fly stale commands (docs/sitl.md): IMU samples
    # are counted against the plant's clock, and the real-time factor is recorded.
    plant_s, wall_s = rig.last("truth")["t"] - plant0, time.monotonic() - wall0
    for k in ("imu_received", "imu_missed", "loop_p50_ms", "loop_p99_ms"):
        record_property(k, tel[k])
    record_property("tick_overruns", st["tick_overruns"])
    record_property("realtime_factor", plant_s / wall_s)
    print(f"60 s: plant {plant_s:.1f} s (real-time factor {plant_s / wall_s:.3f}), "
          f"IMU {tel['imu_received'] - tel0['imu_received']} received, {tel['imu_missed']} missed, "
          f"tick p50 {tel['loop_p50_ms']:.2f} ms p99 {tel['loop_p99_ms']:.2f} ms")
    assert tel["imu_received"] - tel0["imu_received"] > 0.95 * 500 * plant_s
    assert tel["imu_missed"] == 0
    assert tel["loop_p50_ms"] < 2.0, tel
    hold = [m["position_error"] for _, m in rig.log["state"][i0:]]
    assert rig.mode() == "hold" and max(hold) < 0.05, (rig.mode(), max(hold))
    assert not [e for _, e in rig.log["events"] if e["topic"] == "failsafe"]


def _first_status_time(rig, mode):
    """The vehicle-clock time (status t) of the first status in ``mode``."""
    for _, m in rig.log["status"]:
        if m["mode"] == mode:
            return m["t"]
    return None


@pytest.mark.parametrize(("drain", "latch", "below"), [(60.0, "battery_low", 3.5), (180.0, "battery_critical", 3.3)])
def test_battery_low_and_critical_in_flight_land(drain, latch, below, record_property):
    r = Rig(sim_args=("--battery-soc", "0.22"))
    try:
        r.airborne()
        assert r.sim_control(battery_drain=drain)["accepted"]  # a failing pack: the voltage sags
        assert r.wait(lambda: r.mode() == "failsafe-land", 10.0), r.last("status")
        assert latch in r.last("status")["latched"], r.last("status")
        word = latch.split("_")[1]

        def texts():
            return [e["text"] for _, e in list(r.log["events"]) if f"battery {word} (" in e["text"]]

        # the event and the status leave in the same tick on different keys: either may arrive first
        assert r.wait(lambda: texts(), 2.0), [e for _, e in r.log["events"]]
        text = texts()[0]
        cell = float(text.split(f"battery {word} (")[1].split(" V/cell")[0])
        record_property("cell_v", cell)
        assert cell < below  # triggered below its threshold (after the 1 s filter)
    finally:
        r.close()


def test_geofence_breach_holds_then_lands_after_2_s(record_property):
    r = Rig(flight_args=("--geofence", "-1,-1,0,1,1,3"))
    try:
        r.airborne()
        p = r.last("state")["position"]
        line = builtins.line(start=p, end=(p[0] + 2.0, p[1], p[2]), v_max=1.0, a_max=1.0)
        assert r.cmd("load", trajectory=line.to_dict())["accepted"]
        assert r.cmd("start")["accepted"]
        assert r.wait(lambda: r.mode() == "failsafe-hold", 10.0), r.last("status")
        assert r.wait(lambda: r.mode() == "failsafe-land", 5.0)
        dt = _first_status_time(r, "failsafe-land") - _first_status_time(r, "failsafe-hold")
        record_property("hold_to_land_s", dt)
        assert dt == pytest.approx(2.0, abs=0.05)
    finally:
        r.close()


def test_non_finite_controller_output_lands(rig):
    rig.airborne()
    p = rig.last("state")["position"]
    bad = builtins.hover(p, 1.0).to_dict()
    for j in range(1, 8):  # finite in the file, their sum overflows to infinity within the first second
        bad["position"]["coefficients"][0][j] = [1.7e308, 0.0, 0.0]
    assert rig.cmd("load", trajectory=bad)["accepted"]
    assert rig.cmd("start")["accepted"]
    assert rig.wait(lambda: rig.mode() == "failsafe-land", 3.0), (rig.mode(), [e["text"] for _, e in rig.log["events"]])
    assert "nonfinite" in rig.last("status")["latched"]
    assert rig.wait(lambda: rig.mode() == "disarmed", 20.0)
    assert rig.wait(lambda: rig.last("truth")["on_ground"], 1.0)


def test_estimate_divergence_lands(rig):
    rig.airborne()
    assert rig.sim_control(mocap_offset=(0.0, 0.8, 0.0))["accepted"]  # the mocap jumps 0.8 m sideways
    assert rig.wait(lambda: rig.mode() == "failsafe-land", 3.0), rig.last("status")
    assert rig.wait(lambda: any("diverging" in e["text"] for _, e in list(rig.log["events"])), 2.0)


def test_parameters_validated_applied_on_the_ground_refused_in_flight(rig):
    assert rig.ready()
    r = rig.cmd("params", controller={"kp_xy": 20.0}, supervisor={"gcs_land_after": 3.0})
    assert r["accepted"] and "controller.kp_xy" in r["reason"], r
    r = rig.cmd("params", controller={"kp_xy": 1e4})
    assert not r["accepted"] and "kp_xy" in r["reason"] and "400" in r["reason"], r
    r = rig.cmd("params", bogus={})
    assert not r["accepted"] and "bogus" in r["reason"]
    rig.airborne()
    r = rig.cmd("params", controller={"kp_xy": 22.0})
    assert not r["accepted"] and "only on the ground" in r["reason"]


def test_signing_on_both_ends_flies_and_drops_forged_commands(tmp_path):
    from flight.mavlink_bridge import MavCodec

    key = os.urandom(32)
    kf = tmp_path / "mav.key"
    kf.write_text(key.hex())
    r = Rig(sim_args=("--signing-key-file", str(kf)), flight_args=("--signing-key-file", str(kf)))
    try:
        assert r.ready(), r.last("status")  # signed IMU, ESC and heartbeats get through
        # A stranger on the link, unsigned, tries to arm the FC and spin the motors.
        forger = MavCodec(1, 191)
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        for i in range(50):
            s.sendto(forger.arm(True) + forger.motors(i * 0.002, (0.6, 0.6, 0.6, 0.6)), ("127.0.0.1", r.fc_port))
            time.sleep(0.002)
        s.close()
        time.sleep(0.1)
        assert all(m["motor_command"] == [0.0, 0.0, 0.0, 0.0] for _, m in r.log["truth"][-20:])
        # The genuine, signed path still works.
        assert r.cmd("arm")["accepted"] and r.cmd("takeoff")["accepted"]
        assert r.wait(lambda: r.mode() == "hold", 15.0)
    finally:
        r.close()


def test_the_fc_armed_by_a_foreign_tool_is_disarmed_within_half_a_second(record_property):
    """No signing (a bench setup): a MAVLink tool on the FC's link arms it while the flight process is disarmed.
    The FC keeps streaming to the flight process too (every recent peer), which sees the armed flag and disarms
    it; the tool sees the FC's own heartbeats go armed, then disarmed."""
    from flight.mavlink_bridge import HeartbeatMsg, MavCodec

    r = Rig()
    tool = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        assert r.ready(), r.last("status")
        codec = MavCodec(1, 190)  # a ground tool's ids
        tool.settimeout(0.05)
        tool.sendto(codec.heartbeat(False, onboard=False), ("127.0.0.1", r.fc_port))
        t_arm = time.monotonic()
        tool.sendto(codec.arm(True), ("127.0.0.1", r.fc_port))
        armed_at = disarmed_at = None
        while time.monotonic() - t_arm < 3.0 and disarmed_at is None:
            try:
                data = tool.recv(4096)
            except TimeoutError:
                continue
            for m in codec.feed(data):
                if isinstance(m, HeartbeatMsg) and m.system_id == 1 and m.component_id == 1:
                    if m.armed and armed_at is None:
                        armed_at = time.monotonic() - t_arm
                    elif not m.armed and armed_at is not None:
                        disarmed_at = time.monotonic() - t_arm
        r.wait(lambda: any("FC reports armed" in e["text"] for _, e in r.log["events"]), 2.0)
        events = [e["text"] for _, e in r.log["events"]]
        print(f"FC armed by a foreign tool: armed heartbeat at {armed_at}, disarmed at {disarmed_at} s; {events[-2:]}")
        record_property("foreign_arm_disarmed_s", disarmed_at)
        assert armed_at is not None and disarmed_at is not None and disarmed_at <= 0.5, (armed_at, disarmed_at)
        assert any("FC reports armed" in t for t in events), events
        assert r.mode() == "disarmed"
        # The flight process kept its FC link all along (the tool did not take the stream).
        assert r.wait(lambda: (s := r.last("status")) and s["fc_link_age"] is not None and s["fc_link_age"] < 1.5,
                      3.0), r.last("status")
    finally:
        tool.close()
        r.close()


def _udp_port_of(pid: int) -> int:
    """The local port of the one UDP socket process ``pid`` holds (from /proc)."""
    inodes = socket_inodes(pid)
    with open("/proc/net/udp") as fh:
        for line in fh.readlines()[1:]:
            f = line.split()
            if f[9] in inodes:
                return int(f[1].split(":")[1], 16)
    raise AssertionError(f"no UDP socket in process {pid}")


def test_unsigned_mavlink_to_either_end_is_not_acted_on(tmp_path):
    """Signing on both ends: 200 forged IMU samples and heartbeats to the flight process's own port and 200
    forged arm and motor commands to the FC's port: the vehicle stays disarmed with its motors still, and the
    flight process's IMU count goes on at the FC's rate only."""
    from flight.mavlink_bridge import MavCodec

    kf = tmp_path / "mav.key"
    kf.write_text(os.urandom(32).hex())
    r = Rig(sim_args=("--signing-key-file", str(kf)), flight_args=("--signing-key-file", str(kf)))
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        assert r.ready(), r.last("status")
        flight_port = _udp_port_of(r.fl.pid)
        forger = MavCodec(1, 1)  # the FC's own ids, unsigned
        n0 = r.last("telemetry")["imu_received"]
        t0 = time.monotonic()
        for i in range(200):
            s.sendto(forger.imu(i * 0.002, (0.0, 0.0, 30.0), (5.0, 0.0, 0.0)) + forger.heartbeat(True),
                     ("127.0.0.1", flight_port))
            s.sendto(forger.arm(True) + forger.motors(i * 0.002, (0.7, 0.7, 0.7, 0.7)), ("127.0.0.1", r.fc_port))
            time.sleep(0.002)
        time.sleep(0.3)
        tel, span = r.last("telemetry"), time.monotonic() - t0
        rate = (tel["imu_received"] - n0) / span
        print(f"forged: 200 to flight's port {flight_port} and 200 to the FC; IMU {rate:.0f}/s meanwhile; "
              f"mode {r.mode()}")
        assert r.mode() == "disarmed" and r.last("status")["arming_failures"] == [], r.last("status")
        assert all(m["motor_command"] == [0.0, 0.0, 0.0, 0.0] for _, m in r.log["truth"][-30:])
        assert rate <= 520, rate  # the FC's 500 Hz, nothing forged on top
        assert max(abs(x) for x in r.last("state")["omega_body"]) < 0.2  # no forged 5 rad/s roll in the estimate
    finally:
        s.close()
        r.close()


def _upside_down(q) -> bool:
    w, x, y, z = q
    return 1.0 - 2.0 * (x * x + y * y) < -0.5  # the body z axis more than 120 deg from up


def test_a_vehicle_flipped_in_flight_stops_its_motors_within_half_a_second(rig, record_property):
    rig.airborne()
    i0 = len(rig.log["truth"])
    assert rig.sim_control(flip=1.0)["accepted"]
    assert rig.wait(lambda: any(_upside_down(m["q_wxyz"]) for _, m in rig.log["truth"][i0:]), 2.0)
    t_flip = next(m["t"] for _, m in rig.log["truth"][i0:] if _upside_down(m["q_wxyz"]))
    i_flip = next(i for i in range(i0, len(rig.log["truth"])) if rig.log["truth"][i][1]["t"] >= t_flip)
    assert rig.wait(lambda: _sim_time_of_zero_motors(rig, i_flip) is not None, 3.0), rig.last("status")
    zero_s = _sim_time_of_zero_motors(rig, i_flip) - t_flip
    assert rig.wait(lambda: rig.mode() in ("disarmed", "killed"), 2.0), rig.last("status")
    crash = [e["text"] for _, e in rig.log["events"] if "crash" in e["text"]]
    print(f"flipped at plant t {t_flip:.2f} s: motors zero {1000 * zero_s:.0f} ms later; mode {rig.mode()}; {crash}")
    record_property("flip_to_zero_s", zero_s)
    assert zero_s <= 0.5 and crash, (zero_s, crash)
    # And they stay so: nothing spins them up again while it lies there.
    time.sleep(1.0)
    assert all(m["motor_command"] == [0.0, 0.0, 0.0, 0.0] for _, m in rig.log["truth"][-50:])


def test_a_flight_process_kept_across_a_sim_restart_never_spins_on_the_ground(rig, record_property):
    """Hovering, the sim dies and a new one starts (on the ground, FC disarmed): the kept flight process must not
    spin the motors of the vehicle sitting on the ground, and a new takeoff either lifts it or is refused:
    never a takeoff reported that did not happen."""
    rig.airborne()
    rig.restart_sim()
    t_restart = time.monotonic()
    assert rig.wait(lambda: rig.log["truth"] and rig.log["truth"][-1][0] > t_restart + 0.5, 20.0), "no truth"
    assert rig.wait(lambda: rig.mode() in ("disarmed", "killed"), 10.0), rig.last("status")
    i_new = next(i for i, (w, _) in enumerate(rig.log["truth"]) if w > t_restart)
    time.sleep(3.0)
    spun = [m["motor_command"] for _, m in rig.log["truth"][i_new:] if any(u > 0 for u in m["motor_command"])]
    modes = [s["mode"] for w, s in rig.log["status"] if w > t_restart]
    print(f"after the sim restart: modes {sorted(set(modes))}, {len(spun)} truth samples with a motor spinning")
    assert spun == [], spun[:5]
    if rig.mode() == "killed" or rig.last("status")["latched"]:  # the operator acknowledges the lost link
        assert rig.cmd("reset")["accepted"], rig.last("status")
    # A new flight from the ground: it takes off for real, or it is refused; never 'hold' on the ground.
    ready = rig.ready()
    print(f"ready for a new flight: {bool(ready)}; {rig.last('status')['arming_failures']}")
    assert ready, rig.last("status")
    if ready:
        arm = rig.cmd("arm")
        take = rig.cmd("takeoff") if arm["accepted"] else arm
        print(f"new takeoff: arm {arm['reason']!r}, takeoff {take['reason']!r}")
        if take["accepted"]:
            assert rig.wait(lambda: rig.mode() == "hold", 15.0), rig.last("status")
            z = rig.log["truth"][-1][1]["position"][2]
            record_property("height_after_new_takeoff", z)
            assert z >= 1.0, f"'hold' reported at {z:.2f} m"


def test_cpu_starvation_holds_or_lands_never_departs(rig, record_property):
    """Two busy loops pinned to the core the sim and the flight process are pinned to, for 60 s of flight
    (hover, then 1 g circles): at every moment the vehicle either tracks within 20 cm, or holds or lands; it
    never leaves its reference with the motors at a bound."""
    rig.airborne()
    pids = [rig.sim.pid, rig.fl.pid]
    before = {pid: os.sched_getaffinity(pid) for pid in pids}
    hogs = [busy_loop() for _ in range(2)]
    try:
        for pid in (*pids, *(h.pid for h in hogs)):
            os.sched_setaffinity(pid, {0})
        i_state, i_tel = len(rig.log["state"]), len(rig.log["telemetry"])
        t0 = time.monotonic()
        while time.monotonic() - t0 < 60.0:
            if rig.mode() == "hold":
                p = rig.last("state")["position"]
                circle = builtins.circle(accel_g=1.0, radius=1.0, laps=2, altitude=p[2], center=(p[0] - 1.0, p[1]))
                if rig.cmd("load", trajectory=circle.to_dict())["accepted"]:
                    rig.cmd("start")
            elif rig.mode() not in ("tracking",):
                break  # landing or landed: a legitimate answer to starvation
            time.sleep(1.0)
    finally:
        for h in hogs:
            h.kill()
        for pid, cpus in before.items():
            try:
                os.sched_setaffinity(pid, cpus)
            except OSError:
                pass
    states = [s for _, s in rig.log["state"][i_state:]]
    tel = [m for _, m in rig.log["telemetry"][i_tel:]]
    tracking = [s["position_error"] for s in states if s["mode"] == "tracking"]
    worst = max([s["position_error"] for s in states], default=0.0)
    # A departure: far from the reference while a motor sits at a bound (a limit cycle or a tumble).
    sat = [m for m in tel if any(m["saturated"])]
    modes = sorted({s["mode"] for s in states})
    st = rig.last("status")
    print(f"60 s with two busy loops on the vehicle's core: modes {modes}, tracking error max "
          f"{max(tracking, default=0):.3f} m over {len(tracking)} states, worst error {worst:.3f} m, "
          f"{len(sat)} of {len(tel)} telemetry samples saturated; tick overruns {st['tick_overruns']}, "
          f"worst tick {st['tick_worst_ms']:.1f} ms, IMU backlog {st['imu_backlog']}; "
          f"events {[e['text'] for _, e in rig.log['events']][-4:]}")
    record_property("starved_tracking_max_m", max(tracking, default=0.0))
    assert all(e <= 0.20 for e in tracking), max(tracking)
    assert worst <= 0.5 or rig.mode() in ("landing", "failsafe-land", "disarmed"), (worst, rig.mode())
    assert len(sat) <= 0.05 * max(1, len(tel)), (len(sat), len(tel))
