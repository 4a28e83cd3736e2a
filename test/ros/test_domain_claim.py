"""One run per domain: a launch claims its ROS domain (a lock file naming its pid) and refuses a
domain whose stack topics someone else publishes."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from path_tracking_mpc.config import ConfigError
from path_tracking_mpc.stack.processes import claim_domain, domain_lock_path, pick_domain_id

HOLD = ("import fcntl, os, sys, time; f = open(sys.argv[1], 'a+'); fcntl.flock(f, fcntl.LOCK_EX); "
        "f.truncate(0); f.write(f'{os.getpid()}\\n'); f.flush(); print('held', flush=True); time.sleep(60)")


def _free_domain() -> int:
    lease = pick_domain_id(60, 100)
    lease.release()
    return lease.domain_id


def test_a_held_domain_is_refused_naming_the_holder():
    d = _free_domain()
    holder = subprocess.Popen([sys.executable, "-c", HOLD, str(domain_lock_path(d))], stdout=subprocess.PIPE,
                              text=True)
    try:
        assert holder.stdout.readline().strip() == "held"
        taken = rf"domain {d} is taken by another ptmpc launch \(pid {holder.pid}"
        with pytest.raises(ConfigError, match=taken):
            claim_domain(d)
    finally:
        holder.kill()
        holder.wait()


def test_a_stale_lock_file_of_a_dead_launcher_is_taken_over():
    d = _free_domain()
    dead = subprocess.run([sys.executable, "-c", HOLD.replace("time.sleep(60)", "pass"),
                           str(domain_lock_path(d))], capture_output=True, text=True, check=True)
    assert dead.stdout.strip() == "held"
    assert domain_lock_path(d).read_text().strip().isdigit()  # the dead launcher's pid is still there
    lease = claim_domain(d)
    try:
        assert lease.domain_id == d
        assert domain_lock_path(d).read_text().strip() == str(os.getpid())
    finally:
        lease.release()


def _launch(out: Path, domain: int, *extra: str) -> list[str]:
    return [sys.executable, "-m", "path_tracking_mpc.cli", "launch", "--scenario", "circle", "--controller",
            "beta", "--out", str(out), "--no-progress", "--domain-id", str(domain), *extra]


def test_a_second_launch_in_one_domain_is_refused_naming_the_first(tmp_path):
    pytest.importorskip("rclpy")
    d = _free_domain()
    first = subprocess.Popen(_launch(tmp_path / "first", d, "--realtime", "--duration", "60"),
                             stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    try:
        plant_log = tmp_path / "first" / "logs" / "plant_simulator.log"
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline and first.poll() is None:
            if plant_log.exists() and "]: running" in plant_log.read_text(errors="replace"):
                break
            time.sleep(0.2)
        assert first.poll() is None, "the first launch ended before it ran"
        second = subprocess.run(_launch(tmp_path / "second", d, "--duration", "1"), capture_output=True,
                                text=True, timeout=120)
        assert second.returncode == 2, second.stderr
        assert f"pid {first.pid}" in second.stderr
        assert "Traceback" not in second.stderr
        assert not (tmp_path / "second" / "run.json").exists()  # no story of a run that never was
    finally:
        first.send_signal(signal.SIGINT)
        try:
            first.wait(timeout=60)
        except subprocess.TimeoutExpired:
            first.kill()
            first.wait()


def test_a_foreign_publisher_of_the_stack_topics_refuses_the_launch(tmp_path, monkeypatch):
    """Someone else (a ``ptmpc replay --loop``, a test node) publishes vehicle/odometry in the
    domain: the launch is refused naming it (before its nodes start, or once its graph is up)."""
    rclpy = pytest.importorskip("rclpy")
    from nav_msgs.msg import Odometry

    from path_tracking_mpc.ros import interface as iface

    d = _free_domain()
    monkeypatch.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")  # as the launcher's nodes
    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=d)
    try:
        node = rclpy.create_node("foreign_odometry", context=ctx)
        node.create_publisher(Odometry, iface.TOPIC_ODOMETRY, 10)
        res = subprocess.run(_launch(tmp_path / "run", d, "--duration", "1"), capture_output=True, text=True,
                             timeout=120)
        assert res.returncode == 2, res.stderr
        assert "/foreign_odometry" in res.stderr and "/vehicle/odometry" in res.stderr
        assert "Traceback" not in res.stderr
        assert not (tmp_path / "run" / "run.json").exists()
    finally:
        rclpy.try_shutdown(context=ctx)
