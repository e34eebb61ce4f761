"""The live 3D scene: vehicles, their flown trails, planned paths, thrust and aero vectors, the geofence.

A :class:`Scene` owns a viser server bound to 127.0.0.1 on its own port; the gcs serves it to browsers
through :func:`gcs.viser_proxy.mount_viser` under ``/viser``. Every method is thread-safe and cheap enough
to call from telemetry threads at ~30 Hz: the pose goes out on every call, the heavier parts (thrust and
aero vectors, prop spin, trail) are rate-limited here.

Frames: world ENU (z up), positions [m]; quaternions (w, x, y, z) rotate body FLU vectors into the world.
Scene tree: ``/vehicles/<id>`` is the body frame (everything on the airframe hangs under it), and the
world-frame overlays are ``/trails/<id>``, ``/aero/<id>``, ``/paths/<id>`` and ``/geofence``.

A replayed flight (gcs/replay.py) is drawn as another vehicle, ``add_vehicle(..., replay=True)``: translucent
cyan wings and hub, a cyan trail, a violet planned path and a label, so it cannot be taken for a live one.
"""

from __future__ import annotations

import math
import re
import threading
import time
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np
import viser

from flight.airframe import Airframe
from flight.rotation import quat_from_axis_angle, quat_multiply

THRUST_SCALE = 0.02
"""Drawn length of a force [m/N]: motor thrusts and the aero force share it (22 N full thrust: 0.44 m)."""
TRAIL_SECONDS = 60.0
"""How far back the flown trail reaches [s]."""
TRAIL_SAMPLE_INTERVAL = 0.1
"""Spacing of trail points [s]; the trail holds at most 601 points."""
TRAIL_SETTLE_INTERVAL = 2.0
"""The trail's settled part (all but its newest points) is re-sent this often [s]; the points since go, at every
sample, as a short line of their own. Re-sending the whole minute (600 segments, 14 kB) at 10 Hz was most of what
the 3D view's page decoded and rebuilt per second, on the thread the console draws with."""
DETAIL_INTERVAL = 1.0 / 15.0
"""Spacing of updates of the thrust and aero vectors and the prop spin [s] (15 Hz at most)."""
PROP_VISUAL_REV_PER_KRPM = 0.1
"""Drawn prop speed per thousand RPM [rev/s]; a true 20 000 RPM cannot be shown at display rates."""
PROP_MAX_STEP = math.radians(40.0)
"""Largest prop turn between two drawn frames [rad]: a third of the 120 deg blade spacing, so the
three-bladed prop never appears to turn backwards, whatever the update rate."""
CAMERA_POSITION = (-4.8, -3.4, 2.2)
"""Default eye point [m], about 6 m from the origin, looking at it from behind-left and above."""
FOLLOW_INTERVAL = 0.1
"""Each viewer's camera moves with its vehicle at most this often [s] (the console draws the 3D view at <= 12 fps)."""
FOLLOW_AUTO, FOLLOW_NONE = "first live vehicle", "none"
"""A viewer's follow choices beside the vehicles' ids: the first live vehicle (the default), or a free camera."""
CAMERA_FOV_DEG = 40.0
"""Vertical field of view [deg]: narrow enough that a 1.1 m vehicle near the origin fills a fair part."""

_ID = re.compile(r"[A-Za-z0-9_.-]{1,64}")

_HUB_COLOR = (60, 64, 72)
_NOSE_COLOR = (220, 40, 40)
_WING_COLOR = (235, 235, 230)
_ARM_COLOR = (40, 40, 40)
_MOTOR_COLOR = (30, 30, 34)
_PROP_FRONT_COLOR = (230, 60, 50)
_PROP_REAR_COLOR = (70, 70, 80)
_THRUST_COLOR = (20, 170, 60)
_AERO_COLOR = (200, 40, 200)
_MARKER_COLOR = (63, 185, 80)
"""The ring around each live vehicle: unlit (a line), so the same colour on every screen, and the 2D map's."""
_MARKER_SEGMENTS = 32
_TRAIL_COLOR = (255, 140, 0)
_PATH_COLOR = (30, 100, 255)
_FENCE_COLOR = (220, 30, 30)
_REPLAY_HUB_COLOR = (0, 150, 200)
_REPLAY_WING_COLOR = (90, 210, 255)
_REPLAY_OPACITY = 0.6
_REPLAY_TRAIL_COLOR = (60, 230, 255)
_REPLAY_PATH_COLOR = (190, 120, 255)

# Display-only sections (thickness and camber as fractions of the chord, camber position); the physics
# uses the polars in sim/airfoils, not this shape.
_SECTIONS = {"naca0015": (0.15, 0.0, 0.4), "ag25": (0.08, 0.025, 0.4)}

Vec3 = tuple[float, float, float]


def _check_id(vehicle_id: str) -> None:
    # The id becomes part of scene-tree paths: a "/" would graft one vehicle's nodes under another's.
    if not _ID.fullmatch(vehicle_id):
        raise ValueError(f"vehicle_id {vehicle_id!r}: use 1-64 of A-Z a-z 0-9 _ . -")


def _refuse_share(verbose: bool = True) -> None:
    return None


def _next_slot(slot: float, now: float, interval: float) -> float:
    """The earliest time of the next rate-limited update after one at ``now`` that was due at ``slot``.

    Slots advance on a fixed grid, so 30 Hz calls give exactly 10 Hz of 0.1 s slots rather than 7.5 Hz
    (three 1/30 s steps sum to just under 0.1 in floating point); after a pause the grid restarts at ``now``.
    """
    return max(slot + interval, now + 0.5 * interval)


def _finite_vector(name: str, value: Sequence[float], n: int) -> tuple[float, ...]:
    if len(value) != n:
        raise ValueError(f"{name}: expected {n} numbers, got {len(value)}")
    out = tuple(float(v) for v in value)
    if not all(math.isfinite(v) for v in out):
        raise ValueError(f"{name}: non-finite value {out}")
    return out


def _unit_quat(q: Sequence[float]) -> tuple[float, float, float, float]:
    w, x, y, z = _finite_vector("q_wxyz", q, 4)
    n = math.sqrt(w * w + x * x + y * y + z * z)
    if n < 1e-9:
        raise ValueError("q_wxyz: zero quaternion")
    return (w / n, x / n, y / n, z / n)


def _quat_z_to(axis: Vec3) -> tuple[float, float, float, float]:
    """Shortest rotation taking body z onto the unit vector ``axis``."""
    cross = (-axis[1], axis[0], 0.0)
    s = math.hypot(cross[0], cross[1])
    if s < 1e-12:
        return (1.0, 0.0, 0.0, 0.0) if axis[2] > 0.0 else (0.0, 1.0, 0.0, 0.0)
    return quat_from_axis_angle(cross, math.atan2(s, axis[2]))


def section_ring(airfoil: str, stations: int = 12) -> list[tuple[float, float]]:
    """Closed outline of a wing or arm section: (x along the chord from the leading edge, y along the
    upper-side normal), both as fractions of the chord; convex enough for a fan cap.

    Airfoils use the NACA four-digit thickness and camber forms; ``rod`` (the quad's arms) is a circle
    whose diameter is the chord.
    """
    if airfoil not in _SECTIONS:
        ring = []
        for i in range(16):
            a = 2.0 * math.pi * i / 16
            ring.append((0.5 - 0.5 * math.cos(a), 0.5 * math.sin(a)))
        return ring
    t, m, p = _SECTIONS[airfoil]
    # Cosine spacing puts the stations where the nose curves.
    xs = [0.5 * (1.0 - math.cos(math.pi * i / stations)) for i in range(stations + 1)]
    upper, lower = [], []
    for x in xs:
        yt = 5.0 * t * (0.2969 * math.sqrt(x) - 0.1260 * x - 0.3516 * x**2 + 0.2843 * x**3 - 0.1036 * x**4)
        if m == 0.0:
            yc = 0.0
        elif x < p:
            yc = m / p**2 * (2.0 * p * x - x * x)
        else:
            yc = m / (1.0 - p) ** 2 * (1.0 - 2.0 * p + 2.0 * p * x - x * x)
        upper.append((x, yc + yt))
        lower.append((x, yc - yt))
    # The closed (-0.1036) trailing edge makes upper and lower meet at both ends: keep each point once.
    return upper + lower[-2:0:-1]


def wing_mesh(airframe: Airframe, motor_index: int) -> tuple[np.ndarray, np.ndarray]:
    """Vertices (V, 3) [m, body frame about the CG] and faces (F, 3) of one wing (or the quad's arm).

    The wing spans its arm from the hub radius to the motor radius; its chord runs along body z from the
    leading edge at quarter_chord_z + c/4 down to the trailing edge 3c/4 below the quarter chord; its
    thickness lies along the wing normal, the upper side towards body -x (as in sim/aero.py).
    """
    g = airframe.params.geometry
    motor = airframe.motors[motor_index - 1]
    airfoil = airframe.params.wing.airfoil if airframe.params.wing is not None else "rod"
    ring = section_ring(airfoil)
    sigma = 1.0 if motor.normal[0] <= 0.0 else -1.0
    z_le = airframe.quarter_chord_z + 0.25 * g.chord
    ax, ay, _ = motor.arm
    nx, ny, _ = motor.normal
    verts = []
    for r in (g.hub_radius, g.hub_radius + g.wing_length):
        for x, y in ring:
            d = sigma * y * g.chord
            verts.append((r * ax + d * nx, r * ay + d * ny, z_le - x * g.chord))
    k = len(ring)
    faces = []
    for i in range(k):
        j = (i + 1) % k
        faces += [(i, j, k + j), (i, k + j, k + i)]
    for i in range(1, k - 1):
        faces += [(0, i + 1, i), (k, k + i, k + i + 1)]
    return np.asarray(verts, dtype=np.float32), np.asarray(faces, dtype=np.uint32)


@dataclass
class _Vehicle:
    frame: viser.FrameHandle
    props: list[viser.FrameHandle]
    thrust: viser.LineSegmentsHandle
    mass: float
    motor_positions: list[Vec3]
    thrust_axes: list[Vec3]
    prop_tilts: list[tuple[float, float, float, float]]
    spins: list[float]
    phases: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0, 0.0])
    trail: deque = field(default_factory=deque)
    trail_handle: viser.LineSegmentsHandle | None = None
    """The settled part of the trail (``/trails/<id>``)."""
    recent_handle: viser.LineSegmentsHandle | None = None
    """The newest points since the settled part (``/trails-recent/<id>``)."""
    settled_t: float = -math.inf
    """Time of the settled part's newest point."""
    next_settle: float = -math.inf
    aero: viser.ArrowsHandle | None = None
    last_detail: float = -math.inf
    next_detail: float = -math.inf
    next_trail: float = -math.inf
    trail_color: tuple[int, int, int] = _TRAIL_COLOR
    path_color: tuple[int, int, int] = _PATH_COLOR
    replay: bool = False
    pending: tuple | None = None
    """Idle (no viewer): the newest (position, q_wxyz, motor_krpm, motor_thrust, aero_accel) not drawn yet."""


@dataclass
class _Viewer:
    """One browser's 3D view: which vehicle its camera follows (its own choice, in viser's panel)."""

    client: viser.ClientHandle
    dropdown: object
    target: str = FOLLOW_AUTO
    next_move: float = -math.inf


class Scene:
    """The gcs's 3D view, served by a viser server on 127.0.0.1 (``port=0``: the OS picks a free port).

    ``clock`` [s] drives the rate limits and the trail's age; tests pass a fake one.
    """

    def __init__(self, port: int = 0, *, clock: Callable[[], float] = time.monotonic,
                 idle_without_viewers: bool = False):
        """``idle_without_viewers``: with no browser connected, ``update_state`` only keeps the newest pose and
        the trail's points, and the first viewer to connect gets them drawn (with no viewer, each pose sent to
        viser cost the gcs about a sixth of its CPU for nobody: viser encodes and buffers every update)."""
        self._clock = clock
        self._idle = idle_without_viewers
        self._lock = threading.Lock()
        self._vehicles: dict[str, _Vehicle] = {}
        self._closed = False
        self._server = viser.ViserServer(host="127.0.0.1", port=port, verbose=False)
        s = self._server
        # viser's share feature tunnels the scene through a relay outside this machine, and any viewer can
        # ask for it over the WebSocket: the gcs proxy must stay the only way in, so the request is refused.
        s.gui.configure_theme(show_share_button=False, show_logo=False, control_width="small")
        # The scene has no controls of its own: viser's panel (its connection status) starts minimised, out of
        # the operator's view of the vehicle (web/app.js also hides viser's software-rendering toast).
        s.gui.main_panel.minimize()
        s.request_share_url = _refuse_share  # type: ignore[method-assign]
        s.scene.set_up_direction("+z")
        s.initial_camera.position = CAMERA_POSITION
        s.initial_camera.look_at = (0.0, 0.0, 0.0)
        s.initial_camera.up = (0.0, 0.0, 1.0)
        s.initial_camera.fov = math.radians(CAMERA_FOV_DEG)
        # No shadows: without a GPU (software WebGL, most laptops in a hall) the shadow pass costs as much as
        # the scene, and the console's page shares the thread that draws it (docs/console.md).
        s.scene.configure_default_lights(enabled=True, cast_shadow=False)
        s.scene.add_grid(
            "/ground", width=20.0, height=20.0, plane="xy", cell_size=0.5, section_size=1.0,
            cell_color=(190, 190, 190), section_color=(120, 120, 120), shadow_opacity=0.2,
        )
        s.scene.add_frame("/origin", axes_length=0.3, axes_radius=0.01)
        # The camera follows a vehicle: each viewer picks it in viser's panel ("Follow"), by default the first
        # live vehicle. Only the point looked at moves with it; the viewer's own orbit and zoom stay.
        self._viewers: dict[int, _Viewer] = {}
        s.on_client_connect(self._connect)
        s.on_client_disconnect(self._disconnect)

    def _follow_options(self) -> tuple[str, ...]:
        return (FOLLOW_AUTO, FOLLOW_NONE, *self._vehicles)

    def _connect(self, client: viser.ClientHandle) -> None:
        with self._lock:
            if self._closed:
                return
            dropdown = client.gui.add_dropdown("Follow", options=self._follow_options(), initial_value=FOLLOW_AUTO)
            viewer = self._viewers[client.client_id] = _Viewer(client, dropdown)
            self._wake()

        @dropdown.on_update
        def _(_event) -> None:
            with self._lock:
                viewer.target = str(dropdown.value)
                viewer.next_move = -math.inf

    def _disconnect(self, client: viser.ClientHandle) -> None:
        with self._lock:
            self._viewers.pop(client.client_id, None)

    def _refresh_follow_options(self) -> None:
        options = self._follow_options()
        for viewer in self._viewers.values():
            if viewer.target not in options:
                viewer.target = FOLLOW_AUTO
            try:
                viewer.dropdown.options = options
                viewer.dropdown.value = viewer.target
            except Exception:  # noqa: BLE001 - a viewer leaving meanwhile
                continue

    def _resolve(self, target: str) -> str | None:
        if target == FOLLOW_NONE:
            return None
        if target == FOLLOW_AUTO:
            return next((vid for vid, v in self._vehicles.items() if not v.replay), None)
        return target if target in self._vehicles else None

    def _follow(self, vehicle_id: str, p: Vec3, now: float) -> None:
        for viewer in list(self._viewers.values()):
            if now < viewer.next_move or self._resolve(viewer.target) != vehicle_id:
                continue
            viewer.next_move = now + FOLLOW_INTERVAL
            cam = viewer.client.camera
            try:
                look = cam.look_at
                # Moving the eye moves the point looked at by the same offset (viser's camera): the view
                # translates with the vehicle and keeps the viewer's angle and distance.
                eye = cam.position
                cam.position = tuple(float(eye[i]) + p[i] - float(look[i]) for i in range(3))
            except Exception:  # noqa: BLE001 - a viewer that left meanwhile never stops the pose update
                continue

    @property
    def port(self) -> int:
        """TCP port of the viser server on 127.0.0.1."""
        return self._server.get_port()

    @property
    def server(self) -> viser.ViserServer:
        """The underlying viser server (read its scene handles in tests; do not re-bind it)."""
        return self._server

    def add_vehicle(self, vehicle_id: str, airframe: Airframe, *, replay: bool = False,
                    label: str | None = None) -> None:
        """Draw a vehicle at the origin, level; replaces a vehicle of the same id.

        ``replay``: drawn as a replayed flight (translucent cyan, its own trail and path colours);
        ``label``: a text shown above the vehicle."""
        _check_id(vehicle_id)
        opacity = _REPLAY_OPACITY if replay else None
        g = airframe.params.geometry
        root = f"/vehicles/{vehicle_id}"
        with self._lock:
            self._check_open()
            self._remove_locked(vehicle_id)
            sc = self._server.scene
            frame = sc.add_frame(root, show_axes=False)
            hub_z = airframe.hub_z + airframe.quarter_chord_z
            sc.add_box(f"{root}/hub", color=_REPLAY_HUB_COLOR if replay else _HUB_COLOR, dimensions=g.hub_size,
                       position=(0.0, 0.0, hub_z), opacity=opacity)
            # Shows which way body x points: the pose is otherwise nearly symmetric.
            sc.add_box(f"{root}/nose", color=_NOSE_COLOR, dimensions=(0.04, 0.03, 0.03),
                       position=(0.5 * g.hub_size[0] + 0.02, 0.0, hub_z))
            color = _REPLAY_WING_COLOR if replay else _WING_COLOR if airframe.has_wings else _ARM_COLOR
            props, tilts = [], []
            prop_r = 0.5 * airframe.params.rotor.prop_diameter
            for m in airframe.motors:
                verts, faces = wing_mesh(airframe, m.index)
                sc.add_mesh_simple(f"{root}/wing{m.index}", verts, faces, color=color, side="double",
                                   opacity=opacity)
                tilt = _quat_z_to(m.thrust_axis)
                tilts.append(tilt)
                h = max(g.motor_gap, 0.01)
                centre = tuple(p - 0.5 * h * a for p, a in zip(m.position, m.thrust_axis, strict=True))
                sc.add_cylinder(f"{root}/motor{m.index}", radius=0.017, height=h, color=_MOTOR_COLOR,
                                wxyz=tilt, position=centre)
                prop = sc.add_frame(f"{root}/prop{m.index}", show_axes=False, wxyz=tilt, position=m.position)
                prop_color = _PROP_FRONT_COLOR if m.position[0] > 0.0 else _PROP_REAR_COLOR
                sc.add_cylinder(f"{root}/prop{m.index}/disc", radius=prop_r, height=0.002, color=prop_color,
                                opacity=0.25, cast_shadow=False, radial_segments=40)
                for b in range(3):
                    a = 2.0 * math.pi * b / 3.0
                    sc.add_box(f"{root}/prop{m.index}/blade{b}", color=prop_color,
                               dimensions=(prop_r, 0.016, 0.004),
                               wxyz=quat_from_axis_angle((0.0, 0.0, 1.0), a),
                               position=(0.5 * prop_r * math.cos(a), 0.5 * prop_r * math.sin(a), 0.004))
                props.append(prop)
            positions = [m.position for m in airframe.motors]
            axes = [m.thrust_axis for m in airframe.motors]
            zero = np.asarray([[p, p] for p in positions], dtype=np.float32)
            thrust = sc.add_line_segments(f"{root}/thrust", zero, _THRUST_COLOR, thickness=0.012)
            if label:
                sc.add_label(f"{root}/label", label[:120], position=(0.0, 0.0, 0.35), anchor="bottom-center")
            if not replay:
                # A ring in the body's xy plane through the rotor tips: the vehicle stays findable from afar.
                r = max(math.hypot(p[0], p[1]) for p in (m.position for m in airframe.motors)) + prop_r
                angles = [2.0 * math.pi * k / _MARKER_SEGMENTS for k in range(_MARKER_SEGMENTS + 1)]
                ring = [(r * math.cos(a), r * math.sin(a), hub_z) for a in angles]
                sc.add_line_segments(f"{root}/marker", np.asarray(list(zip(ring[:-1], ring[1:], strict=True)),
                                                                  dtype=np.float32),
                                     _MARKER_COLOR, thickness=2.0, thickness_units="screen")
            self._vehicles[vehicle_id] = _Vehicle(
                frame=frame, props=props, thrust=thrust, mass=airframe.mass, motor_positions=positions,
                thrust_axes=axes, prop_tilts=tilts, spins=[m.spin for m in airframe.motors],
                trail_color=_REPLAY_TRAIL_COLOR if replay else _TRAIL_COLOR,
                path_color=_REPLAY_PATH_COLOR if replay else _PATH_COLOR, replay=replay,
            )
            self._refresh_follow_options()

    def remove_vehicle(self, vehicle_id: str) -> None:
        """Remove a vehicle with its trail, aero vector and planned path; unknown ids are ignored."""
        with self._lock:
            self._check_open()
            self._remove_locked(vehicle_id)
            self._refresh_follow_options()

    def update_state(
        self,
        vehicle_id: str,
        position: Sequence[float],
        q_wxyz: Sequence[float],
        motor_krpm: Sequence[float] | None = None,
        motor_thrust: Sequence[float] | None = None,
        aero_accel: Sequence[float] | None = None,
    ) -> None:
        """Move a vehicle: position [m] and attitude (body FLU to world ENU), motor speeds [kRPM, motors
        1..4], motor thrusts [N], aerodynamic acceleration [m/s^2, world]. Raises KeyError for an unknown
        vehicle and ValueError for a wrong length or a non-finite number."""
        p = _finite_vector("position", position, 3)
        q = _unit_quat(q_wxyz)
        krpm = None if motor_krpm is None else _finite_vector("motor_krpm", motor_krpm, 4)
        thrust = None if motor_thrust is None else _finite_vector("motor_thrust", motor_thrust, 4)
        aero = None if aero_accel is None else _finite_vector("aero_accel", aero_accel, 3)
        with self._lock:
            self._check_open()
            v = self._vehicles.get(vehicle_id)
            if v is None:
                raise KeyError(f"unknown vehicle {vehicle_id!r}; call add_vehicle first")
            now = self._clock()
            if self._idle and not self._viewers:
                v.pending = (p, q, krpm, thrust, aero)
                self._keep_trail_point(v, now, p)
                return
            with self._server.atomic():
                v.frame.position = p
                v.frame.wxyz = q
                if now >= v.next_detail:
                    v.next_detail = _next_slot(v.next_detail, now, DETAIL_INTERVAL)
                    self._draw_details(vehicle_id, v, now, p, krpm, thrust, aero)
                    v.last_detail = now
                self._extend_trail(vehicle_id, v, now, p)
            if self._viewers:
                self._follow(vehicle_id, p, now)

    def pose(self, vehicle_id: str) -> tuple[Vec3, tuple[float, float, float, float]]:
        """Where the scene shows a vehicle: position [m] and q_wxyz; KeyError for an unknown vehicle."""
        with self._lock:
            v = self._vehicles.get(vehicle_id)
            if v is None:
                raise KeyError(f"unknown vehicle {vehicle_id!r}")
            p, q = (v.pending[0], v.pending[1]) if v.pending is not None else (v.frame.position, v.frame.wxyz)
            return (float(p[0]), float(p[1]), float(p[2])), (float(q[0]), float(q[1]), float(q[2]), float(q[3]))

    def vehicle_ids(self) -> list[str]:
        with self._lock:
            return list(self._vehicles)

    def clear_trail(self, vehicle_id: str) -> None:
        """Forget a vehicle's flown trail (a replay that jumps in time); unknown ids are ignored."""
        with self._lock:
            self._check_open()
            v = self._vehicles.get(vehicle_id)
            if v is None:
                return
            v.trail.clear()
            v.next_trail = v.next_settle = v.settled_t = -math.inf
            self._drop_trail(vehicle_id, v)

    def set_path(self, vehicle_id: str, points: np.ndarray | None) -> None:
        """Draw the planned path of a vehicle, an (N, 3) polyline [m, world], N >= 2; None clears it."""
        name = f"/paths/{vehicle_id}"
        _check_id(vehicle_id)
        if points is not None:
            pts = np.asarray(points, dtype=np.float32)
            if pts.ndim != 2 or pts.shape[1] != 3 or pts.shape[0] < 2:
                raise ValueError(f"points: expected shape (N >= 2, 3), got {pts.shape}")
            if not np.isfinite(pts).all():
                raise ValueError("points: non-finite value")
            segments = np.stack([pts[:-1], pts[1:]], axis=1)
        with self._lock:
            self._check_open()
            if points is None:
                self._server.scene.remove_by_name(name)
            else:
                v = self._vehicles.get(vehicle_id)
                self._server.scene.add_line_segments(
                    name, segments, v.path_color if v else _PATH_COLOR, thickness=3.0, thickness_units="screen"
                )

    def set_geofence(self, box: Sequence[float] | None) -> None:
        """Draw the geofence, box = (x0, y0, z0, x1, y1, z1) [m, world], as a wireframe; None clears it."""
        with self._lock:
            self._check_open()
            if box is None:
                self._server.scene.remove_by_name("/geofence")
                return
            b = _finite_vector("box", box, 6)
            lo, hi = b[:3], b[3:]
            if not all(h > low for low, h in zip(lo, hi, strict=True)):
                raise ValueError(f"box: need x0 < x1, y0 < y1, z0 < z1, got {b}")
            corners = [(x, y, z) for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])]
            # Corners i and j share an edge when their indices differ in exactly one bit (x, y or z).
            edges = [(corners[i], corners[i | bit]) for i in range(8) for bit in (1, 2, 4) if not i & bit]
            self._server.scene.add_line_segments(
                "/geofence", np.asarray(edges, dtype=np.float32), _FENCE_COLOR, thickness=2.0,
                thickness_units="screen",
            )

    def close(self) -> None:
        """Stop the viser server; further calls raise RuntimeError. Safe to call twice."""
        with self._lock:
            if self._closed:
                return
            self._closed = True
            self._vehicles.clear()
        self._server.stop()

    def __enter__(self) -> Scene:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # -- internals (called with self._lock held) --------------------------------------------------------

    def _check_open(self) -> None:
        if self._closed:
            raise RuntimeError("scene is closed")

    def _remove_locked(self, vehicle_id: str) -> None:
        if self._vehicles.pop(vehicle_id, None) is None:
            return
        for name in (f"/vehicles/{vehicle_id}", f"/trails/{vehicle_id}", f"/trails-recent/{vehicle_id}",
                     f"/aero/{vehicle_id}", f"/paths/{vehicle_id}"):
            self._server.scene.remove_by_name(name)

    def _draw_details(self, vehicle_id, v: _Vehicle, now, p, krpm, thrust, aero) -> None:
        if thrust is not None:
            segs = []
            for pos, axis, t in zip(v.motor_positions, v.thrust_axes, thrust, strict=True):
                s = max(t, 0.0) * THRUST_SCALE
                segs.append((pos, (pos[0] + s * axis[0], pos[1] + s * axis[1], pos[2] + s * axis[2])))
            v.thrust.points = np.asarray(segs, dtype=np.float32)
        if krpm is not None:
            dt = 0.0 if math.isinf(v.last_detail) else now - v.last_detail
            for i, (k, spin) in enumerate(zip(krpm, v.spins, strict=True)):
                step = min(abs(k) * PROP_VISUAL_REV_PER_KRPM * 2.0 * math.pi * dt, PROP_MAX_STEP)
                # spin +1 turns clockwise seen from above: negative about the thrust axis.
                v.phases[i] = (v.phases[i] - spin * step) % (2.0 * math.pi)
                v.props[i].wxyz = quat_multiply(v.prop_tilts[i], quat_from_axis_angle((0.0, 0.0, 1.0), v.phases[i]))
        if aero is not None:
            s = v.mass * THRUST_SCALE
            tip = (p[0] + s * aero[0], p[1] + s * aero[1], p[2] + s * aero[2])
            pts = np.asarray([[p, tip]], dtype=np.float32)
            # Below the head's length an arrow would be all head, pointing nowhere in particular.
            visible = math.dist(p, tip) > 0.04
            if v.aero is None:
                v.aero = self._server.scene.add_arrows(
                    f"/aero/{vehicle_id}", pts, _AERO_COLOR, shaft_radius=0.012, head_radius=0.03,
                    head_length=0.04, visible=visible,
                )
            else:
                v.aero.points = pts
                if v.aero.visible != visible:
                    v.aero.visible = visible

    def _wake(self) -> None:
        """A viewer came: draw what the idle scene kept (the newest pose and details, the whole trail)."""
        now = self._clock()
        with self._server.atomic():
            for vid, v in self._vehicles.items():
                if v.pending is None:
                    continue
                p, q, krpm, thrust, aero = v.pending
                v.pending = None
                v.frame.position = p
                v.frame.wxyz = q
                self._draw_details(vid, v, now, p, krpm, thrust, aero)
                v.last_detail = now
                v.next_settle = -math.inf  # the trail drawn whole, as settled
                v.next_trail = -math.inf
                self._extend_trail(vid, v, now, p)

    @staticmethod
    def _keep_trail_point(v: _Vehicle, now: float, p: Vec3) -> bool:
        """Add ``p`` to the trail if its sample is due, dropping what is older than TRAIL_SECONDS."""
        if now < v.next_trail:
            return False
        v.next_trail = _next_slot(v.next_trail, now, TRAIL_SAMPLE_INTERVAL)
        v.trail.append((now, p))
        while now - v.trail[0][0] > TRAIL_SECONDS:
            v.trail.popleft()
        return True

    def _extend_trail(self, vehicle_id: str, v: _Vehicle, now: float, p: Vec3) -> None:
        if not self._keep_trail_point(v, now, p) or len(v.trail) < 2:
            return
        if now >= v.next_settle:
            v.next_settle = now + TRAIL_SETTLE_INTERVAL
            v.settled_t = now
            v.trail_handle = self._lines(f"/trails/{vehicle_id}", v.trail_handle, [q for _, q in v.trail],
                                         v.trail_color)
            recent = []
        else:
            recent = []
            for t, q in reversed(v.trail):  # back to the settled part's newest point, which joins the two
                recent.append(q)
                if t <= v.settled_t:
                    break
            recent.reverse()
        v.recent_handle = self._lines(f"/trails-recent/{vehicle_id}", v.recent_handle, recent, v.trail_color)

    def _lines(self, name: str, handle, points: list, color):
        """The polyline through ``points`` as node ``name`` (made, updated, or removed below two points)."""
        if len(points) < 2:
            if handle is not None:
                self._server.scene.remove_by_name(name)
            return None
        segments = np.asarray(list(zip(points[:-1], points[1:], strict=True)), dtype=np.float32)
        if handle is None:
            return self._server.scene.add_line_segments(name, segments, color, thickness=2.5, thickness_units="screen")
        handle.points = segments
        return handle

    def _drop_trail(self, vehicle_id: str, v: _Vehicle) -> None:
        for name, handle in ((f"/trails/{vehicle_id}", v.trail_handle), (f"/trails-recent/{vehicle_id}",
                                                                         v.recent_handle)):
            if handle is not None:
                self._server.scene.remove_by_name(name)
        v.trail_handle = v.recent_handle = None

    def trail_segments(self, vehicle_id: str) -> np.ndarray | None:
        """The flown trail as drawn, settled part then newest points: (N, 2, 3) segments [m], None without one."""
        with self._lock:
            v = self._vehicles.get(vehicle_id)
            parts = [np.asarray(h.points, dtype=float) for h in (v.trail_handle, v.recent_handle)
                     if h is not None] if v else []
            return np.concatenate(parts) if parts else None

