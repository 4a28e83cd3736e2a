"""Child processes of a launch: DDS domains (a free ``ROS_DOMAIN_ID`` per run, leased), the
environment and command line of each node, SCHED_FIFO and niceness, children that die with the
launcher (``PR_SET_PDEATHSIG``, and ``PTMPC_PARENT_PID`` for their own watch), and stopping a
process group in order (the recorder last, so its bag is closed).
"""

from __future__ import annotations

import ctypes
import fcntl
import os
import signal
import socket
import subprocess
import sys
import tempfile
import time
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ..config import ConfigError, default_config_dir
from ..ros.interface import PARENT_PID_ENV

DOMAIN_RANGE = (1, 101)


GRACE_SECONDS = 10.0


#: nodes that only observe the loop run at this nice value, so that on a loaded machine the
#: plant -> classifier -> controller chain gets a core first. Why: on 2 cores the recorder (~10
#: messages per control step, ~0.5 ms CPU) competed with the chain for the same cores; measured
#: on the lockstep aggressive lap, 2.58 -> 2.05 ms wall per step (median). Its readers keep
#: DATA_DEPTH samples and the writers' heartbeat repairs anything it misses, so it loses nothing
#: by running behind for a moment (messages_lost stays {}).
OBSERVER_NICENESS = {"bag_recorder": 10, "foxglove_live": 10}


DEFAULT_RT_PRIORITY = 20


def _ports_free(domain: int, participants: int = 10) -> bool:
    for i in range(participants):
        port = 7410 + 250 * domain + 2 * i
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            try:
                s.bind(("0.0.0.0", port))
            except OSError:
                return False
    return True


class DomainLease:
    """A ROS domain id held (via ``flock``) until :meth:`release`."""

    def __init__(self, domain_id: int, lock_file=None):
        self.domain_id = domain_id
        self._lock = lock_file

    def release(self) -> None:
        if self._lock is not None:
            self._lock.close()
            self._lock = None


def domain_lock_path(domain_id: int) -> Path:
    """The lock file of one domain id: whoever holds its ``flock`` runs the only stack in that domain."""
    return Path(tempfile.gettempdir()) / f"ptmpc_domain_{domain_id}.lock"


def try_claim_domain(domain_id: int) -> DomainLease | None:
    """The domain's lock (this process's pid written in it), or None when another process holds
    it. A file left by a dead launcher is no claim: the kernel drops a dead process's ``flock``."""
    # "a": never truncate before the lock is ours - the file names the holder
    f = open(domain_lock_path(domain_id), "a+")  # noqa: SIM115 - held for the lease's life
    try:
        fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        f.close()
        return None
    f.truncate(0)
    f.write(f"{os.getpid()}\n")
    f.flush()
    return DomainLease(domain_id, f)


def domain_holder(domain_id: int) -> str:
    """Who holds a domain's lock, from its file: ``pid N`` (or ``an unknown process``)."""
    try:
        pid = domain_lock_path(domain_id).read_text().split()[0]
    except (OSError, IndexError):
        return "an unknown process"
    return f"pid {pid}" if pid.isdigit() else "an unknown process"


def claim_domain(domain_id: int) -> DomainLease:
    """``--domain-id D``: the domain's lock, or ConfigError naming the launch that holds it (one
    run per domain: two stacks in one domain answer each other's services and commands)."""
    lease = try_claim_domain(domain_id)
    if lease is None:
        raise ConfigError(f"--domain-id {domain_id}: ROS domain {domain_id} is taken by another ptmpc "
                          f"launch ({domain_holder(domain_id)}, lock {domain_lock_path(domain_id)}); "
                          "one run per domain - pass another --domain-id, or none to get a free one")
    return lease


def pick_domain_id(lo: int = DOMAIN_RANGE[0], hi: int = DOMAIN_RANGE[1]) -> DomainLease:
    """A domain id in [lo, hi] no other ptmpc run holds and no DDS participant uses."""

    n = hi - lo + 1
    start = os.getpid() % n
    for i in range(n):
        d = lo + (start + i) % n
        lease = try_claim_domain(d)
        if lease is None:
            continue
        if not _ports_free(d):
            lease.release()
            continue
        return lease
    raise LaunchError(f"no free ROS domain id in {lo}..{hi}")


#: the Fast DDS profile of the launched stack (see the file for why)
FASTDDS_PROFILE = "dds/fastdds_launch.xml"


FASTDDS_PROFILE_ENV = "FASTRTPS_DEFAULT_PROFILES_FILE"


def fastdds_profile() -> str | None:
    """The shipped discovery profile, unless the environment already names one."""
    if os.environ.get(FASTDDS_PROFILE_ENV):
        return os.environ[FASTDDS_PROFILE_ENV]
    path = default_config_dir() / FASTDDS_PROFILE
    return str(path) if path.is_file() else None


def child_env(domain_id: int) -> dict[str, str]:
    env = dict(os.environ)
    profile = fastdds_profile()
    if profile:
        env[FASTDDS_PROFILE_ENV] = profile
    env["ROS_DOMAIN_ID"] = str(domain_id)
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    env["PYTHONUNBUFFERED"] = "1"
    env[PARENT_PID_ENV] = str(os.getpid())  # the nodes shut down when this process is gone
    env.setdefault("RCUTILS_COLORIZED_OUTPUT", "0")
    root = str(Path(__file__).resolve().parents[2])  # the checkout holding path_tracking_mpc/
    if (Path(root) / "sim_plant").is_dir():  # running from a source tree
        env["PYTHONPATH"] = root + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    return env


#: nodes started with use_sim_time false: the plant publishes /clock (it would wake for its own
#: clock every step); the classifier and the controller never read the ROS clock - they stamp
#: every output with the measurement's stamp, use steady timers, and stamp /diagnostics with
#: the last measurement's sim time - so a /clock subscription would only add a wake-up per step
#: on the loop's path (measured: ~0.1 ms of CPU per step and node). rcutils stamps log lines
#: with the wall clock either way. ``-p use_sim_time:=true`` on them changes no result.
OWN_TIME_NODES = ("plant_simulator", "condition_classifier", "mpc_controller")


def _params_file_args(module: str, params_file) -> list[str]:
    cmd = [sys.executable, "-m", module, "--ros-args"]
    if params_file is None:
        files = []
    elif isinstance(params_file, (list, tuple)):
        files = list(params_file)
    else:
        files = [params_file]
    for f in files:
        cmd += ["--params-file", str(f)]
    return cmd


def node_command(module: str, name: str, params_file, extra: list[str] = (),
                 remaps: list[str] = (), namespace: str = "/", sim_time: bool | None = None) -> list[str]:
    """``python -m module --ros-args --params-file F -p use_sim_time:=true -r __node:=name ...``
    (``params_file``: a path, a list of paths - later files win - or None); use_sim_time is
    false for :data:`OWN_TIME_NODES` (unless ``sim_time`` says); a ``namespace`` other than ``/``
    adds ``-r __ns:=NAMESPACE``."""
    cmd = _params_file_args(module, params_file)
    if sim_time is None:
        sim_time = name not in OWN_TIME_NODES
    cmd += ["-p", f"use_sim_time:={'true' if sim_time else 'false'}", "-r", f"__node:={name}"]
    cmd += namespace_args(namespace)
    for item in extra:
        cmd += ["-p", item]
    for item in remaps:
        cmd += ["-r", item]
    return cmd


def namespace_args(namespace: str) -> list[str]:
    """``-r __ns:=NAMESPACE`` (nothing for ``/``): every name of the node resolves under it."""
    return [] if namespace == "/" else ["-r", f"__ns:={namespace}"]


#: ``--compose``: the loop chain's nodes in one process (:mod:`path_tracking_mpc.nodes.loop_container`)
CONTAINER = ("loop_container", "path_tracking_mpc.nodes.loop_container")


def container_command(params_file, extra: Mapping[str, list[str]], namespace: str = "/") -> list[str]:
    """The ``loop_container`` command: the same parameter file, each node's own ``-p`` items as
    ``-p NODE:NAME:=VALUE`` (no ``__node`` remap: it would rename all three; ``__ns`` moves all
    three, as wanted), use_sim_time false (all of :data:`LOOP_CHAIN` are :data:`OWN_TIME_NODES`)."""
    cmd = _params_file_args(CONTAINER[1], params_file) + ["-p", "use_sim_time:=false"]
    cmd += namespace_args(namespace)
    for name in LOOP_CHAIN:
        for item in extra.get(name, ()):
            cmd += ["-p", f"{name}:{item}"]
    return cmd


def set_fifo(pid: int, priority: int) -> str:
    """Put every thread of process ``pid`` under SCHED_FIFO ``priority`` (threads it starts later
    inherit it); what was applied, or why not (no CAP_SYS_NICE, no RT budget in the container,
    not Linux): the run then goes on at SCHED_OTHER."""
    try:
        tids = [int(t) for t in os.listdir(f"/proc/{pid}/task")]
    except OSError:
        tids = [pid]
    try:
        for tid in tids:
            os.sched_setscheduler(tid, os.SCHED_FIFO, os.sched_param(priority))
    except (OSError, AttributeError) as exc:
        return f"SCHED_OTHER (SCHED_FIFO {priority} refused: {exc})"
    return f"SCHED_FIFO {priority}"


#: prctl(2) option: the signal this process gets when its parent dies (linux/prctl.h)
PR_SET_PDEATHSIG = 1
#: loaded here, in the launcher: a child between fork and exec must not dlopen
_LIBC = ctypes.CDLL(None, use_errno=True) if sys.platform.startswith("linux") else None


def die_with_parent() -> None:
    """In a child, before exec: SIGTERM when the launcher dies, even by SIGKILL (Linux; the node
    then shuts down as on any SIGTERM, the recorder closing its bag). A launcher that died
    before this call is caught by the node's own :func:`~path_tracking_mpc.ros.node.parent_watch`."""
    if _LIBC is not None:
        _LIBC.prctl(PR_SET_PDEATHSIG, signal.SIGTERM, 0, 0, 0)


@dataclass
class Child:
    name: str
    cmd: list[str]
    log_path: Path
    proc: subprocess.Popen | None = None
    niceness: int = 0
    rt_priority: int = 0          # > 0: SCHED_FIFO at this priority, if the OS allows it
    scheduling: str = "SCHED_OTHER"   # what was applied (run.json "scheduling")
    _log: Any = None

    def start(self, env: Mapping[str, str], cwd: Path) -> None:
        self._log = open(self.log_path, "wb")  # noqa: SIM115 - open for the child's lifetime
        self.proc = subprocess.Popen(self.cmd, stdout=self._log, stderr=subprocess.STDOUT,
                                     stdin=subprocess.DEVNULL, env=dict(env), cwd=str(cwd),
                                     start_new_session=True, preexec_fn=die_with_parent)
        if self.niceness:
            try:  # lowering one's own child's priority needs no privilege
                os.setpriority(os.PRIO_PROCESS, self.proc.pid, self.niceness)
            except OSError:
                pass  # the run works the same, only with less headroom
            else:
                self.scheduling = f"SCHED_OTHER nice {self.niceness}"

    def enter_realtime(self) -> None:
        """SCHED_FIFO once the node is built and connected: its start-up (imports, the solved
        profile, discovery: ~1 s of CPU) stays at SCHED_OTHER, out of the other nodes' way."""
        if self.rt_priority > 0 and self.proc is not None and self.proc.poll() is None:
            self.scheduling = set_fifo(self.proc.pid, self.rt_priority)

    def poll(self) -> int | None:
        return None if self.proc is None else self.proc.poll()

    def tail(self, lines: int = 15) -> str:
        try:
            text = self.log_path.read_text(errors="replace")
        except OSError:
            return ""
        return "\n".join(text.rstrip().splitlines()[-lines:])

    def close_log(self) -> None:
        if self._log is not None:
            self._log.close()
            self._log = None


#: stopped last, after every node that publishes what it records has exited
LAST_TO_STOP = ("bag_recorder",)


def stop_children(children: list[Child], grace: float = GRACE_SECONDS) -> dict[str, int | None]:
    """Stop every node: first all but the recorder, then the recorder, so it records everything
    the others published (measured: stopped all at once, a SIGINT mid-run left the last
    measurement's imu, steering and utilization out of the bag). Each group gets SIGINT, then
    SIGTERM, then SIGKILL; returns the exit codes."""
    first = [c for c in children if c.name not in LAST_TO_STOP]
    last = [c for c in children if c.name in LAST_TO_STOP]
    for group in (first, last):
        _stop_group(group, grace)
    for c in children:
        c.close_log()
    return {c.name: c.poll() for c in children}


def _stop_group(children: list[Child], grace: float) -> None:
    # a child never started (a launch refused before its start) has nothing to stop
    alive = [c for c in children if c.proc is not None and c.poll() is None]
    for sig, wait in ((signal.SIGINT, grace), (signal.SIGTERM, 5.0), (signal.SIGKILL, 5.0)):
        for c in alive:
            try:
                c.proc.send_signal(sig)
            except ProcessLookupError:
                pass
        deadline = time.monotonic() + wait
        while alive and time.monotonic() < deadline:
            alive = [c for c in alive if c.poll() is None]
            time.sleep(0.05)
        if not alive:
            break


#: the control loop's chain.  With ``--realtime`` these run under SCHED_FIFO at
#: ``LaunchOptions.rt_priority`` (where the OS allows it), like a ROS 2 real-time executor
#: under ``chrt``.  Why: a 0.3 ms step misses its 20 ms period only when a process of the chain
#: is not running; at SCHED_OTHER any busy process on the 2 cores (a compiler, a test run, the
#: recorder flushing) can hold it off for tens of ms.  Threads created later (rclpy, Fast DDS)
#: inherit the policy.  The kernel's RT throttling (sched_rt_runtime_us) keeps a runaway node
#: from locking the machine.
LOOP_CHAIN = ("plant_simulator", "condition_classifier", "mpc_controller")


class LaunchError(RuntimeError):
    """The run could not be carried out (a node died, the graph never connected)."""
