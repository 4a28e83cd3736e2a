"""The launcher's ROS domain probing: a held lock file or a used DDS port skips a domain."""

from __future__ import annotations

import socket

import pytest

from path_tracking_mpc.stack.launcher import LaunchError
from path_tracking_mpc.stack.processes import _ports_free, pick_domain_id


def test_two_leases_never_share_a_domain_and_release_frees_it():
    a = pick_domain_id(60, 100)
    b = pick_domain_id(60, 100)
    try:
        assert a.domain_id != b.domain_id
    finally:
        b.release()
    c = pick_domain_id(b.domain_id, b.domain_id)  # released: that very domain can be taken again
    assert c.domain_id == b.domain_id
    c.release()
    a.release()


def test_a_domain_whose_first_participant_port_is_bound_is_skipped():
    lease = pick_domain_id(60, 100)
    d = lease.domain_id
    lease.release()
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("0.0.0.0", 7410 + 250 * d))  # what a DDS participant of domain d would hold
        assert not _ports_free(d)
        with pytest.raises(LaunchError, match="no free ROS domain"):
            pick_domain_id(d, d)
    assert _ports_free(d)


def test_a_held_domain_is_skipped():
    a = pick_domain_id(60, 100)
    try:
        with pytest.raises(LaunchError):
            pick_domain_id(a.domain_id, a.domain_id)
    finally:
        a.release()


def test_running_watch_confirms_a_named_intruder_on_its_second_look_and_an_unnamed_one_after_its_grace(
        monkeypatch):
    from path_tracking_mpc.stack import launcher

    unnamed = f"_NODE_NAMESPACE_UNKNOWN_/{launcher.iface.UNNAMED_NODE} (publishing /vehicle/odometry)"
    named = "/intruder (publishing /vehicle/odometry)"
    allowed_later = f"_NODE_NAMESPACE_UNKNOWN_/{launcher.iface.UNNAMED_NODE} (publishing /planning/track)"
    looks = {0.0: [unnamed, named, allowed_later], 0.5: [unnamed, named, allowed_later],
             1.0: [unnamed, named], 2.5: [unnamed, named, "/junk_injector (publishing /planning/track)"],
             3.0: [unnamed, named], 3.5: []}
    now = {"t": 0.0}
    monkeypatch.setattr(launcher, "foreign_nodes", lambda node, cars, before_start: looks[now["t"]])
    watch = launcher._IntruderWatch(None, [], ["junk_injector"])

    def check(t):
        now["t"] = t
        return watch.check(t)

    assert check(0.0) == []                      # a first look confirms nothing
    assert check(0.2) == []                      # not yet time for the next look
    assert check(0.5) == [named]                 # named: the second look is the verdict
    assert check(1.0) == [named]                 # the unnamed one is still within its grace
    assert check(2.5) == [named]                 # the allowed node got its name: never a verdict
    assert launcher.UNNAMED_PUBLISHER_GRACE_S == 3.0
    assert check(3.0) == sorted([named, unnamed])  # unnamed for 3 s: an intruder after all
    assert check(3.5) == []                      # gone
