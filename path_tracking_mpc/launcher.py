"""``ptmpc launch``: run one scenario on the DDS stack, one OS process per node (``--compose``:
the loop's three nodes in one, :mod:`path_tracking_mpc.nodes.loop_container`), and score it.

There is no ``ros2 launch`` here (no ``launch`` package on PyPI wheels), so this module is the
launcher. For ``ptmpc launch --scenario S --controller C [--plant P] [--track F --window S0 S1]
[--realtime] --out DIR [--timeout T]`` it

1. resolves the parameters (:func:`~path_tracking_mpc.config.load_scenario_params` + the
   controller/plant/track overrides, ``scenario.track_file`` made absolute) and writes ONE merged
   parameter file ``DIR/params.yaml`` that every node reads;
2. picks a free ROS_DOMAIN_ID in 1..101 (:func:`pick_domain_id`: starting at ``pid % 101``, the
   first domain whose lock file ``$TMPDIR/ptmpc_domain_<id>.lock`` it can ``flock`` and whose
   first Fast DDS participant ports ``7410 + 250 id + 2 i`` (i < 10) are free), and sets
   ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` for the children, so parallel runs never talk to
   each other (``--domain-id`` forces one);
3. starts each node exactly as ``ros2 run`` would - ``python -m <module> --ros-args --params-file
   DIR/params.yaml -p use_sim_time:=true -r __node:=<name>`` (``false`` for
   :data:`OWN_TIME_NODES`) - plus the ``bag_recorder``
   (DIR/bag, every topic of :data:`~path_tracking_mpc.ros_io.TOPIC_TYPES`); stdout and stderr of
   each go to ``DIR/logs/<node>.log``;
4. waits until the graph is connected (the recorder subscribed to every topic, classifier and
   controller to the sensor and planning topics, the plant to the command, /plant/start ready)
   and calls ``/plant/start``; the nodes' ``min_subscribers`` make sure no publisher sends
   before the recorder (and the other readers) matched;
5. shows progress (time or station, from the plant's 1 Hz /plant/timing) until /plant/status says
   ``finished:<reason>`` or ``--timeout`` wall seconds pass; stops every process (SIGINT, then
   SIGTERM and SIGKILL after a grace period);
6. writes ``DIR/metrics.json`` computed FROM THE BAG (:mod:`path_tracking_mpc.analysis`) in the
   schema of the in-process experiment for one run, and ``DIR/run.json`` (timings, domain, topic
   counts).

Exit status: 0 completed, 1 incomplete run (timeout, deviation) or a node process died (its name
and the last lines of its log are printed), 2 bad input.
"""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import tempfile
import time
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from . import ros_io
from .config import (
    ConfigError,
    default_config_dir,
    load_scenario_params,
    to_param_file_text,
)

DOMAIN_RANGE = (1, 101)
GRACE_SECONDS = 10.0

#: (node name, module) in start order; the recorder first so it is up early
NODES = (
    ("bag_recorder", "path_tracking_mpc.nodes.bag_recorder"),
    ("path_publisher", "path_tracking_mpc.nodes.path_publisher"),
    ("condition_classifier", "path_tracking_mpc.nodes.condition_classifier"),
    ("mpc_controller", "path_tracking_mpc.nodes.mpc_controller"),
    ("plant_simulator", "sim_plant.plant_node"),
)


#: nodes that only observe the loop run at this nice value, so that on a loaded machine the
#: plant -> classifier -> controller chain gets a core first. Why: on 2 cores the recorder (~10
#: messages per control step, ~0.5 ms CPU) competed with the chain for the same cores; measured
#: on the lockstep aggressive lap, 2.58 -> 2.05 ms wall per step (median). Its readers keep
#: DATA_DEPTH samples and the writers' heartbeat repairs anything it misses, so it loses nothing
#: by running behind for a moment (messages_lost stays {}).
OBSERVER_NICENESS = {"bag_recorder": 10, "foxglove_live": 10}

#: the control loop's chain.  With ``--realtime`` these run under SCHED_FIFO at
#: ``LaunchOptions.rt_priority`` (where the OS allows it), like a ROS 2 real-time executor
#: under ``chrt``.  Why: a 0.3 ms step misses its 20 ms period only when a process of the chain
#: is not running; at SCHED_OTHER any busy process on the 2 cores (a compiler, a test run, the
#: recorder flushing) can hold it off for tens of ms.  Threads created later (rclpy, Fast DDS)
#: inherit the policy.  The kernel's RT throttling (sched_rt_runtime_us) keeps a runaway node
#: from locking the machine.
LOOP_CHAIN = ("plant_simulator", "condition_classifier", "mpc_controller")
DEFAULT_RT_PRIORITY = 20


class LaunchError(RuntimeError):
    """The run could not be carried out (a node died, the graph never connected)."""


# --- parameters --------------------------------------------------------------------------------

def resolve_params(scenario: str, controller: str | None = None, plant: str | None = None,
                   track: str | None = None, window: tuple[float, float] | None = None,
                   overrides: Mapping[str, Any] | None = None, laps: int | None = None):
    """The merged, validated parameters of one run (a Params: track file absolute)."""
    from .experiments import track_overrides

    o: dict[str, Any] = dict(track_overrides(track, window, laps))
    if controller is not None:
        o["mpc.mode"] = controller
    if plant is not None:
        o["plant.model"] = plant
    o.update(overrides or {})
    return load_scenario_params(scenario, o)


def write_params_file(params: Mapping[str, Any], path: Path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("# Merged parameters of one ptmpc launch run (every node reads this file).\n"
                    + to_param_file_text(params))
    return path


# --- domain ids ----------------------------------------------------------------------------------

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


def pick_domain_id(lo: int = DOMAIN_RANGE[0], hi: int = DOMAIN_RANGE[1]) -> DomainLease:
    """A domain id in [lo, hi] no other ptmpc run holds and no DDS participant uses."""
    import fcntl

    n = hi - lo + 1
    start = os.getpid() % n
    for i in range(n):
        d = lo + (start + i) % n
        f = open(Path(tempfile.gettempdir()) / f"ptmpc_domain_{d}.lock", "w")  # noqa: SIM115 - held
        try:
            fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            f.close()
            continue
        if not _ports_free(d):
            f.close()
            continue
        return DomainLease(d, f)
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
    env.setdefault("RCUTILS_COLORIZED_OUTPUT", "0")
    root = str(Path(__file__).resolve().parents[1])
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
                 remaps: list[str] = ()) -> list[str]:
    """``python -m module --ros-args --params-file F -p use_sim_time:=true -r __node:=name ...``
    (``params_file``: a path, a list of paths - later files win - or None); use_sim_time is
    false for :data:`OWN_TIME_NODES`."""
    cmd = _params_file_args(module, params_file)
    sim_time = "false" if name in OWN_TIME_NODES else "true"
    cmd += ["-p", f"use_sim_time:={sim_time}", "-r", f"__node:={name}"]
    for item in extra:
        cmd += ["-p", item]
    for item in remaps:
        cmd += ["-r", item]
    return cmd


#: ``--compose``: the loop chain's nodes in one process (:mod:`path_tracking_mpc.nodes.loop_container`)
CONTAINER = ("loop_container", "path_tracking_mpc.nodes.loop_container")


def container_command(params_file, extra: Mapping[str, list[str]]) -> list[str]:
    """The ``loop_container`` command: the same parameter file, each node's own ``-p`` items as
    ``-p NODE:NAME:=VALUE`` (no ``__node`` remap: it would rename all three), use_sim_time false
    (all of :data:`LOOP_CHAIN` are :data:`OWN_TIME_NODES`)."""
    cmd = _params_file_args(CONTAINER[1], params_file) + ["-p", "use_sim_time:=false"]
    for name in LOOP_CHAIN:
        for item in extra.get(name, ()):
            cmd += ["-p", f"{name}:{item}"]
    return cmd


# --- processes -----------------------------------------------------------------------------------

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
                                     start_new_session=True)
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
    alive = [c for c in children if c.poll() is None]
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


# --- the run -------------------------------------------------------------------------------------

@dataclass
class LaunchOptions:
    scenario: str = "circle"
    controller: str | None = None
    plant: str | None = None
    track: str | None = None
    window: tuple[float, float] | None = None
    laps: int | None = None               # a closed circuit driven this many times (scenario.closed)
    realtime: bool = False
    out: Path = Path("runs/launch")
    timeout: float | None = None          # wall seconds for the run (after start)
    startup_timeout: float = 120.0        # wall seconds for the graph to connect
    stall_timeout: float = 5.0            # lockstep: wall seconds without a new control step
    overrides: dict = field(default_factory=dict)
    domain_id: int | None = None
    progress: bool = True
    foxglove_port: int | None = None        # serve the run live over Foxglove WebSocket (foxglove_live)
    foxglove_host: str = "127.0.0.1"
    link_drop: float = 0.0                # fault test: drop this share of the loop's messages
    link_delay: float = 0.0               # fault test: hold each of them this many wall seconds
    link_seed: int = 0
    node_params: dict = field(default_factory=dict)   # node name -> ["name:=value", ...] (-p)
    rt_priority: int = DEFAULT_RT_PRIORITY  # --realtime: SCHED_FIFO priority of LOOP_CHAIN; 0 = off
    compose: bool = False                 # LOOP_CHAIN in one process (loop_container), not three

    @property
    def link(self) -> bool:
        return self.link_drop > 0.0 or self.link_delay > 0.0


@dataclass
class LaunchResult:
    exit_code: int
    status: str
    metrics: dict | None
    run: dict
    failed_node: str | None = None


def _recorder_topics() -> str:
    items = ", ".join(f"'{name}:{t}'" for name, t in ros_io.TOPIC_TYPES.items())
    return f"topics:=[{items}]"


#: the loop's hops a ``--link-drop/--link-delay`` run sends through ``link_relay``: what each
#: consumer reads of another node of the loop
LINKED_INPUTS = {
    "condition_classifier": (ros_io.TOPIC_ODOMETRY, ros_io.TOPIC_IMU, ros_io.TOPIC_STEERING),
    "mpc_controller": (ros_io.TOPIC_ODOMETRY, ros_io.TOPIC_IMU, ros_io.TOPIC_STEERING,
                       ros_io.TOPIC_CONDITION),
    "plant_simulator": (ros_io.TOPIC_COMMAND,),
}
LINK_PREFIX = "/link"


def _expected_subscriptions(mode: str, link: bool = False) -> dict[str, list[str]]:
    sensors = [ros_io.TOPIC_ODOMETRY, ros_io.TOPIC_IMU, ros_io.TOPIC_STEERING]
    ctrl = sensors + [ros_io.TOPIC_TRACK, ros_io.TOPIC_SPEED_PROFILE]
    if mode == "switched":
        ctrl.append(ros_io.TOPIC_CONDITION)
    expected = {
        "bag_recorder": list(ros_io.TOPIC_TYPES),
        "condition_classifier": sensors + [ros_io.TOPIC_TRACK],
        "mpc_controller": ctrl,
        "plant_simulator": [ros_io.TOPIC_COMMAND],
    }
    if link:
        linked = sorted({t for name, topics in LINKED_INPUTS.items() for t in topics
                         if t in expected[name]})
        for name, topics in LINKED_INPUTS.items():
            expected[name] = [LINK_PREFIX + t if t in topics else t for t in expected[name]]
        expected["link_relay"] = linked
    return expected


class _Progress:
    def __init__(self, total: float, unit: str, enabled: bool):
        self.bar = None
        self.value = 0.0
        if enabled:
            try:
                from tqdm import tqdm

                self.bar = tqdm(total=round(total, 2), unit=unit, file=sys.stderr, disable=None,
                                bar_format="{l_bar}{bar}| {n:.1f}/{total:.1f} {unit} [{elapsed}<{remaining}]")
            except ImportError:  # pragma: no cover
                self.bar = None

    def update(self, value: float) -> None:
        if self.bar is not None and value > self.value:
            self.bar.update(value - self.value)
        self.value = max(self.value, value)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()


def launch(opts: LaunchOptions) -> LaunchResult:
    """Run one scenario on the ROS stack (see the module docstring)."""
    from .scenario import Scenario

    if opts.compose and opts.link:
        raise ConfigError("--compose cannot go with --link-drop/--link-delay: the relay sits "
                          "between the loop's processes")
    out = Path(opts.out).resolve()
    bag_dir = out / "bag"
    if bag_dir.exists() and any(bag_dir.iterdir()):
        raise ConfigError(f"{bag_dir} already holds a bag; use a new --out directory")
    params = resolve_params(opts.scenario, opts.controller, opts.plant, opts.track, opts.window,
                            opts.overrides, opts.laps)
    scenario = Scenario.from_params(params)
    params_file = write_params_file(params, out / "params.yaml")
    (out / "logs").mkdir(parents=True, exist_ok=True)
    mode = params["mpc.mode"]
    sim_total = scenario.params.duration if scenario.params.duration > 0 else scenario.track.length
    timeout = opts.timeout if opts.timeout is not None else 120.0 + 20.0 * scenario.time_limit()

    lease = DomainLease(opts.domain_id) if opts.domain_id is not None else pick_domain_id()
    env = child_env(lease.domain_id)
    extra = {
        "bag_recorder": [f"output_dir:={bag_dir}", _recorder_topics(), "discovery_period:=0.1"],
        "path_publisher": [],
        "condition_classifier": [f"min_subscribers:={2 if mode == 'switched' else 1}"],
        "mpc_controller": ["min_subscribers:=2"],
        "plant_simulator": ["autostart:=false", "min_subscribers:=3",
                            f"lockstep:={'false' if opts.realtime else 'true'}"],
    }
    nodes = list(NODES)
    remaps: dict[str, list[str]] = {}
    if opts.link:
        # the loop's hops through a lossy, slow relay; the recorder keeps what was published
        linked = _expected_subscriptions(mode, link=True)["link_relay"]
        nodes.insert(1, ("link_relay", "path_tracking_mpc.nodes.link_relay"))
        specs = [f"{t}:{ros_io.TOPIC_TYPES[t]}" for t in linked]
        extra["link_relay"] = [f"topics:={specs}", f"prefix:={LINK_PREFIX}", f"drop:={float(opts.link_drop)}",
                               f"delay:={float(opts.link_delay)}", f"seed:={int(opts.link_seed)}"]
        for name, topics in LINKED_INPUTS.items():
            remaps[name] = [f"{t}:={LINK_PREFIX}{t}" for t in topics if t in linked]
        # the plant's sensor readers: the recorder and the relay
        extra["plant_simulator"] = [a if not a.startswith("min_subscribers") else "min_subscribers:=2"
                                    for a in extra["plant_simulator"]]
    if opts.foxglove_port is not None:
        try:
            import foxglove  # noqa: F401 - only to fail early with a clear message
        except ImportError as exc:
            raise ConfigError("--foxglove needs the optional package foxglove-sdk "
                              "(pip install foxglove-sdk, or the package's extra [live])") from exc
        nodes.append(("foxglove_live", "path_tracking_mpc.nodes.foxglove_live"))
        extra["foxglove_live"] = [f"port:={opts.foxglove_port}", f"host:={opts.foxglove_host}"]
    for name, items in opts.node_params.items():
        if name not in extra:
            raise ConfigError(f"--node-param: no node '{name}' in this run; nodes: {', '.join(extra)}")
        extra[name] = extra[name] + list(items)
    children = [Child(name, node_command(module, name, params_file, extra[name], remaps.get(name, ())),
                      out / "logs" / f"{name}.log", niceness=OBSERVER_NICENESS.get(name, 0),
                      rt_priority=opts.rt_priority if opts.realtime and name in LOOP_CHAIN else 0)
                for name, module in nodes if not (opts.compose and name in LOOP_CHAIN)]
    if opts.compose:
        name = CONTAINER[0]
        children.append(Child(name, container_command(params_file, extra), out / "logs" / f"{name}.log",
                              rt_priority=opts.rt_priority if opts.realtime else 0))
    if not 0 <= opts.rt_priority <= 99:
        raise ConfigError(f"--rt-priority {opts.rt_priority}: SCHED_FIFO priorities are 1-99 (0 = off)")
    run: dict[str, Any] = {"scenario": opts.scenario, "controller": mode, "plant": params["plant.model"],
                           "lockstep": not opts.realtime, "composed": opts.compose,
                           "domain_id": lease.domain_id,
                           "params_file": str(params_file), "bag": str(bag_dir),
                           "commands": {c.name: c.cmd for c in children}}
    status = "not started"
    failed = None
    t0 = time.perf_counter()
    info: dict[str, Any] = {"t0": t0}

    def on_sigterm(signum, frame):  # stop the children like on Ctrl-C, never orphan them
        raise KeyboardInterrupt

    old_term = signal.signal(signal.SIGTERM, on_sigterm)
    interrupted = False
    try:
        for c in children:
            c.start(env, out)
        status, failed, t_run, sim_end = _supervise(children, lease.domain_id, mode, timeout, opts, sim_total,
                                                           scenario.params.duration > 0, info)
    except KeyboardInterrupt:
        # SIGINT/SIGTERM to the launcher: every node is stopped as at the end of a run (the
        # recorder closes its bag), run.json says so, the exit code is 130
        interrupted = True
        status = "interrupted (SIGINT/SIGTERM to the launcher)"
        print(f"ptmpc launch: {status}; stopping the stack", file=sys.stderr, flush=True)
    finally:
        codes = stop_children(children)
        lease.release()
        signal.signal(signal.SIGTERM, old_term)
    run["exit_codes"] = codes
    run["status"] = status
    run["scheduling"] = info.get("scheduling", {c.name: c.scheduling for c in children})
    # a recorder that was killed leaves an MCAP without summary: rebuild it, say so in run.json
    try:
        from .bag.recover import damaged_files, recover

        if bag_dir.is_dir() and any(bag_dir.glob("*.mcap")) and damaged_files(bag_dir):
            run["bag_recovered"] = recover(bag_dir)
    except (OSError, ValueError) as exc:
        run["bag_recovery_error"] = str(exc)
    run["wall_time_s"] = time.perf_counter() - t0
    if "safe_stop" in info:
        run["safe_stop"] = info["safe_stop"]
    if info.get("timing") is not None:
        run["timing"] = info["timing"]  # the plant's last 1 Hz /plant/timing
    if interrupted:
        (out / "run.json").write_text(json.dumps(run, indent=2))
        return LaunchResult(130, status, None, run)
    if failed is not None:
        run["failed_node"] = failed
        (out / "run.json").write_text(json.dumps(run, indent=2))
        return LaunchResult(1, status, None, run, failed)
    run["run_wall_time_s"] = t_run
    run["sim_time_s"] = sim_end
    # from the start of the launch to the first control step (process start, graph, /plant/start)
    run["startup_s"] = info.get("startup_s")
    # the plant's deadline counts (/plant/timing): command later than its period, worst latency,
    # measurements never answered
    run["timing"] = info.get("timing")
    if "stall_detected_after_s" in info:
        run["stall_detected_after_s"] = info["stall_detected_after_s"]
    run["wall_s_per_sim_s"] = t_run / sim_end if sim_end else None
    from . import analysis

    metrics = None
    try:
        analysis.store_params_in_bag(bag_dir, params_file.read_text())
        metrics = analysis.run_metrics_from_bag(bag_dir, params, scenario)
        run["topic_counts"] = analysis.topic_counts(bag_dir)
        if not opts.realtime:  # lockstep: every stamp of every per-step topic is in the bag
            last = round(sim_end * 1e9) if sim_end else None  # the plant's final /plant/timing
            lost = {t: n for t, n in analysis.missing_stamps(bag_dir, params["mpc.sample_time"], mode,
                                                             last).items() if n}
            run["messages_lost"] = lost
            if lost:
                print(f"ptmpc launch: WARNING: the bag lacks samples of a lockstep run: {lost}",
                      file=sys.stderr, flush=True)
        (out / "metrics.json").write_text(json.dumps(metrics, indent=2))
    except (OSError, ValueError) as exc:
        run["analysis_error"] = str(exc)
    (out / "run.json").write_text(json.dumps(run, indent=2))
    ok = metrics is not None and bool(metrics.get("completed")) and status.startswith(ros_io.STATUS_FINISHED)
    return LaunchResult(0 if ok else 1, status, metrics, run)


def _dead(children: list[Child]) -> Child | None:
    for c in children:
        if c.poll() is not None:
            return c
    return None


def _supervise(children, domain_id: int, mode: str, timeout: float, opts: LaunchOptions, sim_total: float,
               timed: bool, info: dict):
    """Graph wait, start, progress, end. Returns (status, failed node, run wall time, sim end)."""
    import rclpy
    from rclpy.context import Context
    from rclpy.signals import SignalHandlerOptions
    from std_msgs.msg import Float64MultiArray, String
    from std_srvs.srv import Trigger

    from .ros_node import make_executor

    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    profile = fastdds_profile()
    if profile:
        os.environ[FASTDDS_PROFILE_ENV] = profile
    ctx = Context()
    rclpy.init(context=ctx, domain_id=domain_id, signal_handler_options=SignalHandlerOptions.NO)
    node = rclpy.create_node("ptmpc_launcher", context=ctx)
    executor = make_executor(context=ctx)
    executor.add_node(node)
    state = {"status": "", "t": 0.0, "s": 0.0}

    def on_status(msg):
        state["status"] = msg.data

    def on_timing(msg):  # 1 Hz: progress and deadline counts (no per-step topic for the launcher)
        try:
            timing = ros_io.timing_from_msg(msg)
        except ValueError:
            return
        state["t"], state["s"] = timing.pop("sim_time"), timing.pop("station")
        info["timing"] = timing

    sub_status = node.create_subscription(String, ros_io.TOPIC_STATUS, on_status, ros_io.latched_qos())
    sub_timing = node.create_subscription(Float64MultiArray, ros_io.TOPIC_TIMING, on_timing,
                                          ros_io.latched_qos())
    client = node.create_client(Trigger, ros_io.SERVICE_START)
    expected = _expected_subscriptions(mode, opts.link)
    progress = None
    try:
        # --- 1. graph connected ------------------------------------------------------------------
        deadline = time.monotonic() + opts.startup_timeout
        missing: list[str] = ["everything"]
        last_check = 0.0
        while True:
            executor.spin_once(timeout_sec=0.05)
            dead = _dead(children)
            if dead is not None:
                return _died(dead)
            if time.monotonic() - last_check < 0.05:
                continue
            last_check = time.monotonic()
            missing = _missing_connections(node, expected)
            if sub_status.get_publisher_count() < 1:
                missing.append(f"ptmpc_launcher <- {ros_io.TOPIC_STATUS}")
            if sub_timing.get_publisher_count() < 1:
                missing.append(f"ptmpc_launcher <- {ros_io.TOPIC_TIMING}")
            if not client.service_is_ready():
                missing.append(f"service {ros_io.SERVICE_START}")
            if not missing:
                break
            if time.monotonic() > deadline:
                raise LaunchError("the ROS graph did not connect within "
                                  f"{opts.startup_timeout:.0f} s; missing: " + "; ".join(missing))
        # --- 2. start -----------------------------------------------------------------------------
        for c in children:
            c.enter_realtime()
        info["scheduling"] = {c.name: c.scheduling for c in children}
        refused = [c for c in children if c.rt_priority and not c.scheduling.startswith("SCHED_FIFO")]
        if refused:
            print(f"ptmpc launch: note: {', '.join(c.name for c in refused)} run at "
                  f"{refused[0].scheduling}", file=sys.stderr, flush=True)
        future = client.call_async(Trigger.Request())
        deadline = time.monotonic() + 30.0
        while not future.done():
            executor.spin_once(timeout_sec=0.05)
            dead = _dead(children)
            if dead is not None:
                return _died(dead)
            if time.monotonic() > deadline:
                raise LaunchError(f"{ros_io.SERVICE_START} did not answer within 30 s")
        if not future.result().success:
            raise LaunchError(f"{ros_io.SERVICE_START} refused: {future.result().message}")
        t_start = time.perf_counter()
        info["startup_s"] = t_start - info["t0"]
        unit = "s" if timed else "m"
        progress = _Progress(sim_total, unit, opts.progress)
        # --- 3. run -------------------------------------------------------------------------------
        deadline = time.monotonic() + timeout
        last_t, last_advance = state["t"], time.monotonic()
        while not state["status"].startswith(ros_io.STATUS_FINISHED):
            executor.spin_once(timeout_sec=0.05)
            dead = _dead(children)
            if dead is not None:
                if opts.realtime:
                    _let_the_watchdog_stop_the_car(executor, children, dead, state, info)
                return _died(dead)
            progress.update(state["t"] if unit == "s" else state["s"])
            now = time.monotonic()
            if state["t"] != last_t:
                last_t, last_advance = state["t"], now
            elif not opts.realtime and now - last_advance > opts.stall_timeout:
                # every process is alive but the loop stopped (e.g. a measurement nobody answers)
                state["status"] = (f"stalled: no control step for {opts.stall_timeout:.0f} s wall at sim "
                                   f"t = {last_t:.2f} s (see the node logs)")
                info["stall_detected_after_s"] = now - last_advance
                print(f"ptmpc launch: {state['status']}; stopping the stack", file=sys.stderr, flush=True)
                break
            if now > deadline:
                state["status"] = f"timeout after {timeout:.0f} s wall"
                break
        t_run = time.perf_counter() - t_start
        # Let the recorder take the last messages before everybody is stopped.
        settle = time.monotonic() + 1.0
        while time.monotonic() < settle:
            executor.spin_once(timeout_sec=0.05)
        dead = _dead(children)
        if dead is not None:
            return _died(dead)
        return state["status"], None, t_run, state["t"]
    finally:
        if progress is not None:
            progress.close()
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown(context=ctx)


#: wall seconds the launcher leaves the plant's watchdog to stop the car after a node died
SAFE_STOP_WAIT_S = 15.0


def _let_the_watchdog_stop_the_car(executor, children, dead: Child, state: dict, info: dict) -> None:
    """Real time, a node other than the plant died: the car is still moving. Before the stack
    is taken down, the plant's watchdog (no valid command for plant.command_timeout) brakes it to a
    standstill; wait for /plant/status to say so (bounded by SAFE_STOP_WAIT_S), so the bag records
    the stop. Nothing to wait for when the plant itself died, or the recorder (nothing would be
    recorded; the controller still steers)."""
    plant = next((c for c in children if c.name == "plant_simulator"), None)
    if plant is None or dead is plant or plant.poll() is not None or dead.name == "bag_recorder":
        return
    print(f"ptmpc launch: node '{dead.name}' died (exit code {dead.poll()}); waiting for the plant's "
          "watchdog to stop the car", file=sys.stderr, flush=True)
    t0 = time.monotonic()
    while time.monotonic() - t0 < SAFE_STOP_WAIT_S and plant.poll() is None:
        executor.spin_once(timeout_sec=0.05)
        if state["status"] in (ros_io.STATUS_WATCHDOG_STOPPED,) or \
                state["status"].startswith(ros_io.STATUS_FINISHED):
            break
    info["safe_stop"] = {"plant_status": state["status"], "waited_s": round(time.monotonic() - t0, 3)}
    # let the recorder take the stop's last samples
    settle = time.monotonic() + 0.5
    while time.monotonic() < settle:
        executor.spin_once(timeout_sec=0.05)


def _died(child: Child):
    code = child.poll()
    return f"node '{child.name}' died with exit code {code}", child.name, 0.0, 0.0


def _missing_connections(node, expected: Mapping[str, list[str]]) -> list[str]:
    missing = []
    for topic in sorted({t for topics in expected.values() for t in topics}):
        subs = {i.node_name for i in node.get_subscriptions_info_by_topic(topic)}
        for name, topics in expected.items():
            if topic in topics and name not in subs:
                missing.append(f"{name} <- {topic}")
    return missing


# --- CLI ---------------------------------------------------------------------------------------

def add_arguments(p) -> None:
    from .controller import CONTROLLERS

    p.add_argument("--scenario", default="circle", help="circle | normal | aggressive (config/scenarios)")
    p.add_argument("--controller", choices=list(CONTROLLERS),
                   help="mpc.mode: an MPC or a baseline (default: the params file's)")
    p.add_argument("--plant", choices=["bicycle", "double_track"])
    p.add_argument("--track", help="clothoid table, x-y CSV, GPX or KML (default: the scenario's)")
    p.add_argument("--window", nargs=2, type=float, metavar=("S0", "S1"))
    p.add_argument("--laps", type=int, default=None, metavar="N",
                   help="the track is a closed circuit: drive it whole, N times (scenario.closed)")
    p.add_argument("--realtime", action="store_true", help="real-time plant instead of lockstep")
    p.add_argument("--out", required=True, help="run directory (params.yaml, logs/, bag/, metrics.json)")
    p.add_argument("--timeout", type=float, help="wall seconds for the run (default 120 + 20 x time limit)")
    p.add_argument("--duration", type=float, help="override scenario.duration (s)")
    p.add_argument("--domain-id", type=int, help="ROS_DOMAIN_ID to use (default: a free one)")
    p.add_argument("--no-progress", action="store_true")
    p.add_argument("--foxglove", nargs="?", type=int, const=8765, default=None, metavar="PORT",
                   help="serve the run live over the Foxglove WebSocket protocol (default port 8765; "
                        "needs foxglove-sdk)")
    p.add_argument("--foxglove-host", default="127.0.0.1",
                   help="address the Foxglove server binds (default 127.0.0.1, like the localhost-only "
                        "discovery)")
    p.add_argument("--stall-timeout", type=float, default=5.0,
                   help="lockstep: give up after this many wall seconds without a control step")
    p.add_argument("--params", nargs="+", metavar="FILE",
                   help="ROS parameter files applied over the shipped ones (e.g. another car)")
    p.add_argument("--link-drop", type=float, default=0.0, metavar="P",
                   help="fault test: the loop's hops (sensors, condition, command) go through link_relay, "
                        "which drops each message with probability P")
    p.add_argument("--link-delay", type=float, default=0.0, metavar="S",
                   help="fault test: link_relay holds each message of the loop's hops S wall seconds")
    p.add_argument("--link-seed", type=int, default=0, help="seed of link_relay's drops")
    p.add_argument("--node-param", action="append", default=[], metavar="NODE:NAME:=VALUE",
                   help="a node-local parameter for one node (-p NAME:=VALUE on its command line), e.g. "
                        "plant_simulator:fault_nan_measurement_at:=5.0; repeatable")
    p.add_argument("--rt-priority", type=int, default=DEFAULT_RT_PRIORITY, metavar="PRIO",
                   help="--realtime: run the plant, classifier and controller under SCHED_FIFO PRIO "
                        f"(1-99, where the OS allows it; 0 = off; default {DEFAULT_RT_PRIORITY}); "
                        "run.json 'scheduling' says what was applied")
    p.add_argument("--compose", action="store_true",
                   help="run the plant, classifier and controller as three nodes composed in one "
                        "process (loop_container, like a component container) instead of one process each")


def _node_params(items: list[str]) -> dict[str, list[str]]:
    out: dict[str, list[str]] = {}
    for item in items:
        node, sep, rest = item.partition(":")
        if not sep or ":=" not in rest or not node:
            raise ConfigError(f"--node-param {item!r}: expected NODE:NAME:=VALUE")
        out.setdefault(node, []).append(rest)
    return out


def run_cli(args) -> int:
    from .config import overrides_from_files

    overrides = overrides_from_files(getattr(args, "params", None) or [])
    if getattr(args, "duration", None) is not None:
        overrides["scenario.duration"] = float(args.duration)
    if args.track:
        from .track import load_track_file

        load_track_file(args.track)
    opts = LaunchOptions(scenario=args.scenario, controller=args.controller, plant=args.plant,
                         track=args.track,
                         window=tuple(args.window) if args.window else None, laps=args.laps,
                         realtime=args.realtime,
                         out=Path(args.out), timeout=args.timeout, overrides=overrides,
                         domain_id=args.domain_id, progress=not args.no_progress,
                         stall_timeout=args.stall_timeout, foxglove_port=args.foxglove,
                         foxglove_host=args.foxglove_host, link_drop=args.link_drop,
                         link_delay=args.link_delay, link_seed=args.link_seed,
                         node_params=_node_params(args.node_param), rt_priority=args.rt_priority,
                         compose=args.compose)
    if not (0.0 <= opts.link_drop < 1.0 and 0.0 <= opts.link_delay <= 10.0):
        raise ConfigError("--link-drop must be in [0, 1) and --link-delay in [0, 10] s")
    try:
        res = launch(opts)
    except LaunchError as exc:
        print(f"ptmpc launch: error: {exc}", file=sys.stderr)
        return 1
    out = Path(args.out)
    if res.failed_node is not None:
        log = out / "logs" / f"{res.failed_node}.log"
        tail = "\n".join(log.read_text(errors="replace").rstrip().splitlines()[-15:]) if log.exists() else ""
        print(f"ptmpc launch: error: {res.status}; last lines of {log}:\n{tail}", file=sys.stderr)
        return 1
    run = res.run
    if res.exit_code == 130:
        print(f"ptmpc launch: {res.status}; bag {out}/bag, run.json {out}/run.json", file=sys.stderr)
        return 130
    print(f"status: {res.status} (domain {run['domain_id']}, {run['run_wall_time_s']:.1f} s wall for "
          f"{run['sim_time_s']:.2f} s simulated"
          + (f", {run['wall_s_per_sim_s']:.2f} wall s per sim s)" if run.get('wall_s_per_sim_s') else ")"))
    if res.metrics is not None:
        print(json.dumps(res.metrics, indent=2))
        print(f"wrote {out}/metrics.json, {out}/run.json, bag {out}/bag, logs {out}/logs")
    else:
        print(f"ptmpc launch: no metrics: {run.get('analysis_error')}", file=sys.stderr)
    return res.exit_code
