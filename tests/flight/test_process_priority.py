"""A vehicle process's CPU priority (flight/process.py raise_priority), in real child processes: high lowers
the nice value to PRIORITY_NICE and, for a session leader, its scheduling group's too; normal leaves both;
without the privilege to lower it the process says so and runs on at its own priority."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

from flight.process import PRIORITY_NICE

CHILD = """
import json, os
from flight.process import LinkSettings, raise_priority
if {user!r} is not None:
    os.setuid({user!r})  # after the imports: the interpreter and the tree stay readable
said = raise_priority(LinkSettings(priority={priority!r}), "flight")
words = open("/proc/self/autogroup").read().split() if os.path.exists("/proc/self/autogroup") else []
group = words[-1] if words else None  # empty in a session that never got an autogroup (a container's first)
print(json.dumps({{"said": said, "nice": os.getpriority(os.PRIO_PROCESS, 0), "group": group}}))
"""

root = pytest.mark.skipif(os.geteuid() != 0, reason="lowering a nice value needs root; CI runs as root")


def _own_group() -> str | None:
    """This test's own scheduling group's nice, read as the child reads its own: None where the file is empty
    (the kernel prints nothing for a session that has no autogroup of its own, e.g. a container's first
    session, where CI runs) or absent."""
    try:
        with open("/proc/self/autogroup") as f:
            words = f.read().split()
    except OSError:
        return None
    return words[-1] if words else None


def _child(priority: str, session: bool = True, user: int | None = None) -> dict:
    out = subprocess.run([sys.executable, "-c", CHILD.format(priority=priority, user=user)], capture_output=True,
                         text=True, timeout=60, start_new_session=session, check=True)
    return json.loads(out.stdout)


@root
def test_high_lowers_the_nice_value_and_the_sessions_group():
    r = _child("high")
    assert r["nice"] == PRIORITY_NICE, r
    assert r["group"] == str(PRIORITY_NICE), r
    assert f"nice {PRIORITY_NICE}" in r["said"] and "scheduling group too" in r["said"], r


@root
def test_a_process_that_leads_no_session_leaves_its_shells_group_alone():
    r = _child("high", session=False)
    assert r["nice"] == PRIORITY_NICE, r
    assert r["group"] == _own_group(), r  # the session it shares (this test's) keeps its group's nice
    assert "scheduling group" not in r["said"], r


def test_normal_changes_nothing():
    r = _child("normal")
    assert r["nice"] == 0 and r["group"] == "0", r  # a new session's own group, untouched
    assert r["said"] == "xwing flight: priority normal", r


@root
def test_without_the_privilege_it_says_so_and_runs_on():
    r = _child("high", user=65534)  # nobody: no CAP_SYS_NICE, RLIMIT_NICE 0
    assert r["nice"] == 0, r
    assert "priority high refused" in r["said"] and "running at normal priority" in r["said"], r
