"""The flight extra as the vehicle's computer installs it: a fresh virtual environment, ``pip install -e
'.[flight]'`` from this checkout, then ``xwing flight --help`` and the installed metadata.

It needs the package registry (pip fetches numpy, pydantic, pymavlink, eclipse-zenoh, scipy, pyyaml; from its
cache when it has them) and about a minute; marked ``slow``.
"""

from __future__ import annotations

import json
import subprocess
import sys
import venv
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
GROUND = {"fastapi", "uvicorn", "viser", "plotly", "starlette", "websockets", "httpx", "mcap", "numba"}

pytestmark = pytest.mark.slow


def test_the_flight_extra_installs_without_the_ground_and_runs_xwing_flight(tmp_path):
    env_dir = tmp_path / "venv"
    venv.EnvBuilder(with_pip=True, clear=True).create(env_dir)
    py = env_dir / "bin" / "python"
    install = subprocess.run([str(py), "-m", "pip", "install", "-q", "--disable-pip-version-check", "-e",
                              f"{REPO}[flight]"], capture_output=True, text=True, timeout=900)
    assert install.returncode == 0, install.stderr[-2000:]
    listed = subprocess.run([str(py), "-m", "pip", "list", "--format=json"], capture_output=True, text=True,
                            timeout=120)
    names = {p["name"].lower().replace("_", "-") for p in json.loads(listed.stdout)}
    assert "xwing" in names and {"numpy", "pydantic", "pymavlink", "eclipse-zenoh"} <= names, sorted(names)
    assert not names & GROUND, f"the flight extra installed {sorted(names & GROUND)}"
    # The metadata says the same: the flight extra requires nothing the base does not.
    meta = subprocess.run([str(py), "-c", "import importlib.metadata as m, json; "
                           "print(json.dumps(m.requires('xwing')))"], capture_output=True, text=True, timeout=60)
    requires = json.loads(meta.stdout)
    base = [r for r in requires if "extra ==" not in r]
    assert not any(r.split(">")[0].split("=")[0].split("[")[0].strip().lower() in GROUND for r in base), base
    assert not any('extra == "flight"' in r for r in requires), requires
    # The command the vehicle runs, from the venv's own entry point, outside the checkout.
    xwing = env_dir / "bin" / "xwing"
    helped = subprocess.run([str(xwing), "flight", "--help"], capture_output=True, text=True, timeout=120,
                            cwd=tmp_path)
    assert helped.returncode == 0, helped.stderr[-2000:]
    assert "--fc" in helped.stdout and "--bus-key-file" in helped.stdout
    # A bad option is refused the same way as in the full install (exit 2, the option named).
    bad = subprocess.run([str(xwing), "flight", "--geofence", "1,2,3", "--insecure-bus"], capture_output=True,
                         text=True, timeout=120, cwd=tmp_path)
    assert bad.returncode == 2 and "--geofence" in bad.stderr, (bad.returncode, bad.stderr[-500:])
    # And a ground command says what is missing instead of a traceback deep in an import.
    logs = subprocess.run([str(xwing), "logs", "--home", str(tmp_path)], capture_output=True, text=True, timeout=120,
                          cwd=tmp_path)
    assert logs.returncode == 2 and "pip install 'xwing[gcs]'" in logs.stderr, (logs.returncode, logs.stderr[-800:])
    assert sys.executable != str(py)
