"""`xwing up` options that reach its simulated vehicles' processes: the hall's air density, their CPU priority."""

from __future__ import annotations

import subprocess
import sys

import pytest
from gcs_rig import GcsRig

pytestmark = pytest.mark.sitl


def test_the_air_density_reaches_the_sims_and_a_bad_one_is_refused_naming_the_option(tmp_path):
    for bad, words in (("0.3", "greater than or equal to 0.5"), ("nan", "finite"), ("2", "less than or equal")):
        r = subprocess.run([sys.executable, "-m", "xwing", "up", "--air-density", bad, "--no-browser", "--home",
                            str(tmp_path / "refused")], capture_output=True, text=True, timeout=60)
        assert r.returncode == 2 and "--air-density" in r.stderr and words in r.stderr, (bad, r.stderr)
    rig = GcsRig(tmp_path / "home", extra=["--air-density", "1.225"])
    try:
        v = rig.wait_vehicle("x1")
        pid = v["processes"]["processes"]["sim"]["pid"]
        argv = open(f"/proc/{pid}/cmdline", "rb").read().split(b"\0")
        i = argv.index(b"--air-density")
        assert float(argv[i + 1]) == 1.225, argv
    finally:
        rig.close()


def test_vehicle_priority_normal_reaches_sim_and_flight_and_a_bad_one_is_refused(tmp_path):
    """``--vehicle-priority normal``: the vehicle's sim and flight run at nice 0 in groups at 0 (the default, high,
    is checked in test_gcs); an unknown value is exit code 2 naming the option."""
    import os

    r = subprocess.run([sys.executable, "-m", "xwing", "up", "--vehicle-priority", "max", "--no-browser", "--home",
                        str(tmp_path / "refused")], capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "--vehicle-priority" in r.stderr, r.stderr
    rig = GcsRig(tmp_path / "home", extra=["--vehicle-priority", "normal"])
    try:
        v = rig.wait_vehicle("x1")
        for name in ("sim", "flight"):
            p = v["processes"]["processes"][name]
            # Each process says what it did first thing; its log is in the run's folder.
            (log,) = (rig.home / "runs").glob(f"*/{p['log']}")
            assert f"xwing {name}: priority normal" in log.read_text(), name
            pid = p["pid"]
            assert os.getpriority(os.PRIO_PROCESS, pid) == 0, name
            with open(f"/proc/{pid}/autogroup") as f:
                assert f.read().split()[-1] == "0", name
    finally:
        rig.close()


def test_a_view_port_that_is_taken_or_the_consoles_own_is_refused_before_anything_starts(tmp_path):
    """``--view-port``: a port another process holds, or the console's own, is exit code 2 naming the option, and
    no vehicle process was started (the run's folder holds no process log)."""
    import socket

    from gcs_rig import free_port

    port = free_port()
    with socket.socket() as held:
        held.bind(("127.0.0.1", 0))
        held.listen(1)
        taken = held.getsockname()[1]
        for view, words in ((taken, f"--view-port {taken}: cannot listen on 127.0.0.1:{taken}"),
                            (port, "is the console's own port"), (70000, "less than or equal to 65535")):
            home = tmp_path / f"refused-{view}"
            r = subprocess.run([sys.executable, "-m", "xwing", "up", "--port", str(port), "--view-port", str(view),
                                "--no-browser", "--home", str(home)], capture_output=True, text=True, timeout=60)
            assert r.returncode == 2 and words in r.stderr, (view, r.returncode, r.stderr)
            assert not list(home.glob("runs/*/*.log")), list(home.glob("runs/*/*"))
