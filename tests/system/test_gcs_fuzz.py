"""schemathesis over the gcs's OpenAPI against a running `xwing up` (real sim + flight processes): no request,
however malformed, may give a server error or take a vehicle process down."""

from __future__ import annotations

import subprocess
import sys

import httpx
import pytest
from gcs_rig import GcsRig

pytestmark = [pytest.mark.sitl, pytest.mark.slow]

FUZZ_SECONDS = 60


def test_schemathesis_finds_no_server_error(tmp_path):
    rig = GcsRig(tmp_path / "home")
    try:
        rig.wait_vehicle("x1")
        cfg = tmp_path / "schemathesis.toml"
        cfg.write_text('[parameters]\n"path.vid" = "x1"\n')  # reach the real vehicle, not only 404s
        # 'source' restarts the vehicle's processes (30 s each): its validation is tested in test_gcs.py.
        argv = [sys.executable, "-m", "schemathesis.cli", "--config-file", str(cfg), "run",
                f"{rig.url}/openapi.json", "--checks", "not_a_server_error", "-H",
                f"Authorization: Bearer {rig.operator}", "-H", "X-Xwing-Console: fuzz", "--max-examples", "10",
                "--seed", "1", "--max-time", str(FUZZ_SECONDS), "--request-timeout", "20", "--workers", "1",
                "--exclude-path-regex", "source"]
        run = subprocess.run(argv, capture_output=True, text=True, timeout=FUZZ_SECONDS + 120)
        out = run.stdout + run.stderr
        assert run.returncode == 0 and "Server error" not in out, out[-4000:]
        assert " passed" in out
        # The vehicle survived the fuzzing: its processes never restarted and it still publishes.
        v = httpx.get(f"{rig.url}/api/vehicles").json()[0]
        assert v["online"], v
        assert all(p["restarts"] == 0 for p in v["processes"]["processes"].values()), v["processes"]
    finally:
        rig.close()
