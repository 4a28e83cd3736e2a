"""What the fault matrix reads from a faulted run's bag: the loop's messages on the stamp grid,
the stamps lost around the fault, whether the car stopped safely, whether the bag opens.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from pathlib import Path

from mcap.reader import make_reader

from ..analysis.from_bag import PER_STEP_TOPICS, measurements_from_bag, scenario_from_bag
from ..bag.reader import BagReader
from ..measurement import implausible_command_field
from ..ros import codecs
from ..ros import interface as iface
from ..ros.cdr import read_odometry, read_stamp_ns
from ..ros.lockstep import MEASUREMENT_PARTS, read_measurement_part
from ..track import FrenetTracker


def _grid_messages(bag: Path, topics: list[str], ts_ns: int,
                   keep: Callable[[str, bytes], bool] | None = None) -> dict[str, dict[int, bytes]]:
    """topic (interface name) -> stamp -> the first message's bytes (the first one ``keep``
    accepts), for stamps on the plant's grid (a one-car bag: names in the root namespace)."""
    reader = BagReader(bag)
    present = reader.topics()
    names = {iface.resolve(t): t for t in topics}
    out: dict[str, dict[int, bytes]] = {t: {} for t in topics}
    for raw in reader.raw_messages([t for t in names if t in present]):
        topic = names[raw.topic]
        try:
            stamp = read_stamp_ns(raw.data, raw.msg_type)
        except ValueError:
            continue
        if stamp >= 0 and stamp % ts_ns == 0 and stamp not in out[topic] and (
                keep is None or keep(topic, raw.data)):
            out[topic][stamp] = raw.data
    return out


def _usable(topic: str, data: bytes) -> bool:
    """The message as the nodes would take it (junk injected on a grid stamp never counts)."""
    try:
        if topic in MEASUREMENT_PARTS:
            read_measurement_part(topic, data)
        elif topic == iface.TOPIC_COMMAND:
            _, steering, accel, _ = codecs.command_from_msg(data)
            return implausible_command_field(steering, accel) is None
        elif topic == iface.TOPIC_CONDITION:
            codecs.condition_from_msg(data)
    except ValueError:
        return False
    return True


def loop_trace(bag: Path, ts_ns: int) -> dict[str, dict[int, tuple]]:
    """What the loop did, per stamp: the odometry, the condition and the command (their values)."""
    topics = [iface.TOPIC_ODOMETRY, iface.TOPIC_CONDITION, iface.TOPIC_COMMAND]
    grid = _grid_messages(bag, topics, ts_ns, keep=_usable)
    return {t: {stamp: _values(t, data) for stamp, data in by.items()} for t, by in grid.items()}


def _values(topic: str, data: bytes) -> tuple:
    """The message's numbers (CDR padding bytes differ from process to process: not compared),
    decoded as the nodes decode them (any layout codecs reads); floats by repr, so NaN equals NaN."""
    if topic == iface.TOPIC_ODOMETRY:
        stamp, frame, child, pose, twist = read_odometry(data)
        return (stamp, frame, child, *pose.tolist(), *twist.tolist())
    if topic == iface.TOPIC_COMMAND:
        return tuple(repr(float(x)) for x in codecs.command_from_msg(data))
    c = codecs.condition_from_msg(data)  # its memberships are not transmitted: not compared
    return (c.stamp_ns, repr(c.alpha), c.transient, c.updated, *map(repr, c.rms), *map(repr, c.raw))


def lost_in_range(bag: Path, ts_ns: int, commands: bool = False,
                  cut_at_first_end: bool = False) -> tuple[int, int]:
    """(samples missing from the bag between stamp 0 and the last recorded odometry, that stamp):
    of the plant's per-step topics, and with ``commands`` (lockstep: every measurement but the
    last is answered, by the MPC or with the safe command) of /control/command too. With
    ``cut_at_first_end`` the range ends where the first topic ends (a killed recorder's open
    chunk cut the last measurement's messages apart: that tail belongs to the lost chunk)."""
    topics = [*PER_STEP_TOPICS, *((iface.TOPIC_COMMAND,) if commands else ())]
    grid = _grid_messages(bag, topics, ts_ns)
    odom = grid[iface.TOPIC_ODOMETRY]
    if not odom:
        return -1, -1
    last = max(odom)
    if cut_at_first_end:
        last = min(max(v) for t, v in grid.items() if v and t != iface.TOPIC_COMMAND)
    n = last // ts_ns + 1
    missing = 0
    for topic, stamps in grid.items():
        if topic == iface.TOPIC_TIRE_UTILIZATION and not stamps:
            continue
        want = n - 1 if topic == iface.TOPIC_COMMAND else n
        missing += want - len([s for s in stamps if s < want * ts_ns])
    return missing, last


def safe_stop_check(bag: Path, params, t_fault_ns: int) -> dict:
    """From the bag: speed at the fault, when the car stood still after it and how much |e| grew."""
    ms = [m for m in measurements_from_bag(bag, params["mpc.sample_time"]) if m.stamp_ns >= t_fault_ns]
    if not ms:
        return {"ok": False, "why": "no measurement after the fault"}
    scen = scenario_from_bag(bag, params)
    tracker = FrenetTracker(scen.track)
    e0 = abs(tracker.project(ms[0].x, ms[0].y).lateral_error)
    emax = e0
    stop = None
    for m in ms:
        emax = max(emax, abs(tracker.project(m.x, m.y).lateral_error))
        if math.hypot(m.vx, m.vy) < iface.STANDSTILL_SPEED:  # not just vx: a spinning car slides
            stop = m
            break
    out = {"speed_at_fault_mps": round(ms[0].vx, 3), "lateral_error_growth_m": round(emax - e0, 4)}
    if stop is None:
        out.update(ok=False, why=f"still moving at the last sample ({ms[-1].vx:.2f} m/s)")
        return out
    out["stood_still_after_s"] = round((stop.stamp_ns - t_fault_ns) / 1e9, 3)
    out["ok"] = out["stood_still_after_s"] <= STOP_WITHIN_S and emax - e0 < MAX_E_GROWTH_M
    return out


def bag_opens(bag: Path) -> tuple[bool, str]:
    """True when third-party readers open the bag: mcap's indexed reader (summary present) and
    rosbags (if installed)."""

    files = sorted(bag.glob("*.mcap"))
    if not files:
        return False, "no .mcap file"
    try:
        with open(files[0], "rb") as f:
            summary = make_reader(f).get_summary()
        if summary is None:
            return False, "mcap: no summary"
    except Exception as exc:  # noqa: BLE001 - any reader failure is the finding
        return False, f"mcap: {exc}"
    try:
        from rosbags.rosbag2 import Reader  # an independent reader (test dependency), where installed
    except ImportError:
        return True, "mcap indexed reader ok (rosbags not installed)"
    try:
        with Reader(bag) as r:
            n = r.message_count
    except Exception as exc:  # noqa: BLE001
        return False, f"rosbags: {exc}"
    return True, f"mcap and rosbags open it ({n} messages)"


#: a safe stop: the car stands still within this many seconds of sim time after the fault ...
STOP_WITHIN_S = 3.0


#: ... and its lateral error grows less than this meanwhile (m)
MAX_E_GROWTH_M = 1.0


def braked_check(bag: Path, params, t_from_ns: int, t_to_ns: int) -> dict:
    """From the bag: did the car brake between the two stamps (a controller silent meanwhile:
    the plant's watchdog), with |e| growing less than :data:`MAX_E_GROWTH_M`? Braked: at rest at
    ``t_to_ns`` or slower by at least half of what ``plant.watchdog_deceleration`` takes off
    after ``plant.command_timeout``."""
    ms = [m for m in measurements_from_bag(bag, params["mpc.sample_time"])
          if t_from_ns <= m.stamp_ns <= t_to_ns]
    if len(ms) < 2:
        return {"ok": False, "why": "no measurements in the gap"}
    tracker = FrenetTracker(scenario_from_bag(bag, params).track)
    errors = [abs(tracker.project(m.x, m.y).lateral_error) for m in ms]
    v0, v1 = math.hypot(ms[0].vx, ms[0].vy), math.hypot(ms[-1].vx, ms[-1].vy)
    span = (ms[-1].stamp_ns - ms[0].stamp_ns) / 1e9
    want = 0.5 * params["plant.watchdog_deceleration"] * max(0.0, span - params["plant.command_timeout"])
    out = {"speed_before_mps": round(v0, 3), "speed_after_mps": round(v1, 3), "gap_s": round(span, 3),
           "lateral_error_growth_m": round(max(errors) - errors[0], 4)}
    out["ok"] = (v1 < iface.STANDSTILL_SPEED or v0 - v1 >= want) and max(errors) - errors[0] < MAX_E_GROWTH_M
    return out


def command_silence(bag: Path, ts_ns: int) -> tuple[int, int]:
    """(the plant's stamp when the longest silence of /control/command began, its stamp when the
    next command came), read in recording order: a stalled controller's backlog fills the
    stamps of its silence afterwards, so the gap is in arrival, not in stamps."""
    reader = BagReader(bag)
    plant, last_log, prev_log, best = -1, 0, None, (0, 0, -1)
    odometry = iface.resolve(iface.TOPIC_ODOMETRY)
    for raw in reader.raw_messages([odometry, iface.resolve(iface.TOPIC_COMMAND)]):
        try:
            stamp = read_stamp_ns(raw.data, raw.msg_type)
        except ValueError:
            continue
        if stamp < 0 or stamp % ts_ns:
            continue
        if raw.topic == odometry:
            plant, last_log = max(plant, stamp), raw.log_time_ns
            continue
        if prev_log is not None and raw.log_time_ns - prev_log[0] > best[2]:
            best = (prev_log[1], plant, raw.log_time_ns - prev_log[0])
        prev_log = (raw.log_time_ns, plant)
    if prev_log is not None and last_log - prev_log[0] > best[2]:  # silent to the end
        best = (prev_log[1], plant, last_log - prev_log[0])
    return best[0], best[1]


#: rclpy calls whose rare hang in the DDS library, after a node's work, its shutdown bound cuts
TEARDOWN_CALLS = frozenset({"destroy_node", "try_shutdown", "shutdown", "destroy_publisher",
                            "destroy_subscription", "destroy_timer", "destroy_client", "destroy_service",
                            "destroy_guard_condition", "destroy_when_not_in_use"})


def teardown_hung(log: str) -> bool:
    """Whether a node's log shows that its teardown hung inside rclpy and was cut by its shutdown
    bound (``ros.node.exit_after_timeout``: faulthandler's ``Timeout (...)!`` dump, exit code 1).
    That is: a thread of the dump stands in ``ros/node.py``'s ``spin`` past its loop (the teardown
    after the run: no ``spin_until_shutdown`` on its stack), its most recent frame an rclpy
    teardown call (:data:`TEARDOWN_CALLS`), and the log holds no Python traceback. Seen about once
    in 50-100 launches (a plant in ``rclpy/node.py`` ``destroy_node``, 2026-12-21 CI). A hang in
    the node's own code, a crash or an exception is not one."""
    if "Traceback (most recent call last)" in log:
        return False
    _, sep, dump = log.partition("\nTimeout (")
    if not sep and log.startswith("Timeout ("):
        dump = log
    elif not sep:
        return False
    blocks: list[list[str]] = []
    for line in dump.splitlines()[1:]:
        if line.startswith(("Thread 0x", "Current thread 0x")):
            blocks.append([])
        elif blocks and line.startswith("  File "):
            blocks[-1].append(line)
    for frames in blocks:
        if not frames:
            continue
        top = frames[0]
        ours = [f for f in frames if "path_tracking_mpc/ros/node.py" in f]
        # spin's teardown: spin on the stack, its loop (spin_until_shutdown) no longer
        in_teardown = (any(f.endswith(" in spin") for f in ours)
                       and not any(f.endswith(" in spin_until_shutdown") for f in ours))
        in_rclpy = "/rclpy/" in top and top.rsplit(" in ", 1)[-1] in TEARDOWN_CALLS
        if in_teardown and in_rclpy:
            return True
    return False


def stopped_cleanly(code: int | None, log: str) -> bool:
    """A node's exit, read as the fault matrix reads it: 0, or 1 where its log shows a teardown
    hung inside rclpy and cut by the node's own bound (:func:`teardown_hung`)."""
    return code == 0 or (code == 1 and teardown_hung(log))
