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
