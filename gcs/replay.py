"""Replaying recorded flights in the console: the log as arrays, its decimated JSON, a playback clock, and
one replay session per console that drives a "ghost" vehicle in the 3D scene.

Time base: ``t`` [s] counts from the log's first state message. States and telemetry use the flight
process's monotonic clock (their ``t`` field, smooth); events use their ``wall`` stamp and trajectories the
gcs's log time, both relative to the first state's ``wall``. Everything is clamped to [0, duration].

The playback clock is pure (time is an argument). A :class:`ReplaySession` is the edge: it owns a clock and
a loaded log and moves its ghost (scene id ``replay.<n>``, a name no vehicle id can take) through the scene.
"""

from __future__ import annotations

import math
import os
import threading
from bisect import bisect_right
from collections import OrderedDict
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from flight.airframe import DEFAULT_AIRFRAME
from flight.traj.trajectory import Trajectory, TrajectoryFormatError
from gcs.analyze import LogError, read_log

RATE_DEFAULT = 50.0
"""States (and telemetry) per second in the replay JSON unless asked otherwise [Hz]."""
RATE_MIN, RATE_MAX = 1.0, 200.0
"""Bounds of the ``rate`` asked of ``GET /api/logs/{name}/replay`` [Hz]."""
SPEED_MIN, SPEED_MAX = 0.1, 10.0
"""Bounds of the playback speed (replay seconds per wall second)."""
TICK = 1.0 / 30.0
"""Period of the ghost's pose updates while playing [s]."""
PUSH_EVERY = 2
"""Ticks per clock message to the console (15 Hz at the 30 Hz tick)."""
MAX_SESSIONS = 16
"""Replay sessions the gcs runs at once (each draws a ghost in the shared scene)."""
PATH_POINTS = 400
"""Points per trajectory path in the JSON and the scene."""
CACHE_ENTRIES = 8
"""Parsed logs kept in memory (by file, mtime and size)."""


class ReplayInputError(ValueError):
    """A replay request the gcs refuses; ``field`` names the input, ``status`` is the HTTP-like code."""

    def __init__(self, field_name: str, detail: str, status: int = 422):
        super().__init__(detail)
        self.field = field_name
        self.status = status
        self.detail = detail


# ---- the log as arrays ------------------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class ReplayLog:
    """One flight log in arrays. States (n) and telemetry (m) sorted by time, ``t`` [s] from the first state."""

    name: str
    vehicle: str
    airframe: str | None
    controller: str | None
    complete: bool
    wall0: float
    """UNIX time of the first state [s]."""
    duration: float
    t: np.ndarray
    position: np.ndarray
    velocity: np.ndarray
    q_wxyz: np.ndarray
    ref_position: np.ndarray
    ref_velocity: np.ndarray
    position_error: np.ndarray
    mode: tuple[str, ...]
    tel_t: np.ndarray
    motor_thrust: np.ndarray
    motor_rpm: np.ndarray
    battery_voltage: np.ndarray
    battery_current: np.ndarray
    power: np.ndarray
    energy: np.ndarray
    wing_lift_share: np.ndarray
    """NaN where the vehicle sent null (no estimate)."""
    indi_residual: np.ndarray
    aero_accel: np.ndarray
    events: tuple[dict, ...]
    """{t, level, topic, text}, by time."""
    trajectories: tuple[dict, ...]
    """{t, name, duration, path: (N, 3) array [m]}: each trajectory loaded, by time."""


def _vecs(msgs: list[dict], key: str, n: int) -> np.ndarray:
    if not msgs:
        return np.zeros((0, n))
    return np.asarray([m[key] for m in msgs], dtype=float).reshape(len(msgs), n)


def _scalars(msgs: list[dict], key: str) -> np.ndarray:
    return np.asarray([np.nan if m.get(key) is None else m[key] for m in msgs], dtype=float)


def _finite(m: dict, keys: tuple[str, ...]) -> bool:
    try:
        return all(math.isfinite(x) for k in keys for x in (m[k] if isinstance(m[k], list) else [m[k]]))
    except (KeyError, TypeError):
        return False


def _monotonic(msgs: list[dict], keys: tuple[str, ...]) -> list[dict]:
    """Sorted by ``t``, repeats, steps back and messages with a missing or non-finite ``keys`` dropped."""
    out, last = [], -math.inf
    for m in sorted((m for m in msgs if _finite(m, ("t", *keys))), key=lambda m: m["t"]):
        if m["t"] > last:
            out.append(m)
            last = m["t"]
    return out


def _path(traj_dict: dict) -> tuple[str | None, float, np.ndarray] | None:
    """Name, duration [s] and PATH_POINTS positions [m] of a recorded trajectory; None when it does not parse."""
    try:
        traj = Trajectory.from_dict(traj_dict, "trajectory")
    except (TrajectoryFormatError, ValueError):
        return None
    ts = np.linspace(0.0, traj.duration, PATH_POINTS)
    p = traj.sample(ts, derivatives=2)["p"]
    if not np.isfinite(p).all():
        return None
    return traj.metadata.get("name"), float(traj.duration), p


def load_replay(path: str | Path) -> ReplayLog:
    """Parse an MCAP flight log (gcs/recorder.py) into arrays; LogError when it has no usable states."""
    log = read_log(path)
    try:
        states = _monotonic(log.stream("state"), ("wall", "position", "q_wxyz"))
        tel = _monotonic(log.stream("telemetry"), ("motor_rpm", "motor_thrust", "aero_accel"))
        if not states:
            raise LogError(f"{log.path.name}: no state messages")
        t_first, wall0 = float(states[0]["t"]), float(states[0]["wall"])
        t = np.asarray([s["t"] for s in states], float) - t_first
        duration = float(t[-1])
        tel_t = np.asarray([m["t"] for m in tel], float) - t_first
        keep = (tel_t >= 0.0) & (tel_t <= duration)
        tel = [m for m, k in zip(tel, keep, strict=True) if k]
        tel_t = tel_t[keep]
        clamp = lambda x: min(max(x, 0.0), duration)  # noqa: E731
        events = tuple(sorted(({"t": clamp(float(e["wall"]) - wall0), "level": str(e.get("level", "info")),
                                "topic": str(e.get("topic", "")), "text": str(e.get("text", ""))}
                               for e in log.stream("events") if math.isfinite(e.get("wall", math.nan))),
                              key=lambda e: e["t"]))
        trajs = []
        for log_time, d in log.topics.get("trajectory", []):
            p = _path(d)
            if p is not None:
                trajs.append({"t": clamp(log_time - wall0), "name": p[0], "duration": p[1], "path": p[2]})
        return ReplayLog(
            name=log.path.name, vehicle=log.vehicle, airframe=log.metadata.get("airframe"),
            controller=log.metadata.get("controller"), complete=log.complete, wall0=wall0, duration=duration,
            t=t, position=_vecs(states, "position", 3), velocity=_vecs(states, "velocity", 3),
            q_wxyz=_vecs(states, "q_wxyz", 4), ref_position=_vecs(states, "ref_position", 3),
            ref_velocity=_vecs(states, "ref_velocity", 3), position_error=_scalars(states, "position_error"),
            mode=tuple(str(s.get("mode", "?")) for s in states), tel_t=tel_t,
            motor_thrust=_vecs(tel, "motor_thrust", 4), motor_rpm=_vecs(tel, "motor_rpm", 4),
            battery_voltage=_scalars(tel, "battery_voltage"), battery_current=_scalars(tel, "battery_current"),
            power=_scalars(tel, "power"), energy=_scalars(tel, "energy"),
            wing_lift_share=_scalars(tel, "wing_lift_share"), indi_residual=_vecs(tel, "indi_residual", 3),
            aero_accel=_vecs(tel, "aero_accel", 3), events=events,
            trajectories=tuple(sorted(trajs, key=lambda x: x["t"])),
        )
    except (KeyError, TypeError, ValueError) as err:
        if isinstance(err, LogError):
            raise
        raise LogError(f"{Path(path).name}: a message does not have the recorded shape ({err!r})") from None


class LogCache:
    """Parsed logs by path, reparsed when the file's mtime or size changes (a flight still being recorded)."""

    def __init__(self, entries: int = CACHE_ENTRIES):
        self.entries = entries
        self.parses = 0
        self._lock = threading.Lock()
        self._logs: OrderedDict[Path, tuple[int, int, ReplayLog]] = OrderedDict()

    def get(self, path: Path) -> ReplayLog:
        st = os.stat(path)
        key = (st.st_mtime_ns, st.st_size)
        with self._lock:
            hit = self._logs.get(path)
            if hit is not None and hit[:2] == key:
                self._logs.move_to_end(path)
                return hit[2]
        data = load_replay(path)  # outside the lock: a slow parse does not hold up other logs
        with self._lock:
            self.parses += 1
            self._logs[path] = (*key, data)
            self._logs.move_to_end(path)
            while len(self._logs) > self.entries:
                self._logs.popitem(last=False)
        return data


# ---- decimation and the JSON --------------------------------------------------------------------------
def decimate(t: np.ndarray, rate: float) -> np.ndarray:
    """Indices of the samples kept at ``rate`` [Hz] at most: the first sample of each 1/rate slot from t[0].

    Never more than ``rate * (t[-1] - t[0]) + 1`` samples; at or above the source rate every sample is kept
    (a jittery 100 Hz source still gives 50 a second at rate 50, where "1/rate since the last one" would not).
    ``t`` sorted."""
    if not len(t):
        return np.zeros(0, int)
    slot = np.floor((t - t[0]) * rate + 1e-6)  # 1e-6 of a slot: k/100 s in floating point lands in slot k
    keep = np.r_[True, slot[1:] != slot[:-1]]
    return np.flatnonzero(keep)


def _rows(a: np.ndarray, digits: int) -> list:
    out = np.round(a, digits).tolist()
    if np.isfinite(a).all():
        return out
    # JSON has no NaN: null instead (the wing lift share is null when not estimated).
    fin = np.isfinite(a).tolist()
    if a.ndim == 1:
        return [v if f else None for v, f in zip(out, fin, strict=True)]
    return [[v if f else None for v, f in zip(r, fr, strict=True)] for r, fr in zip(out, fin, strict=True)]


def replay_json(log: ReplayLog, rate: float = RATE_DEFAULT) -> dict:
    """The replay as the console uses it: states and telemetry at ``rate`` [Hz] at most, events, paths."""
    if not (math.isfinite(rate) and RATE_MIN <= rate <= RATE_MAX):
        raise ReplayInputError("rate", f"rate: must be within {RATE_MIN:g}..{RATE_MAX:g} Hz (got {rate!r})")
    si = decimate(log.t, rate)
    ti = decimate(log.tel_t, rate)
    cols = {"t": _rows(log.t[si], 4), "p": _rows(log.position[si], 4), "v": _rows(log.velocity[si], 4),
            "q": _rows(log.q_wxyz[si], 5), "p_ref": _rows(log.ref_position[si], 4),
            "v_ref": _rows(log.ref_velocity[si], 4), "err": _rows(log.position_error[si], 5)}
    modes = [log.mode[i] for i in si]
    states = [{**{k: c[j] for k, c in cols.items()}, "mode": modes[j]} for j in range(len(si))]
    tcols = {"t": _rows(log.tel_t[ti], 4), "thrust": _rows(log.motor_thrust[ti], 3),
             "krpm": _rows(log.motor_rpm[ti] * 1e-3, 3), "voltage": _rows(log.battery_voltage[ti], 3),
             "current": _rows(log.battery_current[ti], 3), "power": _rows(log.power[ti], 2),
             "energy": _rows(log.energy[ti], 2), "lift": _rows(log.wing_lift_share[ti], 4),
             "indi": _rows(log.indi_residual[ti], 4), "aero": _rows(log.aero_accel[ti], 4)}
    telemetry = [{k: c[j] for k, c in tcols.items()} for j in range(len(ti))]
    mode_changes = [{"t": round(float(log.t[i]), 4), "mode": log.mode[i]} for i in range(len(log.t))
                    if i == 0 or log.mode[i] != log.mode[i - 1]]
    return {
        "name": log.name, "vehicle": log.vehicle, "airframe": log.airframe, "controller": log.controller,
        "complete": log.complete, "t0": log.wall0, "duration": round(log.duration, 4), "rate": rate,
        "state_samples": len(log.t), "states": states, "telemetry": telemetry, "modes": mode_changes,
        "events": list(log.events),
        "trajectories": [{"t": round(x["t"], 4), "name": x["name"], "duration": x["duration"],
                          "path": _rows(x["path"], 4)} for x in log.trajectories],
    }


# ---- poses --------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class ReplayPose:
    t: float
    position: tuple[float, float, float]
    q_wxyz: tuple[float, float, float, float]
    mode: str
    motor_krpm: tuple[float, ...] | None
    motor_thrust: tuple[float, ...] | None
    aero_accel: tuple[float, ...] | None


def pose_at(log: ReplayLog, t: float) -> ReplayPose:
    """The vehicle at replay time ``t`` [s] (clamped): position interpolated linearly, attitude by normalised
    linear interpolation of the quaternions (the sign aligned first), motors and aero from the last telemetry."""
    t = min(max(float(t), 0.0), log.duration)
    i = max(0, min(int(np.searchsorted(log.t, t, side="right")) - 1, len(log.t) - 1))
    j = min(i + 1, len(log.t) - 1)
    span = log.t[j] - log.t[i]
    a = 0.0 if span <= 0.0 else (t - log.t[i]) / span
    p = log.position[i] + a * (log.position[j] - log.position[i])
    q0, q1 = log.q_wxyz[i], log.q_wxyz[j]
    if float(np.dot(q0, q1)) < 0.0:
        q1 = -q1
    q = q0 + a * (q1 - q0)
    n = float(np.linalg.norm(q))
    q = q / n if n > 1e-9 else np.array([1.0, 0.0, 0.0, 0.0])
    k = int(np.searchsorted(log.tel_t, t, side="right")) - 1
    if k >= 0:
        krpm = tuple(float(x) * 1e-3 for x in log.motor_rpm[k])
        thrust = tuple(float(x) for x in log.motor_thrust[k])
        aero = tuple(float(x) for x in log.aero_accel[k])
    else:
        krpm = thrust = aero = None
    return ReplayPose(t, (float(p[0]), float(p[1]), float(p[2])), (float(q[0]), float(q[1]), float(q[2]),
                      float(q[3])), log.mode[i if a < 0.5 else j], krpm, thrust, aero)


# ---- the playback clock -----------------------------------------------------------------------------------
@dataclass
class PlaybackClock:
    """Replay time [s] against a caller's clock ``now`` [s]: play, pause, seek and speed, stopping at the end."""

    duration: float
    speed: float = 1.0
    playing: bool = False
    _t: float = 0.0
    _since: float = 0.0

    def time(self, now: float) -> float:
        if not self.playing:
            return self._t
        return min(self.duration, self._t + self.speed * (now - self._since))

    def update(self, now: float) -> float:
        """The replay time; at the end of the log the clock pauses there."""
        t = self.time(now)
        if self.playing and t >= self.duration:
            self.pause(now)
        return t

    def _rebase(self, now: float) -> None:
        self._t = self.time(now)
        self._since = now

    def play(self, now: float) -> None:
        self._rebase(now)
        if self._t >= self.duration:
            self._t = 0.0  # play at the end starts over, as a media player does
        self.playing = True

    def pause(self, now: float) -> None:
        self._rebase(now)
        self.playing = False

    def seek(self, t: float, now: float) -> None:
        if not (math.isfinite(t) and 0.0 <= t <= self.duration):
            raise ReplayInputError("t", f"t: must be within 0..{self.duration:.3f} s, the log's duration (got {t!r})")
        self._t = float(t)
        self._since = now

    def set_speed(self, speed: float, now: float) -> None:
        if not (math.isfinite(speed) and SPEED_MIN <= speed <= SPEED_MAX):
            raise ReplayInputError("speed", f"speed: must be within {SPEED_MIN:g}..{SPEED_MAX:g} (got {speed!r})")
        self._rebase(now)
        self.speed = float(speed)


# ---- sessions -----------------------------------------------------------------------------------------------
@dataclass
class ReplaySession:
    """One console's replay: a loaded log, its clock and its ghost in the scene (``scene`` may be None)."""

    id: int
    console: str
    scene: Any = None
    log: ReplayLog | None = None
    clock: PlaybackClock | None = None
    ticks: int = 0
    _path_index: int = -1
    _last_pose: ReplayPose | None = field(default=None, repr=False)

    @property
    def ghost(self) -> str:
        """Scene id of the ghost: the '.' keeps it apart from every vehicle id (flight/schemas.py)."""
        return f"replay.{self.id}"

    def load(self, log: ReplayLog, now: float) -> None:
        """Show ``log`` from its start, paused; keeps the speed of a previous log."""
        speed = self.clock.speed if self.clock else 1.0
        self.log = log
        self.clock = PlaybackClock(log.duration, speed=speed)
        self.clock.seek(0.0, now)
        self._path_index = -1
        if self.scene is not None:
            from flight.airframe import get_airframe

            try:
                airframe = get_airframe(log.airframe or DEFAULT_AIRFRAME)
            except Exception:  # noqa: BLE001 - a log of an airframe this gcs does not know: draw the baseline
                airframe = get_airframe(DEFAULT_AIRFRAME)
            self.scene.add_vehicle(self.ghost, airframe, replay=True,
                                   label=f"replay {log.vehicle} ({self.console})")
        self.draw(now, jumped=True)

    def apply(self, now: float, t: float | None = None, speed: float | None = None,
              playing: bool | None = None) -> None:
        """Seek, change speed, play or pause (in that order); ReplayInputError names a refused input."""
        if self.clock is None:
            raise ReplayInputError("log", "no log loaded: send {\"log\": NAME} first", 409)
        before = self.clock.time(now)
        if speed is not None:
            self.clock.set_speed(speed, now)
        if t is not None:
            self.clock.seek(t, now)
        if playing is True and not self.clock.playing:
            self.clock.play(now)
        elif playing is False:
            self.clock.pause(now)
        # A seek, or play from the end starting over: the trail starts afresh.
        self.draw(now, jumped=t is not None or abs(self.clock.time(now) - before) > 0.5)

    def draw(self, now: float, jumped: bool = False) -> ReplayPose | None:
        """Move the ghost to the clock's time (``jumped``: a seek, so the trail starts afresh)."""
        if self.log is None or self.clock is None:
            return None
        pose = pose_at(self.log, self.clock.update(now))
        self._last_pose = pose
        if self.scene is None:
            return pose
        if jumped:
            self.scene.clear_trail(self.ghost)
        k = bisect_right([x["t"] for x in self.log.trajectories], pose.t) - 1
        if self.log.trajectories and k < 0:
            k = 0  # before the first load: show the first plan
        if k != self._path_index:
            self._path_index = k
            self.scene.set_path(self.ghost, self.log.trajectories[k]["path"] if k >= 0 else None)
        self.scene.update_state(self.ghost, pose.position, pose.q_wxyz, motor_krpm=pose.motor_krpm,
                                motor_thrust=pose.motor_thrust, aero_accel=pose.aero_accel)
        return pose

    def message(self, now: float) -> dict:
        """The clock message to the console."""
        if self.log is None or self.clock is None:
            return {"kind": "replay", "session": self.id, "ghost": self.ghost, "log": None}
        pose = self._last_pose or pose_at(self.log, self.clock.time(now))
        return {"kind": "replay", "session": self.id, "ghost": self.ghost, "log": self.log.name,
                "vehicle": self.log.vehicle, "t": round(self.clock.time(now), 4), "duration": self.log.duration,
                "speed": self.clock.speed, "playing": self.clock.playing,
                "position": [round(x, 4) for x in pose.position], "q_wxyz": [round(x, 5) for x in pose.q_wxyz],
                "mode": pose.mode}

    def summary(self, now: float) -> dict:
        """For ``GET /api/replay``: the clock and the ghost's pose as the scene holds it."""
        out = {**self.message(now), "console": self.console}
        out.pop("kind")
        out["scene"] = None
        if self.scene is not None and self.log is not None:
            try:
                p, q = self.scene.pose(self.ghost)
                out["scene"] = {"position": [round(x, 4) for x in p], "q_wxyz": [round(x, 5) for x in q]}
            except KeyError:
                pass
        return out

    def close(self) -> None:
        if self.scene is not None:
            try:
                self.scene.remove_vehicle(self.ghost)
            except RuntimeError:
                pass  # the scene closed first (gcs shutting down)


class ReplaySessions:
    """The gcs's replay sessions; used from the server's event loop only."""

    def __init__(self, max_sessions: int = MAX_SESSIONS):
        self.max_sessions = max_sessions
        self._next = 1
        self.sessions: dict[int, ReplaySession] = {}

    def open(self, console: str, scene=None) -> ReplaySession | None:
        """A new session, or None when ``max_sessions`` run already."""
        if len(self.sessions) >= self.max_sessions:
            return None
        s = ReplaySession(self._next, console, scene)
        self._next += 1
        self.sessions[s.id] = s
        return s

    def close(self, session: ReplaySession) -> None:
        self.sessions.pop(session.id, None)
        session.close()

    def all(self) -> list[ReplaySession]:
        return list(self.sessions.values())
