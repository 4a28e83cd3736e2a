"""Metrics of a ROS run computed from its bag, in the schema of the in-process experiments.

:func:`measurements_from_bag` rebuilds one :class:`~path_tracking_mpc.measurement.Measurement`
per stamp from /vehicle/odometry + /vehicle/imu + /vehicle/steering (the first message of each
stamp: lockstep resends repeat a stamp with identical content). :func:`run_metrics_from_bag`
cuts them with the scenario's end rule (:func:`~path_tracking_mpc.metrics.trace_from_measurements`)
and computes :func:`~path_tracking_mpc.metrics.fig4_metrics` for the ``circle`` scenario, else
:func:`~path_tracking_mpc.metrics.table3_metrics` plus the solve times. The QP status counts and
solve times come from /control/mpc_step (:func:`mpc_steps_from_bag`; bags recorded before it
existed carry the same values as strings on /control/diagnostics, which is read instead),
counting one status per answered stamp before the end step (the in-process runner does not
answer the measurement that ends the run).

A bag of several cars (``ptmpc launch --cars N``) holds each car's topics under its namespace
(``/car1/vehicle/odometry``, ...): :func:`car_namespaces` finds them, and every function here
takes the ``namespace`` of the car to read (``/``, the default: a one-car bag, old bags too).
"""

from __future__ import annotations

import json
import math
import sys
import tempfile
from collections import Counter
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from ..bag.reader import BagReader, read_metadata
from ..bag.writer import write_metadata_yaml
from ..config import (
    ADDED,
    MOVED,
    SCHEMA,
    ConfigError,
    as_params,
    default_config_dir,
    default_param_files,
    load_params,
    read_param_file,
)
from ..measurement import Measurement
from ..metrics import fig4_metrics, table3_metrics, trace_from_measurements
from ..ros import codecs
from ..ros import interface as iface
from ..ros.cdr import read_stamp_ns
from ..ros.lockstep import MEASUREMENT_PARTS, measurement_from_parts, read_measurement_part
from ..scenario import Scenario

FIG4_SCENARIOS = ("circle",)
#: metadata.yaml custom_data key holding the run's merged parameter file
PARAMS_KEY = "path_tracking_mpc/params.yaml"


def params_key(namespace: str = "/") -> str:
    """The ``custom_data`` key of a car's parameter file: :data:`PARAMS_KEY` for ``/``, else
    ``path_tracking_mpc/car1/params.yaml``."""
    ns = namespace.strip("/")
    return PARAMS_KEY if not ns else f"path_tracking_mpc/{ns}/params.yaml"


def car_namespaces(bag_dir) -> list[str]:
    """The namespaces of the cars in a bag, sorted (``car10`` after ``car9``): where a
    ``vehicle/odometry`` topic is; ``["/"]`` for a one-car bag (or a bag without odometry)."""
    suffix = iface.resolve(iface.TOPIC_ODOMETRY)
    found = [t[:-len(suffix)] or "/" for t in BagReader(bag_dir).topics() if t.endswith(suffix)]

    def order(ns: str):
        head = ns.rstrip("0123456789")
        return (head, int(ns[len(head):]) if ns != head else -1, ns)

    return sorted(found, key=order) or ["/"]


def store_params_in_bag(bag_dir, params_text: str, namespace: str = "/") -> bool:
    """Put the run's (the car's) parameter file into the bag's ``metadata.yaml`` ``custom_data``
    (after the recorder closed it). Returns False when the bag has no metadata.yaml."""
    info = read_metadata(bag_dir)
    if info is None:
        return False
    custom = dict(info.get("custom_data") or {})
    custom[params_key(namespace)] = params_text
    info["custom_data"] = custom
    write_metadata_yaml(bag_dir, info)
    return True


def params_from_bag(bag_dir, overrides: Mapping[str, Any] | None = None,
                    fill_scenario: str | None = None, *, namespace: str = "/") -> dict:
    """The parameters of a run (of the car in ``namespace``): ``custom_data`` of the bag, else
    ``params.yaml`` beside it (``car1/params.yaml`` for ``/car1``) (:func:`stored_params`)."""
    return stored_params(bag_dir, overrides, fill_scenario, namespace=namespace)[0]


def stored_params(bag_dir, overrides: Mapping[str, Any] | None = None,
                  fill_scenario: str | None = None, *, namespace: str = "/") -> tuple[dict, list[str]]:
    """(parameters, the names taken from the shipped config) of a run's bag (of the car in
    ``namespace``): ``custom_data`` of the bag, else ``params.yaml`` beside it. ``overrides`` (e.g.
    of ``--params`` files) apply before validation, so they may supply what the bag lacks.
    ``fill_scenario``: a bag of a real car may hold only ``vehicle.*``, or no parameters at all;
    what it lacks comes from the shipped vehicle.yaml, controller.yaml and
    ``scenarios/<fill_scenario>.yaml`` (without it, a bag with no parameters is refused and its
    ``scenario.*`` must be there)."""
    text = ((read_metadata(bag_dir) or {}).get("custom_data") or {}).get(params_key(namespace))
    if text is None:
        beside = Path(bag_dir).parent / namespace.strip("/") / "params.yaml"
        if beside.is_file():
            return _stored_params(beside, bag_dir, overrides, fill_scenario)
        if fill_scenario is None:
            raise ConfigError(f"{bag_dir}: no parameters in the bag metadata and no {beside}")
        return _stored_params(None, bag_dir, overrides, fill_scenario)
    with tempfile.TemporaryDirectory() as d:
        f = Path(d) / "params.yaml"
        f.write_text(text)
        return _stored_params(f, bag_dir, overrides, fill_scenario)


def _stored_params(path: Path | None, bag_dir, overrides: Mapping[str, Any] | None = None,
                   fill_scenario: str | None = None) -> tuple[dict, list[str]]:
    """A run's stored parameters (``path``; None: the bag has none) with ``overrides``, validated.
    A bag of an older version: moved names renamed and added parameters given the value its run
    had (config.MOVED, config.ADDED); a parameter that came later still, e.g. a baseline's gain
    in a bag that ran an MPC mode, is taken from the shipped vehicle.yaml / controller.yaml (and
    the ``fill_scenario`` file), and stderr names it. A section the stored parameters lack
    entirely (a real car's bag with only ``vehicle.*``) is not an older bag: ADDED does not apply
    there, the shipped files fill it."""
    files = [path] if path is not None else []
    overrides = dict(overrides or {})
    try:
        return load_params(files, overrides, migrate=True), []
    except ConfigError as exc:
        if "missing parameter" not in str(exc):
            raise
    d = default_config_dir()
    shipped = [d / "vehicle.yaml", d / "controller.yaml"]
    if fill_scenario is not None:
        shipped.append(default_param_files(fill_scenario, d)[-1])
    raw = {MOVED.get(k, k) for k in read_param_file(path)} if path is not None else set()
    sections = {k.split(".")[0] for k in raw}
    stored = raw | set(overrides) | {k for k in ADDED if k.split(".")[0] in sections}
    filled = sorted({k for f in shipped for k in read_param_file(f) if k in SCHEMA and k not in stored})
    # what the bag lacks of ADDED is the value its run had, over the shipped files (which may have
    # changed it since: the shipped classifier weighs grip use, an old run's did not)
    added = {k: v for k, v in ADDED.items() if k not in raw and k.split(".")[0] in sections}
    out = load_params(shipped + files, {**added, **overrides}, migrate=True)
    if filled:
        print(f"ptmpc: note: {bag_dir}: parameters the bag lacks taken from the shipped config: "
              f"{_names_by_section(filled)}", file=sys.stderr)
    return out, filled


def _names_by_section(names: list[str]) -> str:
    """``names`` with every section given whole written ``section.*``."""
    out = []
    for sec in dict.fromkeys(n.split(".")[0] for n in names):
        everything = [n for n in SCHEMA if n.split(".")[0] == sec]
        mine = [n for n in names if n.split(".")[0] == sec]
        out += [f"{sec}.*"] if set(everything) <= set(mine) else mine
    return ", ".join(out)


def first_per_stamp(bag_dir, topic: str, decode, namespace: str = "/") -> dict[int, Any]:
    """stamp -> the value ``decode`` gives for the first message of each stamp on ``topic`` (an
    interface name, resolved in ``namespace``; {} when the bag lacks the topic). ``decode(msg)``
    returns ``(stamp_ns, value)``, or None to skip a message (one that does not decode: it does
    not count as its stamp's first)."""
    out: dict[int, Any] = {}
    topic = iface.resolve(topic, namespace)
    reader = BagReader(bag_dir)
    if topic not in reader.topics():
        return out
    for _, _, _, msg in reader.messages([topic]):
        item = decode(msg)
        if item is not None:
            out.setdefault(item[0], item[1])
    return out


def _by_stamp(bag_dir, topic: str, namespace: str = "/") -> dict[int, Any]:
    """First message of each header stamp on ``topic``."""
    return first_per_stamp(bag_dir, topic, lambda msg: (codecs.header_stamp_ns(msg), msg), namespace)


def topic_counts(bag_dir, namespace: str | None = None) -> dict[str, int]:
    """Messages per topic in the bag (from the MCAP summary); with ``namespace`` (not ``/``) only
    that car's topics and the global ones (/diagnostics, ...)."""
    prefix = None if namespace in (None, "/") else namespace.rstrip("/") + "/"
    return {name: info.count for name, info in sorted(BagReader(bag_dir).topics().items())
            if prefix is None or name.startswith(prefix) or name in iface.GLOBAL_TOPICS}


#: the per-step topics of a lockstep run: one message (at least) per measurement stamp
PER_STEP_TOPICS = (iface.TOPIC_ODOMETRY, iface.TOPIC_IMU, iface.TOPIC_STEERING,
                   iface.TOPIC_TIRE_UTILIZATION)
ANSWER_TOPICS = (iface.TOPIC_COMMAND, iface.TOPIC_MPC_STEP, iface.TOPIC_PREDICTED_PATH)


def missing_stamps(bag_dir, sample_time: float, mode: str,
                   last_stamp_ns: int | None = None, namespace: str = "/") -> dict[str, int]:
    """Per per-step topic (its name in the bag), how many stamps of the run's measurement grid (0
    .. the last measurement: ``last_stamp_ns``, e.g. the plant's final /plant/timing, else the
    last recorded odometry) the bag lacks: 0 everywhere on a run that recorded everything.
    Commands and the classifier's condition answer every measurement but the last one."""
    reader = BagReader(bag_dir)
    stamps: dict[str, set[int]] = {}
    names = [*PER_STEP_TOPICS, *ANSWER_TOPICS, *((iface.TOPIC_CONDITION,) if mode == "switched" else ())]
    topics = [iface.resolve(t, namespace) for t in names]
    per_step = {iface.resolve(t, namespace) for t in PER_STEP_TOPICS}
    utilization = iface.resolve(iface.TOPIC_TIRE_UTILIZATION, namespace)
    present = reader.topics()
    for raw in reader.raw_messages([t for t in topics if t in present]):
        try:
            stamps.setdefault(raw.topic, set()).add(read_stamp_ns(raw.data, raw.msg_type))
        except ValueError:
            continue  # not one of the run's messages (junk a fault test injected)
    odom = stamps.get(iface.resolve(iface.TOPIC_ODOMETRY, namespace), set())
    if not odom and last_stamp_ns is None:
        return {t: -1 for t in topics}
    ts_ns = round(sample_time * 1e9)
    n = round((max(odom) if last_stamp_ns is None else last_stamp_ns) / ts_ns) + 1
    out = {}
    for t in topics:
        if t == utilization and t not in stamps:
            continue  # a plant that does not model it (bicycle) publishes none
        want = n if t in per_step else n - 1
        out[t] = want - len({s for s in stamps.get(t, set()) if s % ts_ns == 0 and s // ts_ns < want})
    return out


def measurements_from_bag(bag_dir, sample_time: float | None = None,
                          namespace: str = "/") -> list[Measurement]:
    """One Measurement per stamp that has odometry, imu and steering, in stamp order, read and
    checked as the nodes read them (:func:`~path_tracking_mpc.ros.lockstep.read_measurement_part`):
    a message that is malformed, in the wrong frame or implausible is skipped, and so is a stamp
    off the plant's ``sample_time`` grid when given. So junk injected on the sensor topics
    (``ptmpc faults``) never enters the metrics; the first usable part per stamp counts."""
    reader = BagReader(bag_dir)
    present = reader.topics()
    names = {iface.resolve(t, namespace): t for t in MEASUREMENT_PARTS}
    topics = [t for t in names if t in present]
    ts_ns = round(sample_time * 1e9) if sample_time else None
    parts: dict[int, dict[str, Any]] = {}
    if len(topics) == len(MEASUREMENT_PARTS):
        for raw in reader.raw_messages(topics):
            try:
                part, stamp, fields = read_measurement_part(names[raw.topic], raw.data)
            except ValueError:
                continue
            if ts_ns and stamp % ts_ns:
                continue
            entry = parts.setdefault(stamp, {})
            if part in entry:
                continue
            if part == "steering" and not math.isfinite(fields):
                continue
            entry[part] = fields
    out = []
    for stamp in sorted(parts):
        e = parts[stamp]
        if len(e) == 3:
            m = measurement_from_parts(stamp, e["odometry"], e["imu"], e["steering"])
            if m.implausible_field() is None:
                out.append(m)
    return out


def utilization_from_bag(bag_dir, namespace: str = "/") -> dict[int, tuple[float, float]]:
    """stamp -> (front, rear) tire utilization from /plant/tire_utilization (empty if absent)."""
    def decode(msg):
        stamp, front, rear = codecs.utilization_from_msg(msg)
        return stamp, (front, rear)

    return first_per_stamp(bag_dir, iface.TOPIC_TIRE_UTILIZATION, decode, namespace)


def mpc_steps_from_bag(bag_dir, namespace: str = "/") -> dict[int, dict[str, Any]]:
    """stamp -> the /control/mpc_step row (:func:`~path_tracking_mpc.ros.codecs.mpc_step_from_msg`:
    ``qp_status`` and ``tracking_error`` as strings), first row per stamp. An old bag without the
    topic: the same values parsed from its /control/diagnostics strings."""
    reader = BagReader(bag_dir)
    topics = reader.topics()
    out: dict[int, dict[str, Any]] = {}
    if iface.resolve(iface.TOPIC_MPC_STEP, namespace) in topics:
        def decode(msg):
            row = codecs.mpc_step_from_msg(msg)
            return row["stamp_ns"], row

        out = first_per_stamp(bag_dir, iface.TOPIC_MPC_STEP, decode, namespace)
    elif iface.resolve(iface.LEGACY_TOPIC_CONTROL_DIAGNOSTICS) in topics:  # old bags: one car
        for stamp, msg in _by_stamp(bag_dir, iface.LEGACY_TOPIC_CONTROL_DIAGNOSTICS).items():
            values = codecs.legacy_diagnostics_values(msg)
            if values is not None:
                out[stamp] = values
    return out


def _load_params(bag_dir, params, namespace: str = "/") -> dict:
    if params is None:
        return params_from_bag(bag_dir, namespace=namespace)
    if isinstance(params, Mapping):
        return dict(params)
    return load_params([Path(params)])


def scenario_from_bag(bag_dir, params, namespace: str = "/"):
    """The run's scenario from the bag alone: the track and the speed profile from their latched
    topics (/planning/track, /planning/speed_profile, bit-identical to what the nodes used), the
    end rule and start from the stored ``scenario.*`` parameters. A bag copied to another
    machine needs neither the track file nor the config. Bags without those topics fall back to
    the parameters (the track file must then exist)."""
    reader = BagReader(bag_dir)
    topics = reader.topics()
    p = as_params(params)
    track = iface.resolve(iface.TOPIC_TRACK, namespace)
    profile = iface.resolve(iface.TOPIC_SPEED_PROFILE, namespace)
    if track in topics and profile in topics:
        # the first valid message of each (what the nodes kept: an invalid one never replaces it)
        parse = {track: codecs.track_from_msg, profile: codecs.profile_from_msg}
        first = {}
        for topic, _, _, msg in reader.messages([track, profile]):
            if topic in first:
                continue
            try:
                first[topic] = parse[topic](msg)
            except ValueError:
                continue
            if len(first) == 2:
                break
        if len(first) == 2:
            return Scenario.from_parts(p.scenario, first[track], first[profile])
    return Scenario.from_params(p)


def run_metrics_from_bag(bag_dir, params=None, scenario=None, namespace: str = "/") -> dict:
    """The metrics dict of one run (of the car in ``namespace``). ``params``: the flat dict, a
    params.yaml path, or None (the parameters stored with the bag, see :func:`params_from_bag`)."""
    params = _load_params(bag_dir, params, namespace)
    scenario = scenario or scenario_from_bag(bag_dir, params, namespace)
    ms = measurements_from_bag(bag_dir, params["mpc.sample_time"], namespace)
    if not ms:
        where = "" if namespace == "/" else f" of {namespace}"
        raise ValueError(f"{bag_dir}: no complete measurement{where} (odometry + imu + steering) in the bag")
    trace = trace_from_measurements(ms, scenario, utilization_from_bag(bag_dir, namespace))
    n = len(trace.time)
    answered = [m.stamp_ns for m in ms[:n - 1 if trace.end_reason != "incomplete" else n]]
    diags = mpc_steps_from_bag(bag_dir, namespace)
    counts = Counter(diags[s]["qp_status"] for s in answered if s in diags)
    missing = sum(1 for s in answered if s not in diags)
    if missing:
        counts["missing_diagnostics"] = missing
    if scenario.params.name in FIG4_SCENARIOS:
        return fig4_metrics(trace, qp_status_counts=dict(counts))
    out = table3_metrics(trace, dict(counts))
    times = np.array([diags[s]["solve_time_ms"] for s in answered if s in diags], dtype=float)
    out["solve_time_mean_ms"] = float(times.mean()) if times.size else float("nan")
    out["solve_time_max_ms"] = float(times.max()) if times.size else float("nan")
    return out


def in_process_metrics(result) -> dict:
    """The same dict for an in-process :class:`~path_tracking_mpc.studies.runner.RunResult`."""
    if result.scenario in FIG4_SCENARIOS:
        return result.fig4_metrics()
    out = result.table3_metrics()
    times = np.array(result.solve_times) * 1e3 if result.solve_times else np.full(1, np.nan)
    out["solve_time_mean_ms"] = float(times.mean())
    out["solve_time_max_ms"] = float(times.max())
    return out


def score_launched_run(out: Path, bag_dir: Path, params_file: Path, params: Mapping[str, Any], scenario,
                       run: dict, *, lockstep: bool, sim_end: float | None,
                       namespace: str = "/") -> dict | None:
    """The metrics of a finished ``ptmpc launch`` run (of its car in ``namespace``), from its bag
    (the launcher's :data:`~path_tracking_mpc.stack.launcher.Scorer`): stores the parameter file
    in the bag, writes ``out/metrics.json``, and adds the topic counts and, in lockstep (where
    every stamp of every per-step topic must be in the bag), the lost samples to ``run``. A bag
    that cannot be read gives None and ``run["analysis_error"]``."""
    try:
        store_params_in_bag(bag_dir, Path(params_file).read_text(), namespace)
        metrics = run_metrics_from_bag(bag_dir, params, scenario, namespace)
        run["topic_counts"] = topic_counts(bag_dir, namespace)
        if lockstep:
            last = round(sim_end * 1e9) if sim_end else None  # the plant's final /plant/timing
            lost = {t: n for t, n in missing_stamps(bag_dir, params["mpc.sample_time"], params["mpc.mode"],
                                                    last, namespace).items() if n}
            run["messages_lost"] = lost
            if lost:
                print(f"ptmpc launch: WARNING: the bag lacks samples of a lockstep run: {lost}",
                      file=sys.stderr, flush=True)
        (Path(out) / "metrics.json").write_text(json.dumps(metrics, indent=2))
    except (OSError, ValueError) as exc:
        run["analysis_error"] = str(exc)
        return None
    return metrics
