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
   each other (``--domain-id`` forces one). One run per domain: a forced domain is claimed the
   same way (:func:`~path_tracking_mpc.stack.processes.claim_domain`: held by another launch ->
   exit 2 naming its pid; a dead launcher's file is no claim) and probed for foreign nodes
   (:func:`foreign_nodes`: any publisher of the stack's topics, any node named like the
   stack's) before any node starts, and every run once its graph is up -> exit 2 naming them;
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
import re
import signal
import sys
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.context import Context
from rclpy.signals import SignalHandlerOptions
from std_msgs.msg import Float64MultiArray, String
from std_srvs.srv import Trigger

from ..bag.reader import BagReader
from ..bag.recover import damaged_files, recover
from ..config import ConfigError, identity_difference, new_run_id
from ..controller import CONTROLLERS
from ..file_guard import write_text_atomic
from ..loop_timing import AnswerWatch
from ..measurement import stamp_to_ns
from ..ros import codecs
from ..ros import interface as iface
from ..ros.diagnostics import diagnostics_qos
from ..ros.identity import REFERENCE_NODE, identities_from_msg, reader_qos
from ..ros.node import make_executor
from ..scenario import Scenario
from .node_table import (
    NODES,
    car_topics,
    clock_remap,
    node_parameters,
    resolve_params,
    write_params_file,
)
from .processes import (
    CONTAINER,
    DEFAULT_RT_PRIORITY,
    FASTDDS_PROFILE_ENV,
    LOOP_CHAIN,
    OBSERVER_NICENESS,
    Child,
    LaunchError,
    child_env,
    claim_domain,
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
    namespace: str = "/"                  # --namespace: every node of the stack under it
    cars: int = 0                         # --cars N: N cars car1..carN in one domain, one bag (0: one stack)
    # --car-args: car number -> its own LaunchOptions fields (scenario, controller, plant, track,
    # window, laps, overrides merged over the run's)
    car_options: dict = field(default_factory=dict)
    # --allow-publisher: node names (or fully qualified) that may publish on the stack's topics
    # while it runs (a fault injector, a user's own node); anyone else ends the run
    allowed_publishers: tuple = ()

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
#: where link_relay republishes (relative: in the stack's namespace)
LINK_PREFIX = "link"


@dataclass
class Car:
    """One car of a run: its namespace, options, parameters and where its results go. A run
    without ``--cars`` is one car with ``label`` "" (in ``--namespace``, ``/`` by default) whose
    ``out`` is the run directory; ``--cars N`` has ``car1`` .. ``carN`` in ``/car1`` .., each
    with ``OUT/carI/params.yaml`` and ``OUT/carI/metrics.json``."""

    label: str
    namespace: str
    opts: LaunchOptions
    params: Any
    scenario: Scenario
    params_file: Path
    out: Path

    @property
    def mode(self) -> str:
        return self.params["mpc.mode"]

    @property
    def several(self) -> bool:
        """One of ``--cars N``: its own clock, the recorder shared in ``/``."""
        return bool(self.label)


def check_namespace(namespace: str) -> str:
    """``car1`` or ``/fleet/car1`` as an absolute ROS namespace (``/`` stays); ConfigError else."""
    ns = "/" + namespace.strip().strip("/")
    if ns != "/" and not re.fullmatch(r"(/[A-Za-z_][A-Za-z0-9_]*)+", ns):
        raise ConfigError(f"--namespace {namespace!r}: a ROS namespace is '/'-separated tokens of letters, "
                          "digits and '_', each not starting with a digit")
    return ns


def plan_cars(opts: LaunchOptions, out: Path) -> list[Car]:
    """The cars of a run (their parameter files written): one in ``opts.namespace``, or
    ``opts.cars`` in ``/car1`` .. with their ``car_options``."""
    if not opts.cars:
        params = resolve_params(opts.scenario, opts.controller, opts.plant, opts.track, opts.window,
                                opts.overrides, opts.laps)
        return [Car("", check_namespace(opts.namespace), opts, params, Scenario.from_params(params),
                    write_params_file(params, out / "params.yaml"), out)]
    if opts.cars < 1:
        raise ConfigError(f"--cars {opts.cars}: at least 1")
    unknown = sorted(set(opts.car_options) - set(range(1, opts.cars + 1)))
    if unknown:
        raise ConfigError(f"--car-args for car {unknown[0]}: the run has cars 1..{opts.cars}")
    if opts.namespace != "/" or opts.compose or opts.link or opts.foxglove_port is not None:
        raise ConfigError("--cars runs each car in /car1, /car2, ...: not with --namespace, --compose, "
                          "--link-drop/--link-delay or --foxglove")
    cars = []
    for i in range(1, opts.cars + 1):
        own = dict(opts.car_options.get(i, {}))
        own["overrides"] = {**opts.overrides, **own.get("overrides", {})}
        car_opts = replace(opts, **own)
        params = resolve_params(car_opts.scenario, car_opts.controller, car_opts.plant, car_opts.track,
                                car_opts.window, car_opts.overrides, car_opts.laps)
        label = f"car{i}"
        cars.append(Car(label, f"/{label}", car_opts, params, Scenario.from_params(params),
                        write_params_file(params, out / label / "params.yaml"), out / label))
    return cars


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
            expected[name] = [f"{LINK_PREFIX}/{t}" if t in topics else t for t in expected[name]]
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
    lap; without it, ``metrics`` is None and 0 means the plant finished. ``--cars N``: every car
    is scored (``OUT/carI/metrics.json``, run.json ``cars``), exit 0 only when every car
    completed; the result's ``metrics`` is then car label -> metrics."""
    if opts.compose and opts.link:
        raise ConfigError("--compose cannot go with --link-drop/--link-delay: the relay sits "
                          "between the loop's processes")
    out = Path(opts.out).resolve()
    bag_dir = out / "bag"
    if bag_dir.exists() and any(bag_dir.iterdir()):
        # a recorded bag is data, not an output to write over: --overwrite never removes one
        raise ConfigError(f"{bag_dir} already holds a bag, which --overwrite never replaces (a run's "
                          "record); use a new --out directory, or remove that bag first")
    cars = plan_cars(opts, out)
    (out / "logs").mkdir(parents=True, exist_ok=True)
    timeout = opts.timeout if opts.timeout is not None else max(
        120.0 + 20.0 * car.scenario.time_limit() for car in cars)

    run_id = new_run_id()
    children = plan_stack(opts, cars, bag_dir, out, run_id)
    lease = claim_domain(opts.domain_id) if opts.domain_id is not None else pick_domain_id()
    env = child_env(lease.domain_id)
    one = cars[0]
    run: dict[str, Any] = {"run_id": run_id, "scenario": one.opts.scenario, "controller": one.mode,
                           "plant": one.params["plant.model"],
                           "lockstep": not opts.realtime, "composed": opts.compose,
                           "domain_id": lease.domain_id,
                           "params_file": str(one.params_file), "bag": str(bag_dir),
                           "commands": {c.name: c.cmd for c in children}}
    if one.namespace != "/":
        run["namespace"] = one.namespace
    # per car: what run.json says of it (the run itself for one car)
    car_runs = [run] if not one.several else [
        {"namespace": car.namespace, "scenario": car.opts.scenario, "controller": car.mode,
         "plant": car.params["plant.model"], "params_file": str(car.params_file)} for car in cars]
    if one.several:
        run["cars"] = {car.label: r for car, r in zip(cars, car_runs)}
    status = "not started"
    failed = None
    t0 = time.perf_counter()
    info: dict[str, Any] = {"t0": t0}
    car_infos = [info] if not one.several else [{} for _ in cars]

    def on_sigterm(signum, frame):  # stop the children like on Ctrl-C, never orphan them
        raise KeyboardInterrupt

    old_term = signal.signal(signal.SIGTERM, on_sigterm)
    interrupted = False
    try:
        status, failed, t_run = _supervise(children, lease.domain_id, cars, car_infos, timeout, opts, info,
                                           start=lambda: [c.start(env, out) for c in children],
                                           probe=opts.domain_id is not None)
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
    for r, i in zip(car_runs, car_infos):
        if "safe_stop" in i:
            r["safe_stop"] = i["safe_stop"]
        if i.get("timing") is not None:
            r["timing"] = i["timing"]  # the plant's last 1 Hz /plant/timing
    if interrupted:
        run["completed"] = False
        _write_run_json(out, run)
        return LaunchResult(130, status, None, run)
    if failed is not None:
        for car, r in zip(cars, car_runs):
            _check_commands_recorded(bag_dir, car.namespace, r)
        run["failed_node"] = failed
        run["completed"] = False
        run["failure"] = status
        _write_run_json(out, run)
        return LaunchResult(1, status, None, run, failed)
    # from the start of the launch to the first control step (process start, graph, /plant/start)
    run["startup_s"] = info.get("startup_s")
    run["run_wall_time_s"] = t_run
    all_ok = True
    scored: dict[str, Any] = {}
    for car, r, i in zip(cars, car_runs, car_infos):
        sim_end = i.get("sim_end", 0.0)
        r["status"] = i.get("status", status)
        r["sim_time_s"] = sim_end
        # the plant's deadline counts (/plant/timing): command later than its period, worst
        # latency, measurements never answered
        r["timing"] = i.get("timing")
        if "stall_detected_after_s" in i:
            r["stall_detected_after_s"] = i["stall_detected_after_s"]
            r["unresponsive_node"] = i["unresponsive_node"]
            r["failure"] = i["failure"]
        r["wall_s_per_sim_s"] = t_run / sim_end if sim_end else None
        if score is None:  # not scored: the exit code says only whether the plant finished its run
            metrics, ok = None, True
        else:
            kwargs = {"namespace": car.namespace} if car.namespace != "/" else {}
            metrics = score(car.out, bag_dir, car.params_file, car.params, car.scenario, r,
                            lockstep=not opts.realtime, sim_end=sim_end, **kwargs)
            ok = metrics is not None and bool(metrics.get("completed"))
        car_ok = ok and r["status"].startswith(iface.STATUS_FINISHED)
        r["completed"] = car_ok
        if not car_ok:
            r.setdefault("failure", r["status"])
        all_ok = all_ok and car_ok
        scored[car.label] = metrics
    run["completed"] = all_ok
    if not all_ok:
        run.setdefault("failure", status)
    all_ok = _write_run_json(out, run) and all_ok
    metrics = scored[one.label] if not one.several else (
        None if score is None else scored)
    return LaunchResult(0 if all_ok else 1, status, metrics, run)


def commands_lost(bag_dir: Path, namespace: str = "/") -> dict[str, int] | None:
    """The commands the plant applied (the ``answered`` count of its last /plant/timing in the
    bag: the plant publishes one when stopped mid-run) that the bag lacks, as ``{topic: n}``
    (``{}``: none); None when the bag holds no /plant/timing to count against."""
    cmd_topic = iface.resolve(iface.TOPIC_COMMAND, namespace)
    timing_topic = iface.resolve(iface.TOPIC_TIMING, namespace)
    stamps: set[int] = set()
    applied = None
    for topic, _, _, msg in BagReader(bag_dir).messages([cmd_topic, timing_topic]):
        try:
            if topic == cmd_topic:
                stamps.add(codecs.command_from_msg(msg)[0])
            else:
                applied = int(codecs.timing_from_msg(msg)["answered"])
        except ValueError:
            continue
    if applied is None:
        return None
    lost = applied - len(stamps)
    return {cmd_topic: lost} if lost > 0 else {}


def _check_commands_recorded(bag_dir: Path, namespace: str, run: dict) -> None:
    """A run ended by a death: run.json ``messages_lost`` says whether the bag holds every
    command the plant applied (a warning on stderr when not)."""
    try:
        lost = commands_lost(bag_dir, namespace) if bag_dir.is_dir() and any(bag_dir.glob("*.mcap")) else None
    except (OSError, ValueError) as exc:
        run["analysis_error"] = str(exc)
        return
    if lost is None:
        return
    run["messages_lost"] = lost
    if lost:
        print(f"ptmpc launch: WARNING: the bag lacks commands the plant applied: {lost}", file=sys.stderr,
              flush=True)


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




def plan_stack(opts: LaunchOptions, cars: list[Car], bag_dir: Path, out: Path,
               run_id: str = "") -> list[Child]:
    """Every process of a run (none started): :func:`plan_children` of its one car, or of each
    of ``--cars N`` (child names ``carI/<node>``, logs in ``logs/carI/``, each car's nodes with
    their own clock) with one recorder in ``/`` recording them all (with use_sim_time false: the
    cars' sim times differ, so its log times are wall times). ``run_id``: the launch's, every car's."""
    if not cars[0].several:
        car = cars[0]
        return plan_children(opts, car.mode, car.params_file, bag_dir, out, namespace=car.namespace,
                             run_id=run_id)
    name, module = NODES[0]
    items = node_parameters(cars[0].mode, bag_dir, opts.realtime,
                            recorded=[car.namespace for car in cars])[name]
    items += opts.node_params.get(name, [])
    children = [Child(name, node_command(module, name, None, items, sim_time=False),
                      out / "logs" / f"{name}.log", niceness=OBSERVER_NICENESS.get(name, 0))]
    for car in cars:
        (out / "logs" / car.label).mkdir(parents=True, exist_ok=True)
        children += plan_children(car.opts, car.mode, car.params_file, bag_dir, out, namespace=car.namespace,
                                  label=car.label, run_id=run_id)
    return children


def plan_children(opts: LaunchOptions, mode: str, params_file: Path, bag_dir: Path, out: Path, *,
                  namespace: str = "/", label: str = "", run_id: str = "") -> list[Child]:
    """The processes of a run (none started): :data:`~path_tracking_mpc.stack.node_table.NODES`
    with their node-local parameters, and the relay, the Foxglove bridge or the container the
    options ask for, every node in ``namespace``. ``label`` (a car of ``--cars N``): the
    processes are named ``label/<node>``, log to ``logs/label/``, run with ``-r
    /clock:=<namespace>/clock`` and without a recorder (:func:`plan_stack` starts one for all)."""
    extra = node_parameters(mode, bag_dir, opts.realtime, run_id=run_id)
    nodes = list(NODES) if not label else [n for n in NODES if n[0] != "bag_recorder"]
    remaps: dict[str, list[str]] = {}
    if opts.link:
        # the loop's hops through a lossy, slow relay; the recorder keeps what was published
        linked = _expected_subscriptions(mode, link=True)["link_relay"]
        nodes.insert(1, ("link_relay", "path_tracking_mpc.nodes.link_relay"))
        specs = [f"{t}:{iface.TOPIC_TYPES[t]}" for t in linked]
        extra["link_relay"] = [f"topics:={specs}", f"prefix:={LINK_PREFIX}", f"drop:={float(opts.link_drop)}",
                               f"delay:={float(opts.link_delay)}", f"seed:={int(opts.link_seed)}"]
        for name, topics in LINKED_INPUTS.items():
            remaps[name] = [f"{t}:={LINK_PREFIX}/{t}" for t in topics if t in linked]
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
    own_clock = [clock_remap(namespace)] if label else []  # each car its own sim time
    logs = out / "logs" / label

    def child_name(name: str) -> str:
        return f"{label}/{name}" if label else name

    children = [Child(child_name(name), node_command(module, name, params_file, extra[name],
                                                     [*remaps.get(name, ()), *own_clock], namespace),
                      logs / f"{name}.log", niceness=OBSERVER_NICENESS.get(name, 0),
                      rt_priority=opts.rt_priority if opts.realtime and name in LOOP_CHAIN else 0)
                for name, module in nodes if not (opts.compose and name in LOOP_CHAIN)]
    if opts.compose:
        name = CONTAINER[0]
        children.append(Child(child_name(name), container_command(params_file, extra, namespace),
                              logs / f"{name}.log", rt_priority=opts.rt_priority if opts.realtime else 0))
    if not 0 <= opts.rt_priority <= 99:
        raise ConfigError(f"--rt-priority {opts.rt_priority}: SCHED_FIFO priorities are 1-99 (0 = off)")
    return children


def _dead(children: list[Child]) -> Child | None:
    for c in children:
        if c.poll() is not None:
            return c
    return None


class _CarWatch:
    """What the launcher follows of one car: its plant's /plant/status and /plant/timing, its
    /plant/start client, the answers of its nodes (:class:`~path_tracking_mpc.loop_timing.AnswerWatch`)."""

    def __init__(self, node, car: Car, info: dict):
        self.car, self.info = car, info
        # "plant": the plant's /plant/status; "status": the car's, the plant's until the launcher
        # gives its own verdict (a timeout, an unresponsive node), which the plant's never overwrites
        self.state = {"status": "", "plant": "", "t": 0.0, "s": 0.0, "verdict": False}
        self.watch: AnswerWatch | None = None
        ns = car.namespace
        self.sub_status = node.create_subscription(String, iface.resolve(iface.TOPIC_STATUS, ns),
                                                   self.on_status, iface.latched_qos())
        self.sub_timing = node.create_subscription(Float64MultiArray, iface.resolve(iface.TOPIC_TIMING, ns),
                                                   self.on_timing, iface.latched_qos())
        self.client = node.create_client(Trigger, iface.resolve(iface.SERVICE_START, ns))
        self.status_topic, self.timing_topic = self.sub_status.topic_name, self.sub_timing.topic_name
        self.service = self.client.srv_name
        self.identities: dict[str, dict[str, str]] = {}   # role -> its run/identity
        self.refused_node: str | None = None
        self.sub_identity = node.create_subscription(
            DiagnosticArray, iface.resolve(iface.TOPIC_RUN_IDENTITY, ns), self.on_identity, reader_qos())

    def on_identity(self, msg) -> None:
        """The car's verdict ``failed: parameter '...' differs: ...`` as soon as a node's shared
        parameters differ from the path publisher's (config.identity_difference, as the nodes do)."""
        self.identities.update(identities_from_msg(msg))
        ref = self.identities.get(REFERENCE_NODE)
        if ref is None or self.state["verdict"]:
            return
        for role, identity in sorted(self.identities.items()):
            diff = identity_difference(role, identity, REFERENCE_NODE, ref)
            if diff is not None:
                self.state["status"], self.state["verdict"] = f"failed: {diff}", True
                self.info["failure"] = f"{role} refused the lap: {diff}"
                self.refused_node = f"{self.car.label}/{role}" if self.car.label else role
                return

    @property
    def identified(self) -> bool:
        """The plant's and the path publisher's run/identity are here (compared before the start)."""
        return {REFERENCE_NODE, "plant_simulator"} <= set(self.identities)

    def on_status(self, msg) -> None:
        self.state["plant"] = msg.data
        if not self.state["verdict"]:
            self.state["status"] = msg.data

    def on_timing(self, msg) -> None:  # 1 Hz: progress and deadline counts (no per-step topic here)
        try:
            timing = codecs.timing_from_msg(msg)
        except ValueError:
            return
        self.state["t"], self.state["s"] = timing.pop("sim_time"), timing.pop("station")
        self.info["timing"] = timing
        if self.watch is not None:
            self.watch.on_plant(int(timing["answered"]), round(self.state["t"] * 1e9), time.monotonic())

    @property
    def done(self) -> bool:
        return self.state["status"].startswith(iface.STATUS_FINISHED) or self.state["verdict"]


def _supervise(children, domain_id: int, cars: list[Car], car_infos: list[dict], timeout: float,
               opts: LaunchOptions, info: dict, start: Callable[[], Any], probe: bool = False):
    """Foreign probe (``probe``: a domain the user chose), ``start`` of the processes, graph
    wait, start, progress, end. Returns (status, failed node, run wall time); each car's info gets
    its ``status`` and ``sim_end`` (the sim time of its last /plant/timing)."""

    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    profile = fastdds_profile()
    if profile:
        os.environ[FASTDDS_PROFILE_ENV] = profile
    ctx = Context()
    rclpy.init(context=ctx, domain_id=domain_id, signal_handler_options=SignalHandlerOptions.NO)
    node = rclpy.create_node("ptmpc_launcher", context=ctx)
    executor = make_executor(context=ctx)
    executor.add_node(node)
    watched = [_CarWatch(node, car, i) for car, i in zip(cars, car_infos)]
    by_namespace = {w.car.namespace: w for w in watched}

    def on_diagnostics(msg):  # 1 Hz per node: who is alive, and the last stamp it answered
        stamp = stamp_to_ns(msg.header.stamp.sec, msg.header.stamp.nanosec)
        for st in msg.status:
            ns, _, name = st.name.rpartition("/")  # the node's fully qualified name
            w = by_namespace.get(ns or "/")
            if w is not None and w.watch is not None:
                w.watch.on_node(name, stamp, time.monotonic())

    node.create_subscription(DiagnosticArray, iface.TOPIC_DIAGNOSTICS, on_diagnostics, diagnostics_qos())
    expected = _expected_graph(cars, opts.link)
    progress = None
    first = watched[0]
    sim_total = min(w.car.scenario.params.duration if w.car.scenario.params.duration > 0
                    else w.car.scenario.track.length for w in watched)
    timed = first.car.scenario.params.duration > 0
    try:
        # --- 0. nobody else in the domain's stack topics, then our processes ----------------------
        if probe:
            _refuse_foreign(executor, node, cars, opts.domain_id, before_start=True)
        start()
        # --- 1. graph connected ------------------------------------------------------------------
        deadline = time.monotonic() + opts.startup_timeout
        missing: list[str] = ["everything"]
        last_check = 0.0
        while True:
            executor.spin_once(timeout_sec=0.05)
            dead = _dead(children)
            if dead is not None:
                return _died(dead)[:3]
            if time.monotonic() - last_check < 0.05:
                continue
            last_check = time.monotonic()
            missing = _missing_connections(node, expected)
            for w in watched:
                if w.sub_status.get_publisher_count() < 1:
                    missing.append(f"ptmpc_launcher <- {w.status_topic}")
                if w.sub_timing.get_publisher_count() < 1:
                    missing.append(f"ptmpc_launcher <- {w.timing_topic}")
                if not w.client.service_is_ready():
                    missing.append(f"service {w.service}")
                if not w.identified:
                    missing.append(f"ptmpc_launcher <- {w.sub_identity.topic_name} of plant_simulator and "
                                   f"{REFERENCE_NODE}")
            refusing = next((w for w in watched if w.refused_node is not None), None)
            if refusing is not None:  # one graph, two scenarios (or cars, tracks): never started
                return refusing.state["status"], refusing.refused_node, 0.0
            if not missing:
                _refuse_foreign(executor, node, cars, domain_id, before_start=False)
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
        futures = [(w, w.client.call_async(Trigger.Request())) for w in watched]
        deadline = time.monotonic() + 30.0
        while not all(f.done() for _, f in futures):
            executor.spin_once(timeout_sec=0.05)
            dead = _dead(children)
            if dead is not None:
                return _died(dead)[:3]
            if time.monotonic() > deadline:
                late = next(w for w, f in futures if not f.done())
                raise LaunchError(f"{late.service} did not answer within 30 s")
        for w, f in futures:
            if not f.result().success:
                raise LaunchError(f"{w.service} refused: {f.result().message}")
        t_start = time.perf_counter()
        info["startup_s"] = t_start - info["t0"]
        unit = "s" if timed else "m"
        progress = _Progress(sim_total, unit, opts.progress)
        # --- 3. run -------------------------------------------------------------------------------
        deadline = time.monotonic() + timeout
        intruders = _IntruderWatch(node, cars, opts.allowed_publishers)
        for w in watched:
            chain = ["condition_classifier", "mpc_controller"] if w.car.mode == "switched" else \
                ["mpc_controller"]
            w.watch = AnswerWatch(opts.stall_timeout, chain, time.monotonic(), lockstep=not opts.realtime)
        while not all(w.done for w in watched):
            executor.spin_once(timeout_sec=0.05)
            dead = _dead(children)
            if dead is not None:
                if opts.realtime:
                    w = _car_of(dead, watched)
                    _let_the_watchdog_stop_the_car(executor, children, dead.name, w.state, w.info,
                                                   f"died (exit code {dead.poll()})")
                return _died(dead)[:3]
            progress.update(min(w.state["t"] if unit == "s" else w.state["s"] for w in watched))
            now = time.monotonic()
            refusing = next((w for w in watched if w.refused_node is not None), None)
            if refusing is not None:
                return refusing.state["status"], refusing.refused_node, time.perf_counter() - t_start
            foreign = intruders.check(now)
            if foreign:
                # one run per domain, while it runs too: nobody can tell their messages from ours
                why = f"foreign publisher in ROS domain {domain_id}: {', '.join(foreign)}"
                for w in watched:
                    w.state["status"], w.state["verdict"] = f"failed: {why}", True
                info["failure"] = (f"{why}; its messages reach the run's nodes (another run, a replay, a "
                                   "node of yours: --allow-publisher NODE admits it)")
                print(f"ptmpc launch: failed: {info['failure']}; stopping the stack", file=sys.stderr,
                      flush=True)
                return f"failed: {why}", None, time.perf_counter() - t_start
            for w in watched:
                if not w.done and w.watch.unresponsive(now) is not None:
                    # every process is alive but the plant gets no answer (a measurement nobody
                    # answers, a node stopped or stuck); real time: the watchdog brakes meanwhile
                    _unresponsive(w.watch, now, w.state, w.info, opts, w.car.label)
                    if opts.realtime:
                        _let_the_watchdog_stop_the_car(executor, children, w.info["unresponsive_node"],
                                                       w.state, w.info)
            if now > deadline:
                for w in watched:
                    if not w.done:
                        w.state["status"], w.state["verdict"] = f"timeout after {timeout:.0f} s wall", True
                break
        t_run = time.perf_counter() - t_start
        for w in watched:
            if w.state["status"].startswith(iface.STATUS_FINISHED) and w.watch.unresponsive(time.monotonic()):
                # finished, but not under control: the last stall_timeout seconds went unanswered
                _unresponsive(w.watch, time.monotonic(), w.state, w.info, opts, w.car.label)
        # Let the recorder take the last messages before everybody is stopped.
        settle = time.monotonic() + 1.0
        while time.monotonic() < settle:
            executor.spin_once(timeout_sec=0.05)
        dead = _dead(children)
        if dead is not None:
            return _died(dead)[:3]
        for w in watched:
            w.info["status"], w.info["sim_end"] = w.state["status"], w.state["t"]
        if len(watched) == 1 and not first.car.several:
            return first.state["status"], None, t_run
        return "; ".join(f"{w.car.label}: {w.state['status']}" for w in watched), None, t_run
    finally:
        if progress is not None:
            progress.close()
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown(context=ctx)


def _car_of(child: Child, watched: list[_CarWatch]) -> _CarWatch:
    """The car a process belongs to (``carI/<node>``; the shared recorder: the first car)."""
    label = child.name.partition("/")[0] if "/" in child.name else ""
    return next((w for w in watched if w.car.label == label), watched[0])


def _unresponsive(watch: AnswerWatch, now: float, state: dict, info: dict, opts: LaunchOptions,
                  label: str = "") -> None:
    """The run's (the car's) verdict when the plant took no answer for ``--stall-timeout`` s:
    ``failed: <node> unresponsive`` (exit 1), never ``finished``, with the why in run.json."""
    name = watch.unresponsive(now) or watch.culprit(now)
    name = f"{label}/{name}" if label else name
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


def _expected_graph(cars: list[Car], link: bool) -> dict[tuple[str, str], list[str]]:
    """(node namespace, node name) -> the fully qualified topics it subscribes before the start:
    each car's nodes in its namespace; the recorder in the car's namespace, or in ``/`` recording
    every car of ``--cars N``."""
    out: dict[tuple[str, str], list[str]] = {}
    for car in cars:
        names = car_topics(car.namespace, own_clock=car.several)
        for name, topics in _expected_subscriptions(car.mode, link).items():
            key = ("/" if car.several and name == "bag_recorder" else car.namespace, name)
            out.setdefault(key, []).extend(names.get(t) or iface.resolve(t, car.namespace) for t in topics)
    return out


#: wall seconds the launcher listens to a domain the user chose before it starts a node there:
#: long enough for DDS discovery (on localhost, a participant announces itself within ~0.1 s)
FOREIGN_PROBE_S = 1.0
#: every name a node of the stack can have (any process, ``--compose`` and the optional nodes too)
STACK_NODE_NAMES = frozenset({name for name, _ in NODES} | {"link_relay", "foxglove_live"})
#: topics every ROS node publishes: no sign of a foreign stack
_ANY_NODE_TOPICS = (iface.TOPIC_DIAGNOSTICS, iface.TOPIC_PARAMETER_EVENTS)


def _stack_topics(cars: list[Car]) -> list[str]:
    """The fully qualified topics the run's nodes publish (the recorder reads them all)."""
    topics = {fq for car in cars for name, fq in car_topics(car.namespace, own_clock=car.several).items()
              if name not in _ANY_NODE_TOPICS}
    linked = {f"{iface.resolve(LINK_PREFIX, car.namespace)}/{t}" for car in cars
              for topics_in in LINKED_INPUTS.values() for t in topics_in}
    return sorted(topics | linked)


def foreign_nodes(node, cars: list[Car], before_start: bool) -> list[str]:
    """Who in the domain is not this run: before the start, any publisher of the stack's topics
    and any node named like one of the stack's (or another launcher); after, any publisher of
    them that is not one of the run's nodes, or one of its names twice (a second stack)."""
    ours = {("/" if car.several and n == "bag_recorder" else car.namespace, n)
            for car in cars for n in STACK_NODE_NAMES}
    found = []
    if before_start:
        names = node.get_node_names_and_namespaces()
        found += [_fq(ns, n) for n, ns in names if (ns, n) in ours]
        if sum(1 for n, _ in names if n == node.get_name()) > 1:
            found.append(f"another {node.get_name()}")
    for topic in _stack_topics(cars):
        seen: set[tuple[str, str]] = set()
        for i in node.get_publishers_info_by_topic(topic):
            key = (i.node_namespace, i.node_name)
            if before_start or key not in ours or key in seen:
                found.append(f"{_fq(*key)} (publishing {topic})")
            seen.add(key)
    return sorted(set(found))


class _IntruderWatch:
    """While the run runs: :func:`foreign_nodes` every :data:`INTRUDER_CHECK_S`, less the allowed
    (``--allow-publisher``); a finding is the verdict once a second look confirms it (an endpoint
    of ours re-announced). A publisher whose node DDS has not named yet (``_NODE_NAME_UNKNOWN_``:
    an allowed node may be one) is the verdict only once it has stayed unnamed for
    :data:`UNNAMED_PUBLISHER_GRACE_S`. ``check(now)`` returns it, or []."""

    def __init__(self, node, cars: list[Car], allowed: Sequence[str]):
        self.node, self.cars, self.allowed = node, cars, set(allowed)
        self.next = 0.0
        self.first_seen: dict[str, float] = {}  # finding -> when it was first seen, while it lasts

    def check(self, now: float) -> list[str]:
        if now < self.next:
            return []
        self.next = now + INTRUDER_CHECK_S
        found = {f for f in foreign_nodes(self.node, self.cars, before_start=False)
                 if not {_publisher_of(f), _publisher_of(f).rpartition("/")[2]} & self.allowed}
        self.first_seen = {f: self.first_seen.get(f, now) for f in found}
        return sorted(f for f, t0 in self.first_seen.items()
                      if t0 < now and (iface.UNNAMED_NODE not in f or now - t0 >= UNNAMED_PUBLISHER_GRACE_S))


def _publisher_of(finding: str) -> str:
    """The node of a :func:`foreign_nodes` finding (``/ns/name (publishing /topic)``)."""
    return finding.partition(" (publishing ")[0]


#: wall seconds between two looks for a foreign publisher while the run runs
INTRUDER_CHECK_S = 0.5
#: wall seconds an unnamed publisher of the stack's topics may stay unnamed before it is an
#: intruder: on a loaded 2-core machine an allowed node's name came later than 0.5 s (CI,
#: 2026-12-21: the fault injector failed a run as a foreign publisher)
UNNAMED_PUBLISHER_GRACE_S = 3.0


def _fq(namespace: str, name: str) -> str:
    return f"{namespace.rstrip('/')}/{name}"


def _refuse_foreign(executor, node, cars: list[Car], domain_id: int | None, before_start: bool) -> None:
    """One run per domain: ConfigError (exit 2) naming whoever else is on the stack's topics;
    before the start, after listening :data:`FOREIGN_PROBE_S` for discovery."""
    t_end = time.monotonic() + (FOREIGN_PROBE_S if before_start else 0.0)
    while True:
        found = foreign_nodes(node, cars, before_start)
        if found or time.monotonic() >= t_end:
            break
        executor.spin_once(timeout_sec=0.05)
    # DDS can report an endpoint before its node's name: wait up to 2 s for the name to say who
    named_by = time.monotonic() + 2.0
    while found and any(iface.UNNAMED_NODE in f for f in found) and time.monotonic() < named_by:
        executor.spin_once(timeout_sec=0.05)
        found = foreign_nodes(node, cars, before_start) or found
    if found:
        raise ConfigError(f"ROS domain {domain_id} is in use by a node that is not this run: "
                          f"{', '.join(found)}; "
                          "one run per domain - stop it, or pass another --domain-id (or none)")


def _missing_connections(node, expected: Mapping[tuple[str, str], list[str]]) -> list[str]:
    missing = []
    for topic in sorted({t for topics in expected.values() for t in topics}):
        subs = {(i.node_namespace, i.node_name) for i in node.get_subscriptions_info_by_topic(topic)}
        for (ns, name), topics in expected.items():
            if topic in topics and (ns, name) not in subs:
                missing.append(f"{name if ns == '/' else ns + '/' + name} <- {topic}")
    return missing


# --- CLI ---------------------------------------------------------------------------------------

def _add_car_arguments(p, scenario: str | None = "circle") -> None:
    """The options that say what one car runs (also each car's own, in ``--car-args``: no defaults)."""
    p.add_argument("--scenario", **({} if scenario is None else {"default": scenario}),
                   help="circle | normal | aggressive (config/scenarios)")
    p.add_argument("--controller", choices=list(CONTROLLERS),
                   help="mpc.mode: an MPC or a baseline (default: the params file's)")
    p.add_argument("--plant", choices=["bicycle", "double_track"])
    p.add_argument("--track", help="clothoid table, x-y CSV, GPX or KML (default: the scenario's)")
    p.add_argument("--window", nargs=2, type=float, metavar=("S0", "S1"))
    p.add_argument("--laps", type=int, metavar="N",
                   help="the track is a closed circuit: drive it whole, N times (scenario.closed)")
    p.add_argument("--duration", type=float, help="override scenario.duration (s)")
    p.add_argument("--params", nargs="+", metavar="FILE",
                   help="ROS parameter files applied over the shipped ones (e.g. another car)")


def car_arguments_parser():
    """The parser of one ``--car-args`` item's options (only those given are set)."""
    # argparse on use: the launcher's module is imported by code that never parses arguments
    import argparse

    p = argparse.ArgumentParser(prog="ptmpc launch --car-args", add_help=False,
                                argument_default=argparse.SUPPRESS, exit_on_error=False)
    _add_car_arguments(p, scenario=None)
    return p


def add_arguments(p) -> None:
    _add_car_arguments(p)
    p.add_argument("--realtime", action="store_true", help="real-time plant instead of lockstep")
    p.add_argument("--out", required=True, help="run directory (params.yaml, logs/, bag/, metrics.json)")
    p.add_argument("--timeout", type=float, help="wall seconds for the run (default 120 + 20 x time limit)")
    p.add_argument("--namespace", default="/", metavar="NS",
                   help="run every node of the stack under the ROS namespace NS (/NS/vehicle/odometry, "
                        "/NS/plant/start, ...; /clock, /diagnostics stay global)")
    p.add_argument("--cars", type=int, default=0, metavar="N",
                   help="N cars in one domain, car I in the namespace /carI with its own plant and clock "
                        "(/carI/clock), all recorded in one bag; each car scored (OUT/carI/metrics.json)")
    p.add_argument("--car-args", action="append", default=[], metavar="I:OPTIONS",
                   help="with --cars: what car I runs instead of the run's options, e.g. "
                        "'2:--scenario aggressive --controller switched' (--scenario, --controller, --plant, "
                        "--track, --window, --laps, --duration, --params); repeatable")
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
    p.add_argument("--allow-publisher", action="append", default=[], metavar="NODE",
                   help="a node that is not the stack's but may publish on its topics while it runs (its "
                        "name, or /ns/name); anyone else is another run: the run ends 'failed: foreign "
                        "publisher ...' (exit 1); repeatable")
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


