"""`xwing up` options that reach its simulated vehicles' processes: the hall's air density."""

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
