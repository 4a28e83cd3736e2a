"""A node dies mid-run (the path publisher, SIGKILL): the run ends ``failed`` naming it, and the
bag still holds every command the plant applied (run.json ``messages_lost`` counts them against
the plant's final /plant/timing)."""

from __future__ import annotations

import signal
import time

import pytest

pytest.importorskip("rclpy")

from path_tracking_mpc.ros import interface as iface  # noqa: E402
from path_tracking_mpc.stack.launcher import commands_lost  # noqa: E402
from path_tracking_mpc.stack.processes import pick_domain_id  # noqa: E402
from path_tracking_mpc.studies.faults import LaunchedRun  # noqa: E402


def test_path_publisher_killed_mid_run_leaves_every_applied_command_in_the_bag(tmp_path):
    lease = pick_domain_id()
    lease.release()  # the launcher claims it (--domain-id)
    run = LaunchedRun(tmp_path / "run", ["--scenario", "normal", "--controller", "switched",
                                         "--duration", "30"], lease.domain_id)
    assert run.wait_running()
    time.sleep(0.8)
    assert run.kill("path_publisher", signal.SIGKILL)
    rc = run.wait(300.0)
    run.orphans()
    info = run.run_json()
    assert rc == 1
    assert info["failed_node"] == "path_publisher" and "path_publisher" in info["failure"]
    assert info["completed"] is False
    # counted against the plant's own count of applied commands, in the bag
    assert info["messages_lost"] == {}
    assert commands_lost(run.out / "bag") == {}


def test_commands_lost_counts_the_applied_commands_the_bag_lacks(tmp_path):
    """The count itself: a bag whose last /plant/timing says more commands were applied than it
    holds (the check must see the difference, not only a clean bag)."""
    from path_tracking_mpc.bag.writer import BagWriter
    from path_tracking_mpc.ros import codecs

    bag = tmp_path / "bag"
    writer = BagWriter(bag)
    ts = 20_000_000
    command_topic = iface.resolve(iface.TOPIC_COMMAND, "/")
    for k in range(3):
        writer.write(command_topic, codecs.command_to_msg(k * ts, 0.0, 0.0, 0.0), k * ts)
    timing = {key: 0.0 for key in ("published", "deadline_misses", "max_latency_ms", "dropped",
                                   "max_publish_lateness_ms", "misses_after_late_publish")}
    timing.update(answered=5.0, sim_time=0.1, station=1.0)
    writer.write(iface.resolve(iface.TOPIC_TIMING, "/"), codecs.timing_to_msg(timing), 4 * ts)
    writer.close()
    assert commands_lost(bag) == {command_topic: 2}
