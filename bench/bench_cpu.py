"""CPU of the real-time processes hovering, today's code beside an older revision's, in one run.

    python bench/bench_cpu.py [--baseline REV] [--seconds S] [--rounds N] [--no-3d] [--json]
                              [--now-arg ARG ...] [--baseline-arg ARG ...]

For each of the two trees (this checkout, and REV checked out in a temporary git worktree; default
``fef845c``, the code before issue 14's real-time work): a real ``xwing up --vehicles 1`` (gcs with its 3D
scene unless --no-3d, sim,
flight processes) in a fresh home, arm and take off over REST, wait for ``hold`` and 3 s more, then each
process's CPU time over S seconds (default 20) from /proc, as a share of one core. No viewer, no browser. The
two trees run one after the other on the same machine, N rounds of the pair (default 2: now, baseline, now,
baseline), and the figure is each process's ratio of the medians (absolute shares wander with the machine by a
fifth from one minute to the next; a single pair's ratio moved 0.89 -> 0.94 with nothing changed). Issue 14's
target: each process at most 1/3 of the baseline's share. ``--baseline HEAD --baseline-arg=--vehicle-priority=normal``
compares the vehicles' processes at priority high (the default) with normal, the same code.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import signal
import socket
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import httpx

REPO = Path(__file__).resolve().parent.parent


def cpu_seconds(pid: int) -> float:
    with open(f"/proc/{pid}/stat") as fh:
        fields = fh.read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def wait(pred, timeout: float, step: float = 0.2):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        got = pred()
        if got:
            return got
        time.sleep(step)
    return None


def hover_cpu(tree: Path, seconds: float, scene: bool = True, extra: list[str] | None = None) -> dict:
    """Shares of a core of gcs, sim and flight hovering, for the code in ``tree``."""
    home = Path(tempfile.mkdtemp(prefix="xwing-cpu-"))
    port = free_port()
    env = {k: v for k, v in os.environ.items() if k not in ("XWING_TOKEN", "XWING_VIEWER_TOKEN", "PYTHONPATH")}
    env["PYTHONPATH"] = str(tree)  # the tree's packages first, whatever is installed
    log = open(home / "up.out", "wb")  # noqa: SIM115
    entry = "xwing" if (tree / "xwing" / "cli.py").exists() else "gcs.cli"  # the CLI's home before issue 15
    proc = subprocess.Popen([sys.executable, "-m", entry, "up", "--no-browser", "--home", str(home),
                             "--port", str(port), "--zenoh-listen", f"tcp/127.0.0.1:{free_port()}",
                             *([] if scene else ["--no-3d"]), *(extra or [])],
                            cwd=tree, env=env, stdout=log, stderr=subprocess.STDOUT)
    url = f"http://127.0.0.1:{port}"
    try:
        def up():
            try:
                return httpx.get(f"{url}/api/health", timeout=1.0).status_code == 200
            except httpx.HTTPError:
                return False

        if not wait(up, 60):
            raise RuntimeError(f"{tree}: xwing up did not serve in 60 s: {(home / 'up.out').read_text()[-2000:]}")
        token = json.loads((home / "tokens.json").read_text())["operator"]
        c = httpx.Client(base_url=url, headers={"Authorization": f"Bearer {token}", "X-Xwing-Console": "bench"},
                         timeout=30)

        def ready():
            vs = c.get("/api/vehicles").json()
            return vs and vs[0]["online"] and not vs[0]["arming_failures"] and vs[0]

        v = wait(ready, 60)
        if not v:
            raise RuntimeError(f"{tree}: the vehicle was not ready in 60 s")
        pids = {"gcs": proc.pid, **{name: p["pid"] for name, p in v["processes"]["processes"].items()}}
        for verb in ("arm", "takeoff"):
            r = c.post(f"/api/vehicles/x1/{verb}")
            if r.status_code != 200:
                raise RuntimeError(f"{tree}: {verb}: {r.status_code} {r.text[:300]}")
        if not wait(lambda: c.get("/api/vehicles/x1").json()["mode"] == "hold", 30):
            raise RuntimeError(f"{tree}: no hold in 30 s: {c.get('/api/vehicles/x1').json()}")
        time.sleep(3.0)
        c0 = {k: cpu_seconds(p) for k, p in pids.items()}
        t0 = time.monotonic()
        time.sleep(seconds)
        span = time.monotonic() - t0
        shares = {k: (cpu_seconds(p) - c0[k]) / span for k, p in pids.items()}
        mode = c.get("/api/vehicles/x1").json()["mode"]
        c.post("/api/vehicles/x1/land")
        return {"shares": shares, "mode_at_end": mode, "seconds": span}
    finally:
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(30)
        except subprocess.TimeoutExpired:
            proc.kill()
        log.close()
        shutil.rmtree(home, ignore_errors=True)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--baseline", default="fef845c", help="git revision to compare with (default fef845c)")
    ap.add_argument("--seconds", type=float, default=20.0, help="measuring window hovering [s] (default 20)")
    ap.add_argument("--rounds", type=int, default=2, help="pairs of runs, alternating (default 2)")
    ap.add_argument("--no-3d", action="store_true", help="the gcs without its viser 3D scene")
    ap.add_argument("--now-arg", action="append", default=[], metavar="ARG",
                    help="an argument of this checkout's `xwing up` (repeatable), e.g. "
                         "--now-arg=--vehicle-priority=normal")
    ap.add_argument("--baseline-arg", action="append", default=[], metavar="ARG",
                    help="an argument of the baseline's `xwing up` (repeatable)")
    ap.add_argument("--json", action="store_true", help="print the figures as JSON")
    args = ap.parse_args()
    if not args.seconds > 0:
        print("bench_cpu: --seconds must be > 0", file=sys.stderr)
        return 2
    if args.rounds < 1:
        print("bench_cpu: --rounds must be >= 1", file=sys.stderr)
        return 2
    worktree = Path(tempfile.mkdtemp(prefix="xwing-baseline-")) / "tree"
    made = subprocess.run(["git", "-C", str(REPO), "worktree", "add", "--detach", str(worktree), args.baseline],
                          capture_output=True, text=True)
    if made.returncode != 0:
        print(f"bench_cpu: cannot check out {args.baseline}: {made.stderr.strip()}", file=sys.stderr)
        return 2
    try:
        nows, befores = [], []
        for k in range(args.rounds):
            print(f"round {k + 1}/{args.rounds}: hovering {args.seconds:g} s each, this checkout, then "
                  f"{args.baseline} ...", file=sys.stderr)
            nows.append(hover_cpu(REPO, args.seconds, not args.no_3d, args.now_arg))
            befores.append(hover_cpu(worktree, args.seconds, not args.no_3d, args.baseline_arg))
    finally:
        subprocess.run(["git", "-C", str(REPO), "worktree", "remove", "--force", str(worktree)], capture_output=True)
    def median(runs, k):
        return statistics.median(r["shares"][k] for r in runs)

    rows = {k: {"now": median(nows, k), "baseline": median(befores, k),
                "ratio": median(nows, k) / median(befores, k) if median(befores, k) > 0 else float("nan"),
                "now_runs": [r["shares"][k] for r in nows], "baseline_runs": [r["shares"][k] for r in befores]}
            for k in ("gcs", "sim", "flight")}
    now, before = nows[-1], befores[-1]
    if args.json:
        print(json.dumps({"baseline": args.baseline, "processes": rows,
                          "mode_at_end": {"now": now["mode_at_end"], "baseline": before["mode_at_end"]}}, indent=2))
        return 0
    print(f"CPU share of one core hovering, no viewer, 3D scene {'off' if args.no_3d else 'on'} "
          f"({args.seconds:g} s each, median of {args.rounds} alternating rounds, same run):")
    print(f"{'process':<8} {'now':>8} {args.baseline:>10} {'ratio':>7}   target <= 0.33")
    for k, r in rows.items():
        runs = " ".join(f"{100 * a:.1f}/{100 * b:.1f}" for a, b in zip(r["now_runs"], r["baseline_runs"], strict=True))
        print(f"{k:<8} {100 * r['now']:7.1f}% {100 * r['baseline']:9.1f}% {r['ratio']:7.2f}   rounds {runs}")
    print(f"mode at the end: now {now['mode_at_end']}, {args.baseline} {before['mode_at_end']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
