import atexit
import os
import subprocess
from pathlib import Path

import pytest

from flight.airframe import get_airframe


def pytest_addoption(parser):
    parser.addoption("--slow-host", action="store_true",
                     help="a machine 2-4x slower: pin this run and every process it starts to CPU 0, beside a "
                          "busy loop pinned there for the whole run (what ../shared/tools/slow-smoke does)")


def pytest_configure(config):
    if not config.getoption("--slow-host"):
        return
    os.sched_setaffinity(0, {0})  # inherited by every process the tests start
    from busy import busy_loop

    hog = busy_loop()
    os.sched_setaffinity(hog.pid, {0})
    atexit.register(hog.kill)
    config.stash[_HOG] = hog


def pytest_report_header(config):
    if config.getoption("--slow-host"):
        return "slow host: every process on CPU 0, beside a busy loop"
    return None


_HOG = pytest.StashKey[subprocess.Popen]()

TIERS = ("sitl", "browser", "docker", "slow")
"""The markers that keep a test out of the fast loop (pyproject.toml; docs/architecture.md)."""
SYSTEM = Path(__file__).resolve().parent / "system"


def pytest_collection_modifyitems(config, items):
    """A test under tests/system/ (real processes, browsers, docker) without a tier marker would run in the fast
    loop: refused at collection, naming it."""
    untiered = [i.nodeid for i in items if SYSTEM in Path(str(i.path)).resolve().parents
                and not any(i.get_closest_marker(m) for m in TIERS)]
    if untiered:
        raise pytest.UsageError(f"tests/system/ tests need one of the markers {', '.join(TIERS)}: "
                                + ", ".join(untiered[:5]))


@pytest.fixture(scope="session")
def naca():
    return get_airframe("xwing-naca0015")


@pytest.fixture(scope="session")
def ag25():
    return get_airframe("xwing-ag25")


@pytest.fixture(scope="session")
def quad():
    return get_airframe("quad")


@pytest.fixture(scope="module")
def browser():
    """Debian's chromium through playwright (tests/browser_kit.py: its flags), one per test module."""
    from browser_kit import CHROMIUM, CHROMIUM_ARGS
    from playwright.sync_api import sync_playwright

    with sync_playwright() as p:
        b = p.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
        try:
            yield b
        finally:
            b.close()
