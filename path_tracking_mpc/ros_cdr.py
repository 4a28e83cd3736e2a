"""Serialized CDR of the fixed-layout messages the stack publishes every step.

rclpy converts a Python message to C field by field: for the controller's nav_msgs/Path of 50
poses that is ~300 nested messages, ~0.4 ms per publish, measured as the largest single cost
of the lockstep loop. ``Publisher.publish`` also takes serialized bytes (public rclpy API), so
the per-step Path is written straight into a CDR buffer whose layout is computed once.

The layout is XCDR1 little endian, as rmw_fastrtps writes it: a 4-byte encapsulation header,
then each primitive aligned to its own size relative to the end of that header. A template is
checked once against rclpy's own ``serialize_message``/``deserialize_message`` at construction,
so a layout this module got wrong raises instead of publishing garbage.
"""

from __future__ import annotations

import numpy as np

from .measurement import ns_to_stamp

_ENCAPSULATION = b"\x00\x01\x00\x00"  # CDR little endian


def _align(offset: int, size: int) -> int:
    return (offset + size - 1) // size * size


class PathEncoder:
    """nav_msgs/Path bytes of ``n`` poses in ``frame_id`` (every pose stamped like the path).

    :meth:`encode` fills x, y and the yaw quaternion of each pose and the stamps, returning
    bytes for ``Publisher.publish``; z, qx and qy stay 0."""

    def __init__(self, n: int, frame_id: str):
        if n < 0:
            raise ValueError(f"a path has at least 0 poses, got {n}")
        self.n = n
        frame = frame_id.encode() + b"\x00"
        o = 8                                    # header.stamp: int32 sec, uint32 nanosec
        o = _align(o, 4) + 4 + len(frame)        # header.frame_id
        o = _align(o, 4)
        count_at = o
        o += 4                                   # sequence length
        stamps, poses = [], []
        for _ in range(n):
            o = _align(o, 4)
            stamps.append(o)
            o += 8
            o = _align(o, 4) + 4 + len(frame)
            o = _align(o, 8)
            poses.append(o)
            o += 7 * 8                           # position xyz, orientation xyzw: float64
        self._buf = bytearray(len(_ENCAPSULATION) + o)
        self._buf[:4] = _ENCAPSULATION
        body = memoryview(self._buf)[4:]
        for at in [0, *stamps]:
            body[at + 8:at + 12] = np.uint32(len(frame)).tobytes()
            body[at + 12:at + 12 + len(frame)] = frame
        body[count_at:count_at + 4] = np.uint32(n).tobytes()
        self._stamp_at = np.asarray([0, *stamps], dtype=np.intp) + 4
        self._pose_at = np.asarray(poses, dtype=np.intp) + 4
        self._bytes = np.frombuffer(self._buf, dtype=np.uint8)
        self._check(frame_id)

    def encode(self, xs, ys, yaws, stamp_ns: int) -> bytes:
        n = self.n
        values = np.zeros((n, 7), dtype="<f8")
        values[:, 0] = xs
        values[:, 1] = ys
        half = 0.5 * np.asarray(yaws, dtype=np.float64)
        values[:, 5] = np.sin(half)
        values[:, 6] = np.cos(half)
        sec, nsec = ns_to_stamp(int(stamp_ns))
        stamp = np.array([sec], dtype="<i4").tobytes() + np.array([nsec], dtype="<u4").tobytes()
        b = self._bytes
        st = np.frombuffer(stamp, dtype=np.uint8)
        b[self._stamp_at[:, None] + np.arange(8)] = st
        if n:
            b[self._pose_at[:, None] + np.arange(56)] = values.view(np.uint8).reshape(n, 56)
        return bytes(self._buf)

    def _check(self, frame_id: str) -> None:
        """The layout against rclpy's serialization (raises RuntimeError if they disagree)."""
        from rclpy.serialization import deserialize_message
        from nav_msgs.msg import Path

        rng = np.random.default_rng(1)
        xs, ys, yaws = rng.normal(size=(3, self.n)) * 100.0
        stamp_ns = 1_234_567_891_011
        msg = deserialize_message(self.encode(xs, ys, yaws, stamp_ns), Path)
        sec, nsec = ns_to_stamp(stamp_ns)
        ok = (msg.header.frame_id == frame_id and len(msg.poses) == self.n
              and (msg.header.stamp.sec, msg.header.stamp.nanosec) == (sec, nsec))
        for i, ps in enumerate(msg.poses):
            p, q = ps.pose.position, ps.pose.orientation
            ok = ok and ps.header.frame_id == frame_id and (ps.header.stamp.sec, ps.header.stamp.nanosec) == (
                sec, nsec) and (p.x, p.y, p.z, q.x, q.y) == (xs[i], ys[i], 0.0, 0.0, 0.0) and (
                q.z, q.w) == (np.sin(0.5 * yaws[i]), np.cos(0.5 * yaws[i]))
        if not ok:
            raise RuntimeError(f"PathEncoder layout for {self.n} poses in {frame_id!r} is not rclpy's")
