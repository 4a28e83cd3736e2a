"""What a writer leaves on disk when its process dies or its disk fills (issue 22, items 4 and 10):
chunks flushed on a wall-time bound, and a write error that ends the bag recoverably."""

from __future__ import annotations

import errno
import shutil
from pathlib import Path

import pytest

from path_tracking_mpc.bag.errors import NoMessagesError
from path_tracking_mpc.bag.recover import recover
from path_tracking_mpc.bag.writer import BagWriter

pytest.importorskip("rclpy")

from std_msgs.msg import String  # noqa: E402

T0 = 1_000_000_000
RATE_HZ = 100
SECONDS = 5
BOUND_S = 1.0


class FakeClock:
    """Monotonic seconds the test moves by hand (the bound is on wall time: no sleeping here)."""

    def __init__(self):
        self.t = 0.0

    def __call__(self) -> float:
        return self.t


def _killed_copy(bag: Path, tmp_path: Path) -> Path:
    """What a SIGKILL at this moment would leave: the bag's files as the OS holds them now."""
    copy = tmp_path / "killed"
    shutil.copytree(bag, copy)
    return copy


def _write_seconds(w: BagWriter, clock: FakeClock, seconds: float) -> int:
    n = int(seconds * RATE_HZ)
    for i in range(n):
        clock.t = i / RATE_HZ
        w.write("/a", String(data=f"message {i:05d}"), T0 + i * 10_000_000)
    return n


def test_a_kill_loses_at_most_the_time_bound(tmp_path):
    clock = FakeClock()
    w = BagWriter(tmp_path / "bag", chunk_size=64 << 20, max_cache_duration=BOUND_S, clock=clock)
    w.add_topic("/a", "std_msgs/msg/String")
    written = _write_seconds(w, clock, SECONDS)
    res = recover(_killed_copy(w.path, tmp_path))
    w.close()
    # the chunk size alone would keep all of it in memory: every message older than the bound is on disk
    assert res["recovered"]
    assert written - BOUND_S * RATE_HZ <= res["messages"] < written


def test_without_the_time_bound_a_kill_loses_everything(tmp_path):
    """The contrast: one big chunk, never full, lives only in memory."""
    clock = FakeClock()
    w = BagWriter(tmp_path / "bag", chunk_size=64 << 20, max_cache_duration=0, clock=clock)
    w.add_topic("/a", "std_msgs/msg/String")
    _write_seconds(w, clock, SECONDS)
    with pytest.raises(NoMessagesError):
        recover(_killed_copy(w.path, tmp_path))
    w.close()


def test_flush_if_due_writes_a_chunk_whose_messages_stopped(tmp_path):
    clock = FakeClock()
    w = BagWriter(tmp_path / "bag", chunk_size=64 << 20, max_cache_duration=BOUND_S, clock=clock)
    w.add_topic("/a", "std_msgs/msg/String")
    for i in range(10):
        w.write("/a", String(data=f"message {i}"), T0 + i)
    assert not w.flush_if_due()          # younger than the bound: stays in memory
    clock.t = BOUND_S
    assert w.flush_if_due()
    res = recover(_killed_copy(w.path, tmp_path))
    w.close()
    assert res["messages"] == 10


def test_a_write_error_ends_the_bag_recoverably(tmp_path):
    room = 20_000
    w = BagWriter(tmp_path / "bag", chunk_size=2048, fail_after_bytes=room)
    w.add_topic("/a", "std_msgs/msg/String")
    errors = []
    for i in range(2000):
        try:
            w.write("/a", String(data=f"message {i:05d} " + "x" * 40), T0 + i * 10_000_000)
        except OSError as exc:
            errors.append(exc)
    assert errors and errors[0].errno == errno.ENOSPC
    assert w.failed is errors[0] and all(e.errno == errno.ENOSPC for e in errors)
    w.close()                            # never raises; writes nothing more
    w.close()
    mcap = w.mcap_path
    assert mcap.stat().st_size <= room
    res = recover(w.path)                # here the disk has room again
    assert res["recovered"] and 0 < res["messages"] < 2000
    assert not (tmp_path / ".bag.recovering").exists()


def test_recovery_on_a_full_disk_leaves_the_bag_as_it_was(tmp_path, monkeypatch):
    """``bag recover`` where the disk is still full: the error, the damaged bag untouched (still
    recoverable later) and no ``.bag.recovering`` work directory left behind."""
    import functools

    from path_tracking_mpc.bag import recover as recover_module

    w = BagWriter(tmp_path / "bag", chunk_size=2048)
    w.add_topic("/a", "std_msgs/msg/String")
    for i in range(500):
        w.write("/a", String(data=f"message {i:05d} " + "x" * 40), T0 + i * 10_000_000)
    killed = _killed_copy(w.path, tmp_path)   # no summary: needs recovery
    w.close()
    before = sorted(p.name for p in killed.iterdir())
    monkeypatch.setattr(recover_module, "BagWriter", functools.partial(BagWriter, fail_after_bytes=4000))
    with pytest.raises(OSError) as exc:
        recover(killed)
    assert exc.value.errno == errno.ENOSPC
    assert sorted(p.name for p in killed.iterdir()) == before
    assert not (tmp_path / ".killed.recovering").exists()
    monkeypatch.undo()
    assert recover(killed)["recovered"]
