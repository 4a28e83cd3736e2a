"""Issue 4: ``ptmpc analyze`` and ``ptmpc compare`` on bags the launcher wrote, lockstep and real time."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

pytest.importorskip("rclpy")



def ptmpc(*args):
    return subprocess.run([sys.executable, "-m", "path_tracking_mpc.cli", *args], capture_output=True,
                          text=True, env=dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST"),
                          timeout=600)


@pytest.fixture(scope="module")
def runs(circle_beta_run, tmp_path_factory):
    """lockstep: the session's shared circle/beta 2 s run (test/conftest.py); realtime: its own."""
    root = tmp_path_factory.mktemp("runs")
    rt = ptmpc("launch", "--scenario", "circle", "--controller", "switched", "--duration", "3", "--realtime",
               "--out", str(root / "realtime"), "--no-progress", "--timeout", "300")
    assert rt.returncode == 0, rt.stderr[-3000:]
    return {"lockstep": circle_beta_run.out, "realtime": root / "realtime"}


def test_analyze_lockstep_bag_reproduces_launch_metrics(runs, tmp_path):
    res = ptmpc("analyze", str(runs["lockstep"] / "bag"), "--out", str(tmp_path))
    assert res.returncode == 0, res.stderr
    got = json.loads((tmp_path / "metrics.json").read_text())
    launched = json.loads((runs["lockstep"] / "metrics.json").read_text())
    for key in ("overshoot_m", "steady_state_error_m", "yaw_rate_overshoot_radps", "completed"):
        assert got[key] == launched[key]
    for name in ("circle_beta_fig4.png", "circle_beta_track.png", "circle_beta_deviation.png",
                 "circle_beta_classifier.png"):
        assert (tmp_path / name).stat().st_size > 5000


def test_analyze_realtime_bag(runs, tmp_path):
    res = ptmpc("analyze", str(runs["realtime"]), "--out", str(tmp_path))  # a run dir works too
    assert res.returncode == 0, res.stderr
    m = json.loads((tmp_path / "metrics.json").read_text())
    assert m["completed"] is True
    # Real time at 50 Hz on the circle: the offset is still being taken out, no divergence.
    assert m["steady_state_error_m"] < 0.5
    assert sum(m["qp_status_counts"].values()) > 100
    # the loop chain ran under SCHED_FIFO (or run.json says why not), the observers did not
    sched = json.loads((runs["realtime"] / "run.json").read_text())["scheduling"]
    for name in ("plant_simulator", "condition_classifier", "mpc_controller"):
        assert sched[name] == "SCHED_FIFO 20" or "refused" in sched[name], sched
    assert sched["bag_recorder"].startswith("SCHED_OTHER")


def test_compare_two_bags(runs, tmp_path):
    res = ptmpc("compare", str(runs["lockstep"] / "bag"), str(runs["realtime"] / "bag"),
                "--out", str(tmp_path))
    assert res.returncode == 0, res.stderr
    table = (tmp_path / "table3.md").read_text()
    assert "| beta |" in table and "| switched |" in table
    assert (tmp_path / "circle_deviation.png").is_file() and (tmp_path / "circle_fig4.png").is_file()
    m = json.loads((tmp_path / "metrics.json").read_text())
    # labelled by run directory; the circle is not the paper's road: no paper columns
    lock, rt = runs["lockstep"].name, runs["realtime"].name
    assert set(m) == {lock, rt}
    assert m[lock]["controller"] == "beta" and m[rt]["controller"] == "switched"
    assert m[lock]["paper"] is None and m[lock]["paper_road"] is False
    diff = json.loads((tmp_path / "differences.json").read_text())["parameters"]
    assert diff["mpc.mode"] == ["beta", "switched"]
    assert diff["run.json: lockstep"] == [True, False]
    assert "scenario.duration" in diff  # the lockstep run is the shared 2 s one, real time 3 s


def test_compare_one_process_per_node_against_the_composed_loop(aggressive_switched_run,
                                                               aggressive_switched_composed_run, tmp_path):
    """The same lap launched both ways: compare names the one difference (run.json: composed), and
    the figures are the same."""
    per_node, composed = aggressive_switched_run.out, aggressive_switched_composed_run.out
    res = ptmpc("compare", str(per_node / "bag"), str(composed / "bag"), "--labels", "per_node,composed",
                "--out", str(tmp_path))
    assert res.returncode == 0, res.stderr
    diff = json.loads((tmp_path / "differences.json").read_text())["parameters"]
    assert diff == {"run.json: composed": [False, True]}, diff
    m = json.loads((tmp_path / "metrics.json").read_text())
    for k in ("max_dev_m", "rms_dev_m", "std_yaw_rate_radps"):
        assert m["per_node"][k] == m["composed"][k]


def test_compare_any_runs_same_scenario_and_controller(runs, tmp_path):
    """Two runs of one scenario and controller (two tunings, or a repeat) are compared, not refused:
    labels from --labels, and a table saying the parameters are the same."""
    bag = str(runs["lockstep"] / "bag")
    res = ptmpc("compare", bag, bag, "--labels", "first,second", "--out", str(tmp_path))
    assert res.returncode == 0, res.stderr
    table = (tmp_path / "table3.md").read_text()
    assert "| first | circle | beta |" in table and "| second | circle | beta |" in table
    assert "All runs have the same parameters." in table
    res = ptmpc("compare", bag, bag, "--labels", "only_one", "--out", str(tmp_path / "x"))
    assert res.returncode == 2 and "2 runs" in res.stderr


def test_bag_is_self_contained(tmp_path):
    """A run on a user's own track, then the track file and the run's params.yaml moved away and
    the bag copied elsewhere: analyze needs nothing but the bag and gives the same metrics."""
    import shutil

    track = tmp_path / "mine.csv"
    track.write_text("segment,length_m,start_s_m,kappa_start_per_m,kappa_end_per_m\n"
                     "0,40,0,0,0\n1,60,40,0,0.02\n2,80,100,0.02,0.02\n3,60,180,0.02,0\n")
    run = tmp_path / "run"
    res = ptmpc("launch", "--scenario", "normal", "--controller", "beta", "--track", str(track),
                "--duration", "3", "--out", str(run), "--no-progress", "--timeout", "300")
    assert res.returncode == 0, res.stderr[-3000:]
    launched = json.loads((run / "metrics.json").read_text())
    elsewhere = tmp_path / "colleague" / "bag"
    shutil.copytree(run / "bag", elsewhere)
    track.unlink()
    shutil.rmtree(run)
    res = ptmpc("analyze", str(elsewhere), "--out", str(tmp_path / "analysis"))
    assert res.returncode in (0, 1), res.stderr  # 1: a 3 s run does not complete the lap
    got = json.loads((tmp_path / "analysis" / "metrics.json").read_text())
    for key in ("max_dev_m", "rms_dev_m", "std_yaw_rate_radps", "end_reason", "max_speed_error_mps"):
        assert got[key] == launched[key], key
    # compare: a "normal" run on another road is not set beside the paper's Table 3
    res = ptmpc("compare", str(elsewhere), "--out", str(tmp_path / "cmp"))
    assert res.returncode == 0, res.stderr
    table = (tmp_path / "cmp" / "table3.md").read_text()
    row = next(line for line in table.splitlines() if line.startswith("| colleague |"))
    assert "mine.csv [0, end] m, 240 m" in row and "| n/a | n/a | n/a |" in row, row
    assert "paper's road" not in table


def test_missing_stamps_counts_what_a_bag_lacks(circle_beta_run, tmp_path):
    """A copy of a complete lockstep bag without some samples: missing_stamps names them."""
    from path_tracking_mpc.analysis import from_bag as analysis
    from path_tracking_mpc.ros import codecs, interface as iface
    from path_tracking_mpc.bag.reader import BagReader
    from path_tracking_mpc.bag.writer import BagWriter

    src = circle_beta_run.out / "bag"
    assert set(analysis.missing_stamps(src, 0.02, "beta").values()) == {0}
    reader = BagReader(src)
    odometry = iface.resolve(iface.TOPIC_ODOMETRY)
    last = max(codecs.message_stamp_ns(m) for _, _, _, m in reader.messages([odometry]))
    # the imu of the last measurement too: per-step topics cover it, answers do not
    dropped = {iface.resolve(iface.TOPIC_COMMAND): {3 * 20_000_000, 7 * 20_000_000},
               iface.resolve(iface.TOPIC_IMU): {0, last}}
    with BagWriter(tmp_path / "holes") as w:
        for name, info in reader.topics().items():
            w.add_topic(name, info.type, info.qos)
        for raw in reader.raw_messages(None):
            if raw.topic in dropped:
                from rclpy.serialization import deserialize_message

                from path_tracking_mpc.bag.reader import get_message_class

                msg = deserialize_message(raw.data, get_message_class(raw.msg_type))
                if codecs.message_stamp_ns(msg) in dropped[raw.topic]:
                    continue
            w.write(raw.topic, raw.data, raw.log_time_ns)
    missing = analysis.missing_stamps(tmp_path / "holes", 0.02, "beta")
    assert missing[iface.resolve(iface.TOPIC_COMMAND)] == 2 and missing[iface.resolve(iface.TOPIC_IMU)] == 2
    assert all(n == 0 for t, n in missing.items() if t not in dropped), missing


def test_a_bag_from_before_the_candidate_variables_analyses_like_today(circle_beta_run, tmp_path, capsys):
    """A bag of the layout before the classifier's candidate variables: conditions of 12 columns
    (CONDITION_LABEL_V1), stored parameters without classifier.preview_time and the candidates'.
    It loads and analyses as the same bag of today, the candidates NaN and at weight 0."""
    import math

    import numpy as np
    import yaml
    from rclpy.serialization import deserialize_message, serialize_message
    from sensor_msgs.msg import JointState

    from path_tracking_mpc.analysis.from_bag import PARAMS_KEY, params_from_bag, store_params_in_bag
    from path_tracking_mpc.analysis.report import analyze, load_bag_run
    from path_tracking_mpc.bag.reader import BagReader, read_metadata
    from path_tracking_mpc.bag.writer import BagWriter
    from path_tracking_mpc.classifier import CANDIDATE_VARIABLES
    from path_tracking_mpc.ros import codecs, interface as iface

    src = circle_beta_run.out / "bag"
    old = tmp_path / "old" / "bag"
    reader = BagReader(src)
    with BagWriter(old) as w:
        cond_topic = iface.resolve(iface.TOPIC_CONDITION)
        for name, info in reader.topics().items():  # the condition as the matrix of then
            w.add_topic(name, "std_msgs/msg/Float64MultiArray" if name == cond_topic else info.type, info.qos)
        for raw in reader.raw_messages(None):
            data = raw.data
            if raw.topic == iface.resolve(iface.TOPIC_CONDITION):
                msg = deserialize_message(raw.data, JointState)
                row = [codecs.message_stamp_ns(msg), *msg.position]
                data = serialize_message(codecs.row_msg(iface.CONDITION_LABEL_V1, row[:12]))
            w.write(raw.topic, data, raw.log_time_ns)
    tree = yaml.safe_load(read_metadata(src)["custom_data"][PARAMS_KEY])
    cls = tree["/**"]["ros__parameters"]["classifier"]
    for key in [k for k in cls if k == "preview_time" or k.startswith(CANDIDATE_VARIABLES)]:
        del cls[key]
    # and as a bag of then had them: Table 1's weights, no directions, hysteresis or switch law
    cls["weights"] = [0.2, 0.2, 0.3, 0.3]
    for key in ("directions", "hysteresis"):
        cls.pop(key, None)
    for key in ("switch_law", "blend_weight_scale"):
        tree["/**"]["ros__parameters"]["mpc"].pop(key, None)
    store_params_in_bag(old, yaml.safe_dump(tree, sort_keys=False))
    capsys.readouterr()
    p = params_from_bag(old)
    assert all(p[f"classifier.{v}_weight"] == 0.0 and p[f"classifier.{v}_direction"] == 1
               for v in CANDIDATE_VARIABLES)
    note = capsys.readouterr().err
    assert "classifier.preview_time" in note and "classifier.speed_limits" in note and "_weight" not in note
    now, then = load_bag_run(src), load_bag_run(old)
    assert now.metrics == then.metrics
    for key in ("station", "alpha", "switch_flag"):
        np.testing.assert_array_equal(now.series[key], then.series[key])
    np.testing.assert_array_equal(now.series["rms"][:, :4], then.series["rms"][:, :4])
    assert np.all(np.isfinite(now.series["rms"])) and np.all(np.isnan(then.series["rms"][:, 4:]))
    assert then.series["rms"].shape[0] > 50 and not math.isnan(then.series["rms"][0, 0])
    assert analyze(old, tmp_path / "report") == now.metrics
    assert (tmp_path / "report" / "circle_beta_classifier.png").is_file()


def test_a_bag_older_than_some_parameters_still_loads(circle_beta_run, tmp_path, capsys):
    """A bag whose stored parameters predate some: those of config.ADDED get the value its run had
    (no note), any other comes from the shipped config, and stderr names it."""
    import shutil

    from path_tracking_mpc.analysis.from_bag import PARAMS_KEY, params_from_bag, store_params_in_bag
    from path_tracking_mpc.bag.reader import read_metadata
    from path_tracking_mpc.config import load_scenario_params

    bag = tmp_path / "old" / "bag"
    shutil.copytree(circle_beta_run.out / "bag", bag)
    text = read_metadata(bag)["custom_data"][PARAMS_KEY]
    old = "\n".join(ln for ln in text.splitlines()
                    if not ln.strip().startswith(("kapania_gain:", "mass_scale:", "friction_scale:")))
    assert old != text
    store_params_in_bag(bag, old + "\n")
    capsys.readouterr()
    p = params_from_bag(bag)
    shipped = load_scenario_params("circle")
    assert p["mpc.kapania_gain"] == shipped["mpc.kapania_gain"]
    assert p["plant.mass_scale"] == 1.0 and p["plant.friction_scale"] == 1.0
    note = capsys.readouterr().err
    assert "mpc.kapania_gain" in note and "mass_scale" not in note and "friction_scale" not in note


def test_a_damaged_run_bag_is_refused_and_force_scores_the_rest(circle_beta_run, tmp_path):
    """Issue 22: a flipped bit in one chunk of a run's bag gave silently wrong metrics with exit 0.
    Now analyze names the file, the chunk and its byte offset and exits 2; --force skips that
    chunk, says how much it dropped and scores the rest; the clean copy scores as launched."""
    from path_tracking_mpc.bag.mcapfile import McapFile
    from path_tracking_mpc.bag.reader import BagReader, check_bag, read_metadata
    from path_tracking_mpc.bag.writer import BagWriter

    src = circle_beta_run.out / "bag"
    bag = tmp_path / "bag"
    reader = BagReader(src)
    with BagWriter(bag, chunk_size=32 * 1024, custom_data=read_metadata(src)["custom_data"]) as w:
        for name, info in reader.topics().items():  # the same messages in chunks of 32 KiB
            w.add_topic(name, info.type, info.qos, type_hash=info.type_hash, msgdef=info.msgdef)
        for raw in reader.raw_messages():
            w.write(raw.topic, raw.data, raw.log_time_ns, raw.publish_time_ns)
    ok = ptmpc("analyze", str(bag), "--out", str(tmp_path / "ok"))
    assert ok.returncode == 0, ok.stderr
    assert json.loads((tmp_path / "ok" / "metrics.json").read_text()) == json.loads(
        (circle_beta_run.out / "metrics.json").read_text())
    mcap = next(bag.glob("*.mcap"))
    clean = mcap.read_bytes()
    chunks = McapFile(mcap).summary.chunk_indexes
    assert len(chunks) > 3
    number = len(chunks) // 2
    ci = chunks[number]
    for at in range(ci.chunk_start_offset + ci.chunk_length // 2, ci.chunk_start_offset + ci.chunk_length):
        data = bytearray(clean)
        data[at] ^= 0x10
        mcap.write_bytes(bytes(data))
        problems = check_bag(bag).problems
        if problems and problems[0].kind == "chunk":
            break
    assert [(p.kind, p.chunk) for p in problems] == [("chunk", number)]
    res = ptmpc("analyze", str(bag), "--out", str(tmp_path / "a"))
    assert res.returncode == 2 and "Traceback" not in res.stderr, res.stderr
    assert f"{mcap}: chunk {number} at byte {ci.chunk_start_offset}" in res.stderr
    assert not (tmp_path / "a" / "metrics.json").exists()
    forced = ptmpc("analyze", str(bag), "--out", str(tmp_path / "f"), "--force")
    assert forced.returncode in (0, 1) and "Traceback" not in forced.stderr, forced.stderr
    assert f"chunk {number} at byte {ci.chunk_start_offset}" in forced.stderr
    assert f"{problems[0].messages} messages dropped" in forced.stderr and "log time" in forced.stderr
    assert (tmp_path / "f" / "metrics.json").is_file()
