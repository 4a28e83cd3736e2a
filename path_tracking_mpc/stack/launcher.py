"""``ptmpc launch``: run one scenario on the DDS stack, one OS process per node (``--compose``:
the loop's three nodes in one, :mod:`path_tracking_mpc.nodes.loop_container`), and score it.

The PyPI wheels have no ``launch`` package, so this module is the launcher (with a full ROS
install, ``launch/stack.launch.py`` starts the same nodes from the same table,
:mod:`~path_tracking_mpc.stack.node_table`, without the supervision below). For ``ptmpc launch
--scenario S --controller C [--plant P] [--track F --window S0 S1] [--realtime] --out DIR
[--timeout T]`` it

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
   (DIR/bag, every topic of :data:`~path_tracking_mpc.ros.interface.TOPIC_TYPES`); stdout and stderr of
   each go to ``DIR/logs/<node>.log``;
4. waits until the graph is connected (the recorder subscribed to every topic, classifier and
   controller to the sensor and planning topics, the plant to the command, /plant/start ready)
   and calls ``/plant/start``; the nodes' ``min_subscribers`` make sure no publisher sends
   before the recorder (and the other readers) matched;
5. shows progress (time or station, from the plant's 1 Hz /plant/timing) until /plant/status says
   ``finished:<reason>`` or ``--timeout`` wall seconds pass, or the plant takes no answer for
   ``--stall-timeout`` wall seconds (:class:`~path_tracking_mpc.loop_timing.AnswerWatch`, lockstep
   and real time alike: the run is ``failed: <node> unresponsive``, also when it finished that
   way); stops every process (SIGINT, then SIGTERM and SIGKILL after a grace period);
6. writes ``DIR/run.json`` (atomically: tmp + rename; timings, domain, exit codes, ``completed``:
   true only for exit 0, ``failure``: why not) and, with a ``score`` function
   (``ptmpc launch`` passes :func:`path_tracking_mpc.analysis.from_bag.score_launched_run`),
   ``DIR/metrics.json`` computed FROM THE BAG in the schema of the in-process experiment for one
   run, and the topic counts.

Exit status: 0 completed, 1 incomplete run (timeout, deviation, an unresponsive node), a node
process died (its name and the last lines of its log are printed) or the recorder could not write
its bag (``failed: recorder: No space left on device``: the stack is ended at once, the bag
recovered where the disk allows), 2 bad input.

The nodes die with the launcher: each is started with ``PR_SET_PDEATHSIG`` = SIGTERM (Linux) and
watches its parent pid (``PTMPC_PARENT_PID``, :func:`~path_tracking_mpc.ros.node.parent_watch`), so
a SIGKILLed launcher leaves no orphan; the recorder closes its bag on the way out.
"""

from __future__ import annotations

import json
import os
import signal
import sys
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.context import Context
from rclpy.signals import SignalHandlerOptions
from std_msgs.msg import Float64MultiArray, String
from std_srvs.srv import Trigger

from ..bag.recover import damaged_files, recover
from ..config import ConfigError
from ..controller import CONTROLLERS
from ..file_guard import write_text_atomic
from ..loop_timing import AnswerWatch
from ..measurement import stamp_to_ns
from ..ros import codecs
from ..ros import interface as iface
from ..ros.diagnostics import diagnostics_qos
from ..ros.node import make_executor
from ..scenario import Scenario
from .node_table import NODES, node_parameters, resolve_params, write_params_file
from .processes import (
    CONTAINER,
    DEFAULT_RT_PRIORITY,
    FASTDDS_PROFILE_ENV,
    LOOP_CHAIN,
    OBSERVER_NICENESS,
    Child,
    DomainLease,
    LaunchError,
    child_env,
    container_command,
    fastdds_profile,
    node_command,
    pick_domain_id,
    stop_children,
)

# the node table (NODES, parameters) is rclpy-free in node_table.py: launch/stack.launch.py reads it too


# --- domain ids ----------------------------------------------------------------------------------


# --- processes -----------------------------------------------------------------------------------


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
    stall_timeout: float = 5.0            # wall seconds without an answer taken by the plant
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


#: the loop's hops a ``--link-drop/--link-delay`` run sends through ``link_relay``: what each
#: consumer reads of another node of the loop
LINKED_INPUTS = {
    "condition_classifier": (iface.TOPIC_ODOMETRY, iface.TOPIC_IMU, iface.TOPIC_STEERING),
    "mpc_controller": (iface.TOPIC_ODOMETRY, iface.TOPIC_IMU, iface.TOPIC_STEERING,
                       iface.TOPIC_CONDITION),
    "plant_simulator": (iface.TOPIC_COMMAND,),
}
LINK_PREFIX = "/link"


def _expected_subscriptions(mode: str, link: bool = False) -> dict[str, list[str]]:
    sensors = [iface.TOPIC_ODOMETRY, iface.TOPIC_IMU, iface.TOPIC_STEERING]
    ctrl = sensors + [iface.TOPIC_TRACK, iface.TOPIC_SPEED_PROFILE]
    if mode == "switched":
        ctrl.append(iface.TOPIC_CONDITION)
    expected = {
        "bag_recorder": list(iface.TOPIC_TYPES),
        "condition_classifier": sensors + [iface.TOPIC_TRACK],
        "mpc_controller": ctrl,
        "plant_simulator": [iface.TOPIC_COMMAND],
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
                from tqdm import tqdm  # optional: a progress bar where tqdm is installed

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


#: scores a finished run from its bag: ``score(out, bag_dir, params_file, params, scenario, run, *,
#: lockstep, sim_end) -> metrics | None``, adding what it found to ``run`` (run.json). The stack
#: does not analyse bags (the analysis sits above it); ``ptmpc launch`` passes
#: :func:`path_tracking_mpc.analysis.from_bag.score_launched_run`
#: (:func:`path_tracking_mpc.studies.stack_run.launch_scored`).
Scorer = Callable[..., "dict | None"]


def launch(opts: LaunchOptions, score: Scorer | None = None) -> LaunchResult:
    """Run one scenario on the ROS stack (see the module docstring). With ``score`` (a
    :data:`Scorer`) the result carries the run's metrics and exit code 0 only for a completed
    lap; without it, ``metrics`` is None and 0 means the plant finished."""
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

    children = plan_children(opts, mode, params_file, bag_dir, out)
    lease = DomainLease(opts.domain_id) if opts.domain_id is not None else pick_domain_id()
    env = child_env(lease.domain_id)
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
        run["completed"] = False
        _write_run_json(out, run)
        return LaunchResult(130, status, None, run)
    if failed is not None:
        run["failed_node"] = failed
        run["completed"] = False
        run["failure"] = status
        _write_run_json(out, run)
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
        run["unresponsive_node"] = info["unresponsive_node"]
        run["failure"] = info["failure"]
    run["wall_s_per_sim_s"] = t_run / sim_end if sim_end else None
    if score is None:  # not scored: the exit code says only whether the plant finished its run
        metrics, ok = None, True
    else:
        metrics = score(out, bag_dir, params_file, params, scenario, run, lockstep=not opts.realtime,
                        sim_end=sim_end)
        ok = metrics is not None and bool(metrics.get("completed"))
    ok = ok and status.startswith(iface.STATUS_FINISHED)
    run["completed"] = ok
    if not ok:
        run.setdefault("failure", status)
    ok = _write_run_json(out, run) and ok
    return LaunchResult(0 if ok else 1, status, metrics, run)


def _write_run_json(out: Path, run: dict) -> bool:
    """``out/run.json``, whole or not at all (:func:`~path_tracking_mpc.file_guard.write_text_atomic`);
    False (said on stderr) when it cannot be written, e.g. on a full disk."""
    try:
        write_text_atomic(out / "run.json", json.dumps(run, indent=2))
    except OSError as exc:
        print(f"ptmpc launch: error: cannot write {out / 'run.json'}: {exc.strerror or exc}",
              file=sys.stderr, flush=True)
        return False
    return True


def plan_children(opts: LaunchOptions, mode: str, params_file: Path, bag_dir: Path, out: Path) -> list[Child]:
    """The processes of a run (none started): :data:`~path_tracking_mpc.stack.node_table.NODES`
    with their node-local parameters, and the relay, the Foxglove bridge or the container the
    options ask for."""
    extra = node_parameters(mode, bag_dir, opts.realtime)
    nodes = list(NODES)
    remaps: dict[str, list[str]] = {}
    if opts.link:
        # the loop's hops through a lossy, slow relay; the recorder keeps what was published
        linked = _expected_subscriptions(mode, link=True)["link_relay"]
        nodes.insert(1, ("link_relay", "path_tracking_mpc.nodes.link_relay"))
        specs = [f"{t}:{iface.TOPIC_TYPES[t]}" for t in linked]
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
    return children


def _dead(children: list[Child]) -> Child | None:
    for c in children:
        if c.poll() is not None:
            return c
    return None


def _supervise(children, domain_id: int, mode: str, timeout: float, opts: LaunchOptions, sim_total: float,
               timed: bool, info: dict):
    """Graph wait, start, progress, end. Returns (status, failed node, run wall time, sim end)."""


    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    profile = fastdds_profile()
    if profile:
        os.environ[FASTDDS_PROFILE_ENV] = profile
    ctx = Context()
    rclpy.init(context=ctx, domain_id=domain_id, signal_handler_options=SignalHandlerOptions.NO)
    node = rclpy.create_node("ptmpc_launcher", context=ctx)
    executor = make_executor(context=ctx)
    executor.add_node(node)
    # "plant": the plant's /plant/status; "status": the run's, the plant's until the launcher
    # gives its own verdict (a timeout, an unresponsive node), which the plant's never overwrites
    state = {"status": "", "plant": "", "t": 0.0, "s": 0.0, "verdict": False}

    def on_status(msg):
        state["plant"] = msg.data
        if not state["verdict"]:
            state["status"] = msg.data

    watch: AnswerWatch | None = None

    def on_timing(msg):  # 1 Hz: progress and deadline counts (no per-step topic for the launcher)
        try:
            timing = codecs.timing_from_msg(msg)
        except ValueError:
            return
        state["t"], state["s"] = timing.pop("sim_time"), timing.pop("station")
        info["timing"] = timing
        if watch is not None:
            watch.on_plant(int(timing["answered"]), round(state["t"] * 1e9), time.monotonic())

    def on_diagnostics(msg):  # 1 Hz per node: who is alive, and the last stamp it answered
        if watch is not None:
            stamp = stamp_to_ns(msg.header.stamp.sec, msg.header.stamp.nanosec)
            for st in msg.status:
                watch.on_node(st.name, stamp, time.monotonic())

    sub_status = node.create_subscription(String, iface.TOPIC_STATUS, on_status, iface.latched_qos())
    sub_timing = node.create_subscription(Float64MultiArray, iface.TOPIC_TIMING, on_timing,
                                          iface.latched_qos())
    node.create_subscription(DiagnosticArray, iface.TOPIC_DIAGNOSTICS, on_diagnostics, diagnostics_qos())
    client = node.create_client(Trigger, iface.SERVICE_START)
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
                missing.append(f"ptmpc_launcher <- {iface.TOPIC_STATUS}")
            if sub_timing.get_publisher_count() < 1:
                missing.append(f"ptmpc_launcher <- {iface.TOPIC_TIMING}")
            if not client.service_is_ready():
                missing.append(f"service {iface.SERVICE_START}")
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
                raise LaunchError(f"{iface.SERVICE_START} did not answer within 30 s")
        if not future.result().success:
            raise LaunchError(f"{iface.SERVICE_START} refused: {future.result().message}")
        t_start = time.perf_counter()
        info["startup_s"] = t_start - info["t0"]
        unit = "s" if timed else "m"
        progress = _Progress(sim_total, unit, opts.progress)
        # --- 3. run -------------------------------------------------------------------------------
        deadline = time.monotonic() + timeout
        chain = ["condition_classifier", "mpc_controller"] if mode == "switched" else ["mpc_controller"]
        watch = AnswerWatch(opts.stall_timeout, chain, time.monotonic(), lockstep=not opts.realtime)
        while not state["status"].startswith(iface.STATUS_FINISHED):
            executor.spin_once(timeout_sec=0.05)
            dead = _dead(children)
            if dead is not None:
                if opts.realtime:
                    _let_the_watchdog_stop_the_car(executor, children, dead.name, state, info,
                                                   f"died (exit code {dead.poll()})")
                return _died(dead)
            progress.update(state["t"] if unit == "s" else state["s"])
            now = time.monotonic()
            if watch.unresponsive(now) is not None:
                # every process is alive but the plant gets no answer (a measurement nobody
                # answers, a node stopped or stuck); real time: the watchdog brakes meanwhile
                _unresponsive(watch, now, state, info, opts)
                if opts.realtime:
                    _let_the_watchdog_stop_the_car(executor, children, info["unresponsive_node"], state,
                                                   info)
                break
            if now > deadline:
                state["status"], state["verdict"] = f"timeout after {timeout:.0f} s wall", True
                break
        t_run = time.perf_counter() - t_start
        if state["status"].startswith(iface.STATUS_FINISHED) and watch.unresponsive(time.monotonic()):
            # finished, but not under control: the last stall_timeout seconds went unanswered
            _unresponsive(watch, time.monotonic(), state, info, opts)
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


def _unresponsive(watch: AnswerWatch, now: float, state: dict, info: dict, opts: LaunchOptions) -> None:
    """The run's verdict when the plant took no answer for ``--stall-timeout`` s: ``failed: <node>
    unresponsive`` (exit 1), never ``finished``, with the why in run.json."""
    name = watch.unresponsive(now) or watch.culprit(now)
    silent = watch.silent_for(now)
    state["status"], state["verdict"] = f"failed: {name} unresponsive", True
    info["unresponsive_node"] = name
    info["failure"] = (f"stalled: the plant took no answer for {silent:.1f} s wall (bound --stall-timeout "
                       f"{opts.stall_timeout:g} s) at sim t = {state['t']:.2f} s; see the node logs")
    info["stall_detected_after_s"] = silent
    print(f"ptmpc launch: {state['status']}: {info['failure']}; stopping the stack", file=sys.stderr,
          flush=True)


#: wall seconds the launcher leaves the plant's watchdog to stop the car after a node died
SAFE_STOP_WAIT_S = 15.0


def _let_the_watchdog_stop_the_car(executor, children, culprit: str, state: dict, info: dict,
                                   why: str = "stopped answering") -> None:
    """Real time, a node other than the plant died or stopped answering: the car may still be
    moving. Before the stack is taken down, the plant's watchdog (no valid command for
    plant.command_timeout) brakes it to a standstill; wait for /plant/status to say so (bounded by
    SAFE_STOP_WAIT_S), so the bag records the stop. Nothing to wait for when the plant itself is
    the culprit, or the recorder (nothing would be recorded; the controller still steers)."""
    plant = next((c for c in children if c.name == "plant_simulator"), None)
    if plant is None or culprit in (plant.name, "bag_recorder") or plant.poll() is not None:
        return
    print(f"ptmpc launch: node '{culprit}' {why}; waiting for the plant's watchdog to stop the car",
          file=sys.stderr, flush=True)
    t0 = time.monotonic()
    while time.monotonic() - t0 < SAFE_STOP_WAIT_S and plant.poll() is None:
        executor.spin_once(timeout_sec=0.05)
        if state["plant"] in (iface.STATUS_WATCHDOG_STOPPED,) or \
                state["plant"].startswith(iface.STATUS_FINISHED):
            break
    info["safe_stop"] = {"plant_status": state["plant"], "waited_s": round(time.monotonic() - t0, 3)}
    # let the recorder take the stop's last samples
    settle = time.monotonic() + 0.5
    while time.monotonic() < settle:
        executor.spin_once(timeout_sec=0.05)


def _died(child: Child):
    code = child.poll()
    if child.name == "bag_recorder" and code == iface.RECORDER_WRITE_FAILED_EXIT:
        return f"failed: recorder: {_write_failure(child)}", child.name, 0.0, 0.0
    return f"node '{child.name}' died with exit code {code}", child.name, 0.0, 0.0


def _write_failure(recorder: Child) -> str:
    """Why the recorder could not write (its log's ``recording stopped: write failed:`` line; on
    a disk too full for the log itself, the exit code says only that it was a write error)."""
    for line in reversed(recorder.tail(20).splitlines()):
        if iface.RECORDER_WRITE_FAILED in line:
            return line.split(iface.RECORDER_WRITE_FAILED, 1)[1].strip()
    return f"write error (exit code {iface.RECORDER_WRITE_FAILED_EXIT}; its log names no reason)"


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
                   help="end the run as 'failed: <node> unresponsive' (exit 1) when the plant takes no "
                        "answer for this many wall seconds (lockstep: no step; real time: on its watchdog)")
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


