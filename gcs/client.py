"""A small Python client of the ground server's REST API, for scripted missions.

    from gcs.client import Client

    with Client("http://127.0.0.1:8000", token="...") as c:   # token: the operator token (or XWING_TOKEN)
        c.wait_ready("x1")
        c.arm("x1"); c.takeoff("x1"); c.wait_mode("x1", "hold")
        report = c.plan(builtin="circle", params={"accel_g": 1.0, "radius": 1.5, "laps": 2})["report"]
        c.upload("x1", builtin="circle", params={"accel_g": 1.0, "radius": 1.5, "laps": 2}, start_here=True)
        c.start("x1"); c.wait_mode("x1", "hold", timeout=60)
        c.land("x1"); c.wait_mode("x1", "disarmed", timeout=30)

Every refusal raises :class:`GcsError` with the HTTP status and the server's reason.
"""

from __future__ import annotations

import os
import time
import uuid

import httpx


class GcsError(RuntimeError):
    """A refusal: ``status``, ``detail`` (the error body's, ``{"code", "message", ...}``; the body's text when
    it is not JSON) and ``code`` (``not_found``, ``refused``, ...; None without one)."""

    def __init__(self, status: int, detail):
        self.status = status
        self.detail = detail
        self.code = detail.get("code") if isinstance(detail, dict) else None
        message = detail.get("message", detail) if isinstance(detail, dict) else detail
        super().__init__(f"HTTP {status}: {message}")


class Client:
    def __init__(self, url: str = "http://127.0.0.1:8000", token: str | None = None, console: str | None = None,
                 timeout: float = 30.0):
        self.url = url.rstrip("/")
        self.token = token if token is not None else os.environ.get("XWING_TOKEN")
        self.console = console or f"script-{uuid.uuid4().hex[:8]}"
        headers = {"X-Xwing-Console": self.console}
        if self.token:
            headers["Authorization"] = f"Bearer {self.token}"
        self.http = httpx.Client(base_url=self.url, headers=headers, timeout=timeout)
        self._controlled: set[str] = set()

    def __enter__(self) -> Client:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def close(self) -> None:
        """Hand back control of every vehicle this client commanded, then close the connection."""
        for vid in sorted(self._controlled):
            try:
                self.http.delete(f"/api/vehicles/{vid}/control")
            except httpx.HTTPError:
                pass
        self.http.close()

    # ---- plumbing ----------------------------------------------------------------------------------
    def _call(self, method: str, path: str, body: dict | None = None):
        if method != "GET" and path.startswith("/vehicles/"):
            self._controlled.add(path.split("/")[2])
        r = self.http.request(method, f"/api{path}", json=body)
        if r.status_code >= 400:
            try:
                detail = r.json().get("detail", r.text)
            except ValueError:
                detail = r.text
            raise GcsError(r.status_code, detail)
        return r.json() if r.content else None

    def get(self, path: str):
        return self._call("GET", path)

    def post(self, path: str, body: dict | None = None):
        return self._call("POST", path, body)

    # ---- reading -----------------------------------------------------------------------------------
    def vehicles(self) -> list[dict]:
        return self.get("/vehicles")

    def vehicle(self, vid: str) -> dict:
        return self.get(f"/vehicles/{vid}")

    def mode(self, vid: str) -> str | None:
        return self.vehicle(vid).get("mode")

    def events(self, vid: str, limit: int = 200) -> list[dict]:
        return self.get(f"/vehicles/{vid}/events?limit={limit}")

    def logs(self) -> list[dict]:
        return self.get("/logs")

    def download_log(self, name: str, path: str) -> str:
        r = self.http.get(f"/api/logs/{name}")
        if r.status_code >= 400:
            raise GcsError(r.status_code, r.text)
        with open(path, "wb") as fh:
            fh.write(r.content)
        return path

    # ---- waiting -----------------------------------------------------------------------------------
    def wait(self, pred, timeout: float, what: str, period: float = 0.1):
        end = time.monotonic() + timeout
        last = None
        while time.monotonic() < end:
            last = pred()
            if last:
                return last
            time.sleep(period)
        raise TimeoutError(f"{what}: not within {timeout:g} s")

    def wait_ready(self, vid: str, timeout: float = 30.0) -> dict:
        """Until the vehicle is online and every arming check passes."""
        def ready():
            try:
                v = self.vehicle(vid)
            except GcsError:
                return None
            return v if v["online"] and not v["arming_failures"] else None
        return self.wait(ready, timeout, f"vehicle {vid} ready to arm")

    def wait_mode(self, vid: str, mode: str | tuple[str, ...], timeout: float = 30.0) -> str:
        modes = (mode,) if isinstance(mode, str) else mode
        return self.wait(lambda: (m := self.mode(vid)) in modes and m, timeout, f"vehicle {vid} in {modes}")

    # ---- commands ----------------------------------------------------------------------------------
    def command(self, vid: str, verb: str) -> dict:
        return self.post(f"/vehicles/{vid}/{verb}")

    def arm(self, vid: str) -> dict:
        return self.command(vid, "arm")

    def disarm(self, vid: str) -> dict:
        return self.command(vid, "disarm")

    def takeoff(self, vid: str) -> dict:
        return self.command(vid, "takeoff")

    def land(self, vid: str) -> dict:
        return self.command(vid, "land")

    def hold(self, vid: str) -> dict:
        return self.command(vid, "hold")

    def kill(self, vid: str) -> dict:
        return self.command(vid, "kill")

    def start(self, vid: str) -> dict:
        return self.command(vid, "start")

    def take_control(self, vid: str, takeover: bool = False) -> dict:
        return self.post(f"/vehicles/{vid}/control", {"takeover": takeover})

    # ---- planning ----------------------------------------------------------------------------------
    def plan(self, **request) -> dict:
        """POST /api/plan: the feasibility report, the trajectory and preview samples."""
        return self.post("/plan", request)

    def upload(self, vid: str, start_here: bool = False, **request) -> dict:
        """Plan, validate and load a trajectory; ``start_here`` moves it to start where the vehicle is."""
        if start_here:
            request["start_at"] = self.vehicle(vid)["state"]["position"]
        return self.post(f"/vehicles/{vid}/trajectory", request)

    def fly(self, vid: str, timeout: float | None = None, **request) -> dict:
        """Upload from where the vehicle holds, start, and wait until it holds again at the end."""
        up = self.upload(vid, start_here=True, **request)
        self.start(vid)
        self.wait_mode(vid, "tracking", timeout=5.0)
        self.wait_mode(vid, ("hold", "landing", "failsafe-hold", "failsafe-land", "disarmed"),
                       timeout=timeout or up["duration"] + 15.0)
        return up

    def metrics(self, vid: str) -> dict:
        """The latest position error, battery and power figures of the vehicle."""
        v = self.vehicle(vid)
        st, tel = v.get("state") or {}, v.get("telemetry") or {}
        return {"mode": v["mode"], "position_error": st.get("position_error"),
                "battery_voltage": tel.get("battery_voltage"), "power": tel.get("power"),
                "energy": tel.get("energy"), "indi_residual": tel.get("indi_residual")}

    def sim(self, vid: str, **control) -> dict:
        """Wind, gusts and faults of a simulated vehicle (see flight/schemas.py SimControl)."""
        return self.post(f"/vehicles/{vid}/sim", control)

    def set_params(self, vid: str, controller: dict | None = None, supervisor: dict | None = None) -> dict:
        return self.post(f"/vehicles/{vid}/params", {"controller": controller or {}, "supervisor": supervisor or {}})
