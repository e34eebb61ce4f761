"""Planning in worker processes: a plan never shares the gcs's interpreter (its GIL) with the event loop, each
plan has a time budget (past it the worker is killed and replaced, and the request refused), and at most
``workers`` plans run at once, of which ``shared`` for requests without the operator token.

Measured before (the routes' threads in the gcs process, 2-core machine): one 7 s plan of 300 untimed
waypoints put ``GET /api/health`` at p99 28 ms, two at once 58 ms, four 126 ms; a thread cannot be stopped,
so a plan's cost was bounded only by the time allocation's 200 iterations (10 s for 1000 waypoints).

The parent sends ``(task, payload, as_json)`` through a pipe and waits on it (a blocking wait: no GIL held);
the worker answers ``("ok", response)`` (with ``as_json`` the response's JSON text as bytes, serialised there:
a large plan's JSON took the gcs's event loop hundreds of milliseconds), ``("error", message)`` for bad input
(gcs.mission.MissionError), or ``("crash", text)`` for a bug.
"""

from __future__ import annotations

import multiprocessing
import queue
import signal
import threading
from dataclasses import dataclass
from multiprocessing.connection import Connection

PLAN_TIME_BUDGET = 10.0
"""A plan taking longer than this is refused (its worker killed) [s]."""
WORKERS = 2
"""Plans computed at once."""
SHARED = 1
"""Of those, how many requests without the operator token may hold at once (the rest stay the operator's)."""
START_TIMEOUT = 60.0
"""A new worker's import of the planner may take this long [s] (it is not counted against a plan's budget)."""


class PlanRefused(Exception):
    """A plan refused for its cost or for busy planners: the HTTP status, the detail and Retry-After [s]."""

    def __init__(self, status: int, detail: str, retry_after: int | None = None):
        super().__init__(detail)
        self.status, self.detail, self.retry_after = status, detail, retry_after


class PlanCrashed(RuntimeError):
    """The planner raised something other than a MissionError: a bug, surfaced as a 500."""


def _serve(conn: Connection) -> None:
    """A worker's loop: plan what comes through ``conn`` until the gcs closes it."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C stops the gcs, which stops its workers
    import json

    from gcs import mission

    conn.send(("ready", None))
    while True:
        try:
            task, payload, as_json = conn.recv()
        except (EOFError, OSError):
            return
        try:
            response = mission.serve(task, payload)
            result = ("ok", json.dumps(response, allow_nan=False).encode() if as_json else response)
        except mission.MissionError as err:
            result = ("error", str(err))
        except Exception as err:  # noqa: BLE001 - reported to the gcs, which answers 500 and keeps going
            result = ("crash", f"{type(err).__name__}: {err}")
        conn.send(result)


@dataclass
class _Worker:
    process: multiprocessing.Process
    conn: Connection
    ready: bool = False
    """It said so after importing the planner."""

    def wait_ready(self) -> bool:
        if not self.ready and self.conn.poll(START_TIMEOUT) and self.conn.recv() == ("ready", None):
            self.ready = True
        return self.ready


class PlanWorkers:
    """A pool of planning processes (started on first use or by :meth:`start`)."""

    def __init__(self, workers: int = WORKERS, budget: float = PLAN_TIME_BUDGET, shared: int = SHARED):
        if not (workers >= 1 and 1 <= shared <= workers and budget > 0):
            raise ValueError(f"workers {workers} >= 1, shared {shared} in 1..workers, budget {budget} s > 0")
        self.workers, self.budget, self.shared = workers, float(budget), shared
        self._idle: queue.Queue[_Worker] = queue.Queue()
        self._shared = threading.BoundedSemaphore(shared)
        self._lock = threading.Lock()
        self._started = False
        self._closed = False
        self._all: list[_Worker] = []
        self.killed = 0
        """Workers killed for running past the budget."""

    def start(self) -> None:
        """Start the worker processes (each imports the planner, ~2 s, before its first plan)."""
        with self._lock:
            if self._started or self._closed:
                return
            self._started = True
            for _ in range(self.workers):
                self._idle.put(self._spawn())

    def _spawn(self) -> _Worker:
        ctx = multiprocessing.get_context("spawn")  # never fork the gcs (Zenoh's and uvicorn's threads)
        parent, child = ctx.Pipe()
        proc = ctx.Process(target=_serve, args=(child,), name="xwing-planner", daemon=True)
        proc.start()
        child.close()
        w = _Worker(proc, parent)
        self._all.append(w)
        return w

    def _retire(self, w: _Worker) -> None:
        """Kill a worker and put a fresh one in its place."""
        w.process.kill()
        w.process.join(5.0)
        w.conn.close()
        with self._lock:
            if w in self._all:
                self._all.remove(w)
            if not self._closed:
                self._idle.put(self._spawn())

    def run(self, task: str, payload: dict, operator: bool, as_json: bool = False) -> dict | bytes:
        """The response of ``task`` ("plan" or "check", gcs.mission.serve) for ``payload`` (``as_json``: its
        JSON text, as bytes).

        Raises gcs.mission.MissionError for bad input, PlanRefused (422 past the budget; 429 when the shared
        planners are busy with another anonymous plan; 503 when none is free) and PlanCrashed for a bug."""
        from gcs import mission

        self.start()
        if not operator and not self._shared.acquire(blocking=False):
            at_once = "one plan" if self.shared == 1 else f"{self.shared} plans"
            raise PlanRefused(429, f"planning without the operator token: {at_once} at a time, and that is "
                                   "running; retry after 1 s", 1)
        try:
            try:
                w = self._idle.get(timeout=self.budget)
            except queue.Empty:
                raise PlanRefused(503, f"all {self.workers} planners are busy; retry after 1 s", 1) from None
            try:
                if not w.wait_ready():
                    raise EOFError("the planner process did not start")
                w.conn.send((task, payload, as_json))
                if not w.conn.poll(self.budget):
                    self.killed += 1
                    self._retire(w)
                    raise PlanRefused(422, f"planning took longer than the budget of {self.budget:g} s: refused "
                                           "(fewer waypoints, times on the waypoints, fewer laps)")
                status, value = w.conn.recv()
            except (EOFError, OSError, BrokenPipeError):
                self._retire(w)
                raise PlanRefused(503, "the planner process ended unexpectedly (it is restarted); try again",
                                  1) from None
            self._idle.put(w)
        finally:
            if not operator:
                self._shared.release()
        if status == "error":
            raise mission.MissionError(value)
        if status == "crash":
            raise PlanCrashed(value)
        return value

    def close(self) -> None:
        with self._lock:
            self._closed = True
            workers, self._all = self._all, []
        for w in workers:
            w.conn.close()  # the worker's recv ends: it returns
        for w in workers:
            w.process.join(2.0)
            if w.process.is_alive():
                w.process.kill()
                w.process.join(2.0)
