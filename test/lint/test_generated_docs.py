"""docs/ros_interface.md and docs/parameters.md are what the code generates, and the records they
are generated from agree with the code that publishes (no ROS graph needed)."""

from __future__ import annotations

import ast
import dataclasses
import importlib.util
from pathlib import Path

import pytest

from path_tracking_mpc import config
from path_tracking_mpc.analysis import reference_docs
from path_tracking_mpc.ros import interface as iface

ROOT = Path(__file__).resolve().parents[2]
DOCS = ROOT / "docs"


def test_checked_in_docs_are_what_the_code_generates():
    stale = [str(p.relative_to(ROOT)) for p in reference_docs.stale_reference_docs(DOCS)]
    assert not stale, f"stale: {', '.join(stale)}; run .venv/bin/python tools/generate_docs.py"


def test_a_changed_topic_record_makes_the_interface_doc_stale(tmp_path, monkeypatch):
    reference_docs.write_reference_docs(tmp_path)
    assert reference_docs.stale_reference_docs(tmp_path) == []
    timing = next(t for t in iface.TOPICS if t.name == iface.TOPIC_TIMING)
    changed = dataclasses.replace(timing, qos=iface.DATA_QOS, columns=timing.columns[:7])
    monkeypatch.setattr(iface, "TOPICS", tuple(changed if t is timing else t for t in iface.TOPICS))
    text = reference_docs.ros_interface_markdown()
    assert f"### `{iface.TOPIC_TIMING}` (1, 7)" in text
    assert reference_docs.stale_reference_docs(tmp_path) == [tmp_path / "ros_interface.md"]


def test_a_changed_parameter_makes_the_parameter_doc_stale(tmp_path, monkeypatch):
    reference_docs.write_reference_docs(tmp_path)
    spec = config.SCHEMA["mpc.sample_time"]
    monkeypatch.setitem(config.SCHEMA, spec.name, dataclasses.replace(spec, max=2.0))
    assert "| `mpc.sample_time` | float | `0.02` | [0.001, 2] |" in reference_docs.parameters_markdown()
    assert reference_docs.stale_reference_docs(tmp_path) == [tmp_path / "parameters.md"]


def test_check_script_exits_1_naming_the_stale_file(tmp_path, capsys):
    spec = importlib.util.spec_from_file_location("generate_docs", ROOT / "tools" / "generate_docs.py")
    tool = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(tool)
    assert tool.main(["--docs-dir", str(tmp_path)]) == 0
    assert tool.main(["--check", "--docs-dir", str(tmp_path)]) == 0
    (tmp_path / "parameters.md").write_text("edited by hand\n")
    capsys.readouterr()
    assert tool.main(["--check", "--docs-dir", str(tmp_path)]) == 1
    err = capsys.readouterr().err
    assert "parameters.md" in err and "ros_interface.md" not in err
    assert (tmp_path / "parameters.md").read_text() == "edited by hand\n"  # --check writes nothing


# --- the records against the code --------------------------------------------------------------

def test_timing_columns_are_what_the_plant_publishes():
    """/plant/timing = CommandTiming.summary() + sim_time + station (plant_simulator._publish_timing,
    codecs.timing_to_msg): 9 columns, the summary's keys first, in order."""
    from path_tracking_mpc.loop_timing import TIMING_KEYS, CommandTiming

    assert tuple(CommandTiming(0.02).summary()) == TIMING_KEYS
    assert iface.TIMING_LABEL.split(",") == [*TIMING_KEYS, *iface.TIMING_RUN_KEYS]
    assert len(iface.TIMING_COLUMNS) == 9
    plant = (ROOT / "path_tracking_mpc" / "nodes" / "plant_simulator.py").read_text()
    assert '**self.timing.summary(), "sim_time":' in plant and '"station": self._station' in plant


def test_condition_columns_follow_the_classifier_variables():
    """Table 1's four in the layout of the bags before the candidates (CONDITION_LABEL_V1), then the
    candidate variables, each as its RMS and its value."""
    from path_tracking_mpc.classifier import CANDIDATE_VARIABLES, PAPER_VARIABLES

    v1 = ("alpha", "switch_flag", "updated", *(f"rms_{v}" for v in PAPER_VARIABLES), *PAPER_VARIABLES)
    assert iface.CONDITION_NAMES_V1 == v1
    assert iface.CONDITION_NAMES == (*v1, *(f"rms_{v}" for v in CANDIDATE_VARIABLES), *CANDIDATE_VARIABLES)
    assert iface.CONDITION_LABEL_V1 == ",".join(("stamp_ns", *v1))


def test_qos_specs_are_the_profiles_in_use():
    rclpy_qos = pytest.importorskip("rclpy.qos")
    assert iface.PARAMETER_EVENTS_QOS.profile() == rclpy_qos.qos_profile_parameter_events
    assert iface.SERVICES_QOS.profile() == rclpy_qos.qos_profile_services_default
    pytest.importorskip("diagnostic_msgs")
    from path_tracking_mpc.ros.diagnostics import diagnostics_qos

    assert iface.DIAGNOSTICS_QOS.profile() == diagnostics_qos()


def _endpoints(path: Path) -> dict[str, set[str]]:
    """What a module creates with an interface name: ``iface.TOPIC_*`` / ``iface.SERVICE_*`` as the
    second argument of ``create_publisher`` (pub), ``create_subscription`` (sub), ``create_service``
    (server), ``create_client`` (client); ``subscribe_measurements`` subscribes the three sensors
    and a ``NodeDiagnostics`` publishes /diagnostics, a ``RunIdentity`` run/identity."""
    kinds = {"create_publisher": "pub", "create_subscription": "sub", "create_service": "server",
             "create_client": "client"}
    out: dict[str, set[str]] = {k: set() for k in kinds.values()}
    for call in ast.walk(ast.parse(path.read_text())):
        if not isinstance(call, ast.Call):
            continue
        fn = call.func.attr if isinstance(call.func, ast.Attribute) else getattr(call.func, "id", "")
        if fn in kinds and len(call.args) > 1:
            arg = call.args[1]
            if isinstance(arg, ast.Call) and getattr(arg.func, "attr", "") == "resolve" and arg.args:
                arg = arg.args[0]  # iface.resolve(iface.TOPIC_*, namespace): the name in a namespace
            if isinstance(arg, ast.Attribute) and isinstance(arg.value, ast.Name) and arg.value.id == "iface":
                out[kinds[fn]].add(getattr(iface, arg.attr))
        elif fn == "subscribe_measurements":
            out["sub"] |= {iface.TOPIC_ODOMETRY, iface.TOPIC_IMU, iface.TOPIC_STEERING}
        elif fn == "NodeDiagnostics":
            out["pub"].add(iface.TOPIC_DIAGNOSTICS)
        elif fn == "RunIdentity":  # ros.identity: publishes; reads the others' unless the reference
            out["pub"].add(iface.TOPIC_RUN_IDENTITY)
            if not any(k.arg == "reference" and getattr(k.value, "value", False) for k in call.keywords):
                out["sub"].add(iface.TOPIC_RUN_IDENTITY)
    return out


def _node_name(path: Path) -> str | None:
    """The module's ``NODE_NAME``, else the literal its Node class passes to ``super().__init__``."""
    tree = ast.parse(path.read_text())
    for stmt in tree.body:
        if isinstance(stmt, ast.Assign) and [getattr(t, "id", "") for t in stmt.targets] == ["NODE_NAME"]:
            return ast.literal_eval(stmt.value)
    for call in ast.walk(tree):
        fn = getattr(call, "func", None)
        if (isinstance(fn, ast.Attribute) and fn.attr == "__init__" and isinstance(fn.value, ast.Call)
                and getattr(fn.value.func, "id", "") == "super" and call.args
                and isinstance(call.args[0], ast.Constant)):
            return call.args[0].value
    return None


def test_publishers_and_subscribers_are_what_the_nodes_create():
    """Each node module's create_publisher / create_subscription / service calls match the records
    (/clock is read through rclpy's TimeSource, /parameter_events written by rclpy: not in the
    source), and every node a record names exists."""
    modules = {_node_name(p): p for p in sorted((ROOT / "path_tracking_mpc" / "nodes").glob("*.py"))}
    modules.pop(None, None)
    modules[iface.LAUNCHER_NODE] = ROOT / "path_tracking_mpc" / "stack" / "launcher.py"
    named = {n for t in iface.TOPICS for n in (*t.publishers, *t.subscribers)}
    named |= {n for s in iface.SERVICES for n in (*s.servers, *s.clients)}
    assert named - {iface.EVERY_NODE} <= set(modules), named - set(modules)
    assert set(iface.ALL_TOPICS_READERS) <= set(modules)
    for node, path in modules.items():
        found = _endpoints(path)
        published = {t.name for t in iface.TOPICS if node in t.publishers}
        want = {"pub": published - {iface.TOPIC_PARAMETER_EVENTS},
                "sub": {t.name for t in iface.TOPICS if node in t.subscribers} - {iface.TOPIC_CLOCK},
                "server": {s.name for s in iface.SERVICES if node in s.servers},
                "client": {s.name for s in iface.SERVICES if node in s.clients}}
        assert {k: sorted(v) for k, v in found.items()} == {k: sorted(v) for k, v in want.items()}, node
