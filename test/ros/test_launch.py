"""``ptmpc launch`` end to end: every node in its own process, metrics from the bag.

The identity requirement: in lockstep the launcher's metrics (computed from the bag) equal the
in-process :func:`~path_tracking_mpc.studies.runner.run_closed_loop` metrics to 1e-9 - in fact the
measurements, conditions and commands in the bag are bit-identical to the in-process ones.
Each launch picks its own ROS domain (processes.pick_domain_id) with LOCALHOST discovery.
"""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

pytest.importorskip("rclpy")


from path_tracking_mpc.analysis import from_bag as analysis
from path_tracking_mpc.ros import codecs, interface as iface  # noqa: E402
from path_tracking_mpc.stack.launcher import resolve_params  # noqa: E402
from path_tracking_mpc.studies.fault_checks import stopped_cleanly  # noqa: E402
from conftest import SWITCHING_OVERRIDES  # noqa: E402

DURATION = 2.0
TOL = 1e-9


def launch_cmd(out: Path, mode: str, *extra: str, scenario: str = "circle") -> list[str]:
    return [sys.executable, "-m", "path_tracking_mpc.cli", "launch", "--scenario", scenario,
            "--controller", mode, "--out", str(out), "--no-progress", "--timeout", "300", *extra]


#: (scenario, controller, shared launched-run fixture (test/conftest.py), in-process overrides): the
#: Fig. 4 circle cut to 2 s, and 150 m of the aggressive road through a switch of the switched
#: controller (ends by station, Table 3 metrics). The runs are launched once per session and also
#: read by test_analysis_cli and test_replay_classifier.
CASES = {
    "circle-beta": ("circle", "beta", "circle_beta_run", dict(overrides={"scenario.duration": DURATION})),
    "aggressive-switched": ("aggressive", "switched", "aggressive_switched_run",
                            dict(window=(2750.0, 2900.0), overrides=SWITCHING_OVERRIDES)),
    # the loop's three nodes in one process (loop_container): the same data flow, bit for bit
    "aggressive-switched-composed": ("aggressive", "switched", "aggressive_switched_composed_run",
                                     dict(window=(2750.0, 2900.0), overrides=SWITCHING_OVERRIDES)),
}


def _env() -> dict:
    env = dict(os.environ)
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    return env


def _first_per_stamp(bag: Path, topic: str) -> dict:
    from path_tracking_mpc.bag.reader import BagReader

    out: dict = {}
    for _, _, _, msg in BagReader(bag).messages([topic]):
        out.setdefault(codecs.message_stamp_ns(msg), msg)
    return out


def _diffs(expected: dict, got: dict) -> dict:
    assert set(expected) == set(got), (sorted(expected), sorted(got))
    out = {}
    for k, v in expected.items():
        if k.startswith("solve_time"):  # wall-clock, not part of the identity
            continue
        if isinstance(v, float):
            out[k] = abs(v - got[k])
        else:
            assert got[k] == v, (k, v, got[k])
    return out


@pytest.mark.parametrize("case", list(CASES))
def test_launch_matches_in_process_run(case, request):
    from path_tracking_mpc.bag.reader import BagReader
    from path_tracking_mpc.studies.runner import run_closed_loop

    scenario, mode, fixture, resolve = CASES[case]
    launched = request.getfixturevalue(fixture)  # exit code 0 asserted there
    out, wall = launched.out, launched.wall
    got = json.loads((out / "metrics.json").read_text())
    assert analysis.run_metrics_from_bag(out / "bag") == got  # the bag alone (params in its metadata)
    run = json.loads((out / "run.json").read_text())
    assert run["status"] == "finished:completed"
    # exit 0, or a teardown hung in rclpy after the run and cut by the node's bound (docs/faults.md)
    unclean = {n: c for n, c in run["exit_codes"].items()
               if not stopped_cleanly(c, (out / "logs" / f"{n}.log").read_text())}
    assert not unclean, run["exit_codes"]
    # the plant's deadline counts travel on /plant/timing into run.json: in lockstep every
    # measurement but the last is answered, none dropped
    timing = run["timing"]
    assert timing["answered"] >= timing["published"] - 1 and timing["dropped"] == 0, timing
    assert timing["published"] >= round(run["sim_time_s"] / 0.02), timing
    assert 0.0 < timing["max_latency_ms"] < 60e3 and 0.0 < run["startup_s"] < run["wall_time_s"]
    # every stamp of every per-step topic is in the bag (the launcher's own check, and ours)
    assert run["messages_lost"] == {}, run["messages_lost"]
    missing = analysis.missing_stamps(out / "bag", 0.02, mode)
    assert set(missing.values()) == {0} and iface.resolve(iface.TOPIC_COMMAND) in missing, missing

    params = resolve_params(scenario, mode, **resolve)
    ref = run_closed_loop(params)
    expected = analysis.in_process_metrics(ref)
    diffs = _diffs(expected, got)
    assert all(d <= TOL for d in diffs.values()), diffs
    print(f"\n{case}: max abs metric diffs {diffs}; launch {wall:.1f} s wall, run "
          f"{run['run_wall_time_s']:.2f} s for {run['sim_time_s']:.2f} s simulated "
          f"({run['wall_s_per_sim_s']:.2f} wall s per sim s)")

    # The bag holds exactly the in-process data flow.
    bag = out / "bag"
    ms = analysis.measurements_from_bag(bag)
    assert ms == ref.measurements
    counts = analysis.topic_counts(bag)
    composed = case.endswith("-composed")
    assert run["composed"] is composed
    # composed: one process (loop_container) holds the three nodes, and its log their lines
    assert ("loop_container" in run["exit_codes"]) is composed
    assert ("plant_simulator" in run["exit_codes"]) is not composed, run["exit_codes"]
    plant_log = (out / "logs" / ("loop_container.log" if composed else "plant_simulator.log")).read_text()
    found = re.search(r"\((\d+) measurement publications, (\d+) resends\)", plant_log)
    pubs, resends = map(int, found.groups())
    assert pubs == len(ref.measurements) + resends
    for topic in map(iface.resolve, (iface.TOPIC_ODOMETRY, iface.TOPIC_IMU, iface.TOPIC_STEERING)):
        assert counts[topic] == pubs, (topic, counts)
    for topic in map(iface.resolve, (iface.TOPIC_TRACK, iface.TOPIC_SPEED_PROFILE, iface.TOPIC_PATH)):
        assert counts[topic] == 1, (topic, counts)
    n = len(ref.commands)  # the measurement that ends the run is not answered in-process
    conds = _first_per_stamp(bag, iface.resolve(iface.TOPIC_CONDITION))
    cmds = _first_per_stamp(bag, iface.resolve(iface.TOPIC_COMMAND))
    steps = analysis.mpc_steps_from_bag(bag)
    preds = _first_per_stamp(bag, iface.resolve(iface.TOPIC_PREDICTED_PATH))
    stamps = [m.stamp_ns for m in ref.measurements[:n]]
    assert all(s in conds and s in cmds and s in steps and s in preds for s in stamps)
    assert counts[iface.resolve(iface.TOPIC_MPC_STEP)] == len(steps)  # one solve per stamp
    # every node reports its health on /diagnostics (1 Hz)
    names = {st.name for _, _, _, a in BagReader(bag).messages([iface.TOPIC_DIAGNOSTICS]) for st in a.status}
    assert {"/plant_simulator", "/path_publisher", "/condition_classifier", "/mpc_controller",
            "/bag_recorder"} <= names, names
    for s, c, k in zip(stamps, ref.conditions, ref.commands):
        cond = codecs.condition_from_msg(conds[s])
        assert (cond.alpha, cond.transient, cond.rms) == (c.alpha, c.transient, c.rms)
        assert codecs.command_from_msg(cmds[s])[1:] == (k.steering_angle, k.acceleration, k.front_force)
        assert (steps[s]["qp_status"], steps[s]["station"]) == (k.solution.status, k.station)
    statuses = [msg.data for _, _, _, msg in BagReader(bag).messages([iface.resolve(iface.TOPIC_STATUS)])]
    assert "finished:completed" in statuses  # (log times: "running" came before /clock ran)
    assert (out / "params.yaml").is_file()
    assert (out / "logs" / ("loop_container.log" if composed else "mpc_controller.log")).is_file()


def _find_pid(params_file: Path, node: str, timeout: float = 120.0) -> int | None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        for d in Path("/proc").iterdir():
            if not d.name.isdigit():
                continue
            try:
                cmd = (d / "cmdline").read_bytes().split(b"\0")
            except OSError:
                continue
            if str(params_file).encode() in cmd and f"__node:={node}".encode() in cmd:
                return int(d.name)
        time.sleep(0.2)
    return None


def _wait_until_running(proc, out: Path, timeout: float = 180.0) -> None:
    """Block until the launched plant logs that the run started (the launcher must be alive)."""
    plant_log = out / "logs" / "plant_simulator.log"
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline and proc.poll() is None:
        if plant_log.is_file() and "running" in plant_log.read_text():
            break
        time.sleep(0.2)
    assert proc.poll() is None, proc.communicate()


def test_launch_names_a_node_that_dies(tmp_path):
    out = tmp_path / "run"
    proc = subprocess.Popen(launch_cmd(out, "switched", "--duration", "60"), stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, env=_env())
    try:
        _wait_until_running(proc, out)
        pid = _find_pid(out / "params.yaml", "condition_classifier")
        assert pid is not None
        stdout, stderr = _kill_and_wait(proc, pid)
    finally:
        _interrupt(proc)
    assert proc.returncode != 0
    assert "condition_classifier" in stderr and "died" in stderr, stdout + stderr
    run = json.loads((out / "run.json").read_text())
    assert run["failed_node"] == "condition_classifier"
    # every other process was stopped
    assert all(code is not None for code in run["exit_codes"].values())


def test_launch_names_a_composed_loop_that_dies(tmp_path):
    """--compose: the three nodes are one process; killed, the launcher names it (loop_container),
    stops the rest and exits 1. With the fault relay (between processes) it is refused."""
    out = tmp_path / "run"
    proc = subprocess.Popen(launch_cmd(out, "switched", "--duration", "60", "--compose"),
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=_env())
    try:
        log = out / "logs" / "loop_container.log"
        deadline = time.monotonic() + 180.0
        while time.monotonic() < deadline and proc.poll() is None:
            if log.is_file() and "running" in log.read_text():
                break
            time.sleep(0.2)
        assert proc.poll() is None, proc.communicate()
        pid = next(int(d.name) for d in Path("/proc").iterdir() if d.name.isdigit()
                   and b"path_tracking_mpc.nodes.loop_container" in _cmdline(d)
                   and str(out / "params.yaml").encode() in _cmdline(d))
        stdout, stderr = _kill_and_wait(proc, pid)
    finally:
        _interrupt(proc)
    assert proc.returncode == 1, stdout + stderr
    assert "loop_container" in stderr and "died" in stderr, stdout + stderr
    run = json.loads((out / "run.json").read_text())
    assert run["failed_node"] == "loop_container" and run["composed"] is True
    assert set(run["exit_codes"]) == {"bag_recorder", "path_publisher", "loop_container"}
    assert all(code is not None for code in run["exit_codes"].values())
    r = subprocess.run(launch_cmd(tmp_path / "linked", "beta", "--compose", "--link-drop", "0.1"),
                       capture_output=True, text=True, env=_env(), timeout=120)
    assert r.returncode == 2 and "--compose" in r.stderr, r.stdout + r.stderr
    assert not (tmp_path / "linked").exists()  # refused before anything was written


def _kill_and_wait(proc, pid: int) -> tuple[str, str]:
    """SIGKILL one node of the launched stack; the launcher's output once it has ended."""
    os.kill(pid, signal.SIGKILL)
    return proc.communicate(timeout=180)


def _interrupt(proc) -> None:
    """Ctrl-C to a launcher still running (a failed test), so no stack outlives the test."""
    if proc.poll() is None:
        proc.send_signal(signal.SIGINT)
        proc.wait(60)


def _cmdline(d: Path) -> bytes:
    try:
        return (d / "cmdline").read_bytes()
    except OSError:
        return b""


@pytest.mark.slow  # the 5 s stall timeout after a real start: ~30 s on a loaded 2-core box
def test_launch_reports_a_stalled_loop(tmp_path):
    """A node that is alive but silent (SIGSTOP) stops lockstep; the launcher says so and exits 1."""
    out = tmp_path / "run"
    proc = subprocess.Popen(launch_cmd(out, "beta", "--duration", "60"),  # the default: 5 s
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=_env())
    pid = None
    try:
        _wait_until_running(proc, out)
        time.sleep(1.0)
        pid = _find_pid(out / "params.yaml", "mpc_controller")
        assert pid is not None
        os.kill(pid, signal.SIGSTOP)
        t0 = time.monotonic()
        stdout, stderr = proc.communicate(timeout=180)
        waited = time.monotonic() - t0
    finally:
        if pid is not None:
            try:
                os.kill(pid, signal.SIGCONT)
                os.kill(pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
        if proc.poll() is None:
            proc.send_signal(signal.SIGINT)
            proc.wait(60)
    assert proc.returncode == 1, stdout + stderr
    assert "stalled" in stdout + stderr
    assert waited < 60.0  # the stall timeout, not the overall run timeout, ended it
    run = json.loads((out / "run.json").read_text())
    assert 5.0 <= run["stall_detected_after_s"] < 5.5, run  # reported 5 s after the last step


def test_launch_sigint_ends_the_run_with_a_finalized_bag(tmp_path):
    """Ctrl-C (or SIGTERM) to the launcher mid-run: every node is stopped, none orphaned, and the
    bag is finalized: a third-party reader (rosbags) opens it with its summary."""
    from rosbags.rosbag2 import Reader

    out = tmp_path / "run"
    proc = subprocess.Popen(launch_cmd(out, "beta", "--duration", "60"), stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, env=_env())
    _wait_until_running(proc, out)
    time.sleep(2.0)
    pids = [_find_pid(out / "params.yaml", n) for n in ("plant_simulator", "mpc_controller", "bag_recorder")]
    proc.send_signal(signal.SIGTERM)
    stdout, stderr = proc.communicate(timeout=120)
    assert proc.returncode != 0, stdout + stderr
    for pid in pids:
        assert pid is not None
        with pytest.raises(ProcessLookupError):
            os.kill(pid, 0)  # gone, not orphaned
    with Reader(out / "bag") as reader:
        counts = {c.topic: c.msgcount for c in reader.connections}
    assert counts["/vehicle/odometry"] > 10 and counts["/control/command"] > 10, counts


def test_launch_refuses_an_existing_bag(tmp_path):
    out = tmp_path / "run"
    (out / "bag").mkdir(parents=True)
    (out / "bag" / "x.mcap").write_bytes(b"")
    r = subprocess.run(launch_cmd(out, "beta", "--duration", "2"), capture_output=True, text=True, env=_env(),
                       timeout=300)
    assert r.returncode == 2 and "not empty (holds bag)" in r.stderr, r.stderr
    # --overwrite writes over the run's own files, never over a bag
    r = subprocess.run(launch_cmd(out, "beta", "--duration", "2", "--overwrite"), capture_output=True,
                       text=True, env=_env(), timeout=300)
    assert r.returncode == 2 and "already holds a bag, which --overwrite never replaces" in r.stderr, r.stderr
    assert (out / "bag" / "x.mcap").exists()


def test_launch_serves_the_run_live_over_foxglove(tmp_path):
    """``ptmpc launch --foxglove PORT``: a Foxglove WebSocket client (subprotocol foxglove.sdk.v1)
    sees the stack's channels advertised with ros2msg schemas and receives odometry as CDR. The run
    is paced in real time, as one watched live is: a lockstep lap may end (and the server with it)
    before a client on a loaded machine has subscribed (a CI run did, ConnectionClosedOK)."""
    import asyncio
    import socket
    import struct

    pytest.importorskip("foxglove")
    websockets = pytest.importorskip("websockets")
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    out = tmp_path / "live"
    proc = subprocess.Popen([sys.executable, "-m", "path_tracking_mpc.cli", "launch", "--scenario", "circle",
                             "--controller", "beta", "--duration", "30", "--realtime", "--out", str(out),
                             "--no-progress", "--foxglove", str(port)], stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True)

    async def client():
        deadline = time.monotonic() + 90.0
        ws = None
        while ws is None:
            try:
                ws = await websockets.connect(f"ws://127.0.0.1:{port}", subprotocols=["foxglove.sdk.v1"])
            except OSError:
                assert time.monotonic() < deadline and proc.poll() is None, "no Foxglove server came up"
                await asyncio.sleep(0.2)
        assert ws.subprotocol == "foxglove.sdk.v1"
        channels = {}
        while iface.resolve(iface.TOPIC_ODOMETRY) not in channels:
            msg = json.loads(await asyncio.wait_for(ws.recv(), 30.0))
            if msg.get("op") == "advertise":
                channels.update({c["topic"]: c for c in msg["channels"]})
        odom = channels[iface.resolve(iface.TOPIC_ODOMETRY)]
        assert odom["encoding"] == "cdr" and odom["schemaName"] == "nav_msgs/msg/Odometry"
        assert "MSG: geometry_msgs/PoseWithCovariance" in odom["schema"]
        await ws.send(json.dumps({"op": "subscribe", "subscriptions": [{"id": 7, "channelId": odom["id"]}]}))
        while True:
            data = await asyncio.wait_for(ws.recv(), 60.0)
            if isinstance(data, bytes) and data[0] == 1 and struct.unpack_from("<I", data, 1)[0] == 7:
                await ws.close()
                return data

    try:
        data = asyncio.run(client())
        from rclpy.serialization import deserialize_message
        from nav_msgs.msg import Odometry

        m = deserialize_message(data[13:], Odometry)  # op, subscription id, log time, CDR payload
        assert m.header.frame_id == "map"
    finally:
        rest, _ = proc.communicate(timeout=300)
    assert proc.returncode == 0, rest


def test_launch_foxglove_without_the_sdk_is_a_clear_error(tmp_path):
    code = ("import sys, builtins; real = builtins.__import__\n"
            "def imp(name, *a, **k):\n"
            "    if name == 'foxglove' or name.startswith('foxglove.'):\n"
            "        raise ImportError(name)\n"
            "    return real(name, *a, **k)\n"
            "builtins.__import__ = imp\n"
            "from path_tracking_mpc.cli import main\n"
            f"sys.exit(main(['launch', '--scenario', 'circle', '--out', {str(tmp_path / 'x')!r}, "
            "'--foxglove']))")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert r.returncode == 2 and "foxglove-sdk" in r.stderr, r.stdout + r.stderr
    assert not (tmp_path / "x" / "bag").exists()


def test_launch_recovers_the_bag_of_a_killed_recorder(tmp_path):
    """SIGKILL to the recorder mid-lap: the launcher names it, exits 1, and rebuilds the bag so a
    third-party reader opens it (at most the recorder's open chunk is lost, counted in run.json)."""
    from rosbags.rosbag2 import Reader

    out = tmp_path / "run"
    proc = subprocess.Popen(launch_cmd(out, "beta", "--duration", "60"), stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, env=_env())
    _wait_until_running(proc, out)
    time.sleep(3.0)
    pid = _find_pid(out / "params.yaml", "bag_recorder")
    os.kill(pid, signal.SIGKILL)
    stdout, stderr = proc.communicate(timeout=120)
    assert proc.returncode == 1 and "bag_recorder" in stderr, stderr
    run = json.loads((out / "run.json").read_text())
    assert run["failed_node"] == "bag_recorder" and run["bag_recovered"]["recovered"], run
    with Reader(out / "bag") as reader:
        n = sum(c.msgcount for c in reader.connections)
    assert n == run["bag_recovered"]["messages"] > 100


def test_launch_refuses_a_graph_with_two_scenarios(tmp_path):
    """The plant given another scenario name than the others: the run never starts, exit 1, and
    the launcher names the key and both values (from the nodes' run/identity)."""
    out = tmp_path / "run"
    res = subprocess.run(launch_cmd(out, "beta", "--duration", "2", "--node-param",
                                    "plant_simulator:scenario.name:=aggressive"),
                         capture_output=True, text=True, env=_env(), timeout=300)
    want = "failed: parameter 'scenario.name' differs: plant_simulator 'aggressive', path_publisher 'circle'"
    assert res.returncode == 1, res.stdout + res.stderr
    assert want in res.stdout + res.stderr
    run = json.loads((out / "run.json").read_text())
    assert run["failed_node"] == "plant_simulator" and run["completed"] is False
