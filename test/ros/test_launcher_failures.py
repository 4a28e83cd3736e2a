"""The launcher's ends that are not a lap (issue 22, items 4 and 5), without DDS: its children die
with it, a recorder that could not write is named with its reason, run.json is whole or absent."""

from __future__ import annotations

import errno
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from path_tracking_mpc.ros import interface as iface
from path_tracking_mpc.ros.node import PARENT_PID_ENV, parent_watch, proc_stat
from path_tracking_mpc.stack import launcher
from path_tracking_mpc.stack.processes import Child

#: a launcher stand-in: starts one child (the code argv[2]) the way Child.start does (argv[3] "1"),
#: or without the death signal ("0"), from a process with argv[4] extra threads; prints its pid and
#: waits to be killed. With many threads, SIGKILLed, it hands its child from dying thread to dying
#: thread, each time with PR_SET_PDEATHSIG's SIGTERM (a burst: measured 7 in 5 ms)
LAUNCHER = r"""
import os, subprocess, sys, threading, time
from path_tracking_mpc.ros.node import PARENT_PID_ENV
from path_tracking_mpc.stack.processes import die_with_parent
for _ in range(int(sys.argv[4])):
    threading.Thread(target=time.sleep, args=(120,), daemon=True).start()
log = open(sys.argv[1], "w")
p = subprocess.Popen([sys.executable, "-c", sys.argv[2]], stdout=log, stderr=subprocess.STDOUT,
                     start_new_session=True, preexec_fn=die_with_parent if sys.argv[3] == "1" else None,
                     env=dict(os.environ, **{PARENT_PID_ENV: str(os.getpid())}))
print(p.pid, flush=True)
time.sleep(120)
"""

#: a child that says when SIGTERM came
SIGTERM_CHILD = ("import signal, sys, time\n"
                 "signal.signal(signal.SIGTERM, lambda *a: (print('SIGTERM', flush=True), sys.exit(0)))\n"
                 "print('ready', flush=True)\n"
                 "time.sleep(120)\n")


def _alive(pid: int) -> bool:
    fields = proc_stat(pid)
    return fields is not None and fields[0] != "Z"


def _launcher_sigkilled(log: Path, code: str, with_signal: bool, threads: int,
                        wait_s: float) -> tuple[bool, str]:
    """Start ``code`` under :data:`LAUNCHER`, SIGKILL the launcher once the child is ready:
    (the child still alive ``wait_s`` later, then killed; what the child printed)."""
    middle = subprocess.Popen([sys.executable, "-c", LAUNCHER, str(log), code, "1" if with_signal else "0",
                               str(threads)], stdout=subprocess.PIPE, text=True)
    child = int(middle.stdout.readline())
    t_end = time.monotonic() + 60.0
    while "ready" not in (log.read_text() if log.exists() else "") and time.monotonic() < t_end:
        time.sleep(0.02)
    middle.kill()
    middle.wait()
    t_end = time.monotonic() + wait_s      # a bound on the wait, not a timed assertion
    while _alive(child) and time.monotonic() < t_end:
        time.sleep(0.02)
    alive = _alive(child)
    if alive:
        os.kill(child, signal.SIGKILL)
    return alive, log.read_text()


def _orphan_after_launcher_sigkill(tmp_path: Path, with_signal: bool, wait_s: float) -> tuple[bool, str]:
    """(the child still alive after its launcher's SIGKILL, what the child printed)."""
    return _launcher_sigkilled(tmp_path / f"child_{with_signal}.txt", SIGTERM_CHILD, with_signal, 0, wait_s)


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="PR_SET_PDEATHSIG is Linux's")
def test_a_child_gets_sigterm_when_its_launcher_is_sigkilled(tmp_path):
    alive, said = _orphan_after_launcher_sigkill(tmp_path, with_signal=True, wait_s=10.0)
    assert not alive and "SIGTERM" in said        # a clean shutdown, by its own handler
    alive, said = _orphan_after_launcher_sigkill(tmp_path, with_signal=False, wait_s=1.0)
    assert alive and "SIGTERM" not in said        # the orphan the death signal prevents


def test_parent_watch_sees_the_launcher_go(monkeypatch):
    monkeypatch.delenv(PARENT_PID_ENV, raising=False)
    assert parent_watch()() is False              # not started by a launcher: never
    monkeypatch.setenv(PARENT_PID_ENV, str(os.getppid()))
    assert parent_watch()() is False              # the launcher is the parent
    monkeypatch.setenv(PARENT_PID_ENV, str(os.getppid() + 1_000_000))
    assert parent_watch()() is True               # re-parented: the launcher is gone


#: a node whose main thread never looks again (stuck in C with SIGTERM ignored), guarded
STUCK = r"""
import ctypes, signal
from path_tracking_mpc.ros.node import exit_after_timeout, guard_launcher, parent_watch
signal.signal(signal.SIGTERM, signal.SIG_IGN)
def on_gone():
    print('gone', flush=True)
    exit_after_timeout(0.5)
guard_launcher(parent_watch(), on_gone)
ctypes.CDLL(None).sleep(60)
"""


def _orphaned(code: str, what: str) -> subprocess.CompletedProcess:
    """Run ``code`` as a node whose launcher is gone (its PTMPC_PARENT_PID is not its parent); a
    process still alive after 30 s fails the test with ``what``."""
    env = dict(os.environ, **{PARENT_PID_ENV: str(os.getpid() + 1_000_000)})
    try:
        return subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True,
                              timeout=30)
    except subprocess.TimeoutExpired:
        pytest.fail(f"{what} (still alive after 30 s)")


def test_a_stuck_node_still_exits_once_its_launcher_is_gone(tmp_path):
    done = _orphaned(STUCK, "the guarded node outlived its launcher")
    assert done.stdout.strip() == "gone"
    assert done.returncode == 1 and "Thread" in done.stderr   # faulthandler's exit, tracebacks logged


#: a node that finishes, then hangs after the interpreter's finalization (a C exit handler that
#: never returns, as a DDS static destructor can): faulthandler is disarmed by then
HANGS_AFTER_FINALIZATION = r"""
import ctypes, threading
from path_tracking_mpc.ros.node import exit_after_timeout, guard_launcher, parent_watch
libc = ctypes.CDLL(None)
libc.__cxa_atexit(ctypes.cast(libc.pause, ctypes.c_void_p), None, None)
gone = threading.Event()
def on_gone():
    exit_after_timeout(0.5)
    gone.set()
guard_launcher(parent_watch(), on_gone)
gone.wait(10)
print('finishing', flush=True)
"""


def test_a_node_that_hangs_after_finalization_still_exits():
    done = _orphaned(HANGS_AFTER_FINALIZATION, "the node hung after finalization")
    assert done.stdout.strip() == "finishing"
    assert done.returncode == -signal.SIGALRM, (done.returncode, done.stderr)


#: the same, with SIGALRM ignored behind Python's back (libc's signal(), SIG_IGN), and a guard
#: that never arms a bound (as when it cannot get the GIL): only the reaper, armed at start, ends it
HANGS_DEAF = r"""
import ctypes, signal, threading
from path_tracking_mpc.ros.node import guard_launcher, parent_watch, start_reaper
libc = ctypes.CDLL(None)
libc.signal(signal.SIGALRM, ctypes.c_void_p(1))
libc.__cxa_atexit(ctypes.cast(libc.pause, ctypes.c_void_p), None, None)
print('reaper started' if start_reaper(0.5) else 'no reaper', flush=True)
gone = threading.Event()
guard_launcher(parent_watch(), gone.set)
gone.wait(10)
print('finishing', flush=True)
"""


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="/proc is Linux's")
def test_a_node_deaf_to_its_alarm_is_killed_from_outside():
    """Not its own process group (a child of this test): the reaper takes the pid alone."""
    done = _orphaned(HANGS_DEAF, "the node outlived its launcher with its alarm ignored")
    assert done.stdout.split() == ["reaper", "started", "finishing"], done.stdout
    assert done.returncode == -signal.SIGKILL, (done.returncode, done.stderr)


#: a node whose launcher is alive: the reaper must leave it alone, and go when the node goes
LAUNCHER_ALIVE = r"""
import os, sys, time
from path_tracking_mpc.ros.node import start_reaper
print('reaper started' if start_reaper(0.0, check_s=0.05) else 'no reaper', flush=True)
time.sleep(3.0)   # past the 2 s a wrongly armed reaper would wait
print(os.getpid(), flush=True)
"""


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="/proc is Linux's")
def test_the_reaper_spares_a_node_whose_launcher_lives_and_leaves_with_it():
    env = dict(os.environ, **{PARENT_PID_ENV: str(os.getpid())})
    done = subprocess.run([sys.executable, "-c", LAUNCHER_ALIVE], env=env, capture_output=True,
                          text=True, timeout=30)
    said = done.stdout.split()
    assert done.returncode == 0 and said[:2] == ["reaper", "started"], (done.returncode, done.stdout)
    node_pid = said[2]
    # no reaper of that node is left: each is a `python -S -c` whose first argument is the node's pid
    t_end = time.monotonic() + 5.0
    while time.monotonic() < t_end and _reapers_of(node_pid):
        time.sleep(0.05)
    assert not _reapers_of(node_pid)


def _reapers_of(pid: str) -> list[int]:
    found = []
    for d in Path("/proc").iterdir():
        try:
            args = (d / "cmdline").read_bytes().split(b"\0")
        except OSError:
            continue
        if b"-S" in args and pid.encode() in args[3:5]:
            found.append(int(d.name))
    return found


#: spin()'s stop request and signal handler in a process whose main thread is busy in Python (as
#: a controller computing its step) when the burst lands: each handler runs between its bytecodes
BUSY = r"""
import math, signal
from path_tracking_mpc.ros.node import stop_request
stop, signals, on_signal = stop_request()
signal.signal(signal.SIGTERM, on_signal)
print("ready", flush=True)
x = 0.0
while not stop.is_set():
    x += math.sin(x)
print("stopped after", len(signals), "SIGTERM", flush=True)
"""

#: the same through the whole spin() of an rclpy node
BUSY_NODE = r"""
import math, sys
from rclpy.node import Node
from path_tracking_mpc.ros.node import spin

class Busy(Node):
    def __init__(self):
        super().__init__("busy")
        self.create_timer(0.001, self.work)
        print("ready", flush=True)

    def work(self):
        x = 0.0
        for _ in range(20000):
            x += math.sin(x)

sys.exit(spin(Busy, "busy"))
"""


def _bursts(tmp_path: Path, code: str, runs: int, done: str) -> list[str]:
    """Start ``code`` under a 30-thread :data:`LAUNCHER` ``runs`` times, SIGKILL the launcher each
    time; what went wrong (a child alive 4 s later, or whose log lacks ``done``)."""
    problems = []
    for i in range(runs):
        # 4 s: a bound on the wait (the forced exit is at 6 s)
        alive, said = _launcher_sigkilled(tmp_path / f"burst_{i}.log", code, True, 30, 4.0)
        if alive:
            problems.append(f"run {i}: still alive 4 s after the launcher's SIGKILL")
        if done not in said or "Timeout" in said or "Traceback" in said:
            problems.append(f"run {i}: {said[-600:]!r}")
    return problems


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="PR_SET_PDEATHSIG is Linux's")
def test_a_burst_of_sigterms_from_a_dying_launcher_stops_a_node_cleanly(tmp_path):
    """The stop request a signal handler sets takes no lock: with threading.Event's, a handler
    entered while another held it waited forever (and the guard thread with it), until the 6 s
    bound killed the node with tracebacks (a CI run's controller; 5 of 15 children of this test)."""
    assert not _bursts(tmp_path, BUSY, 15, "stopped after")
    assert not _bursts(tmp_path, BUSY_NODE, 3, "the launcher is gone")


class _Exited:
    def __init__(self, code: int):
        self.code = code

    def poll(self) -> int:
        return self.code


def _recorder(tmp_path: Path, code: int, log: str) -> Child:
    path = tmp_path / "bag_recorder.log"
    path.write_text(log)
    return Child("bag_recorder", [], path, proc=_Exited(code))


def test_a_recorder_that_could_not_write_fails_the_run_with_its_reason(tmp_path):
    log = ("[INFO] [1.0] [bag_recorder]: subscribed /clock\n"
           f"bag_recorder: {iface.RECORDER_WRITE_FAILED}No space left on device\n")
    status, failed, _, _ = launcher._died(_recorder(tmp_path, iface.RECORDER_WRITE_FAILED_EXIT, log))
    assert status == "failed: recorder: No space left on device" and failed == "bag_recorder"
    # a disk too full for the log line: still a write error, never a plain death
    status, _, _, _ = launcher._died(_recorder(tmp_path, iface.RECORDER_WRITE_FAILED_EXIT, ""))
    assert status.startswith("failed: recorder: write error")
    status, _, _, _ = launcher._died(_recorder(tmp_path, 1, log))
    assert status == "node 'bag_recorder' died with exit code 1"


def test_run_json_is_whole_or_not_written(tmp_path, monkeypatch, capsys):
    run = {"status": "finished:completed", "completed": True}
    assert launcher._write_run_json(tmp_path, run)
    assert json.loads((tmp_path / "run.json").read_text()) == run

    def full_disk(*args, **kwargs):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr(os, "replace", full_disk)
    assert not launcher._write_run_json(tmp_path, {"status": "failed: recorder: x", "completed": False})
    assert json.loads((tmp_path / "run.json").read_text()) == run   # the old one, whole
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run.json"]  # no temporary file left
    assert "cannot write" in capsys.readouterr().err
