"""Serialized CDR of the fixed-layout messages the stack publishes every step.

rclpy converts a Python message to C field by field on every publish (~30 us for an Odometry,
~0.4 ms for the controller's nav_msgs/Path of 50 poses) after the message objects were built
in Python. ``Publisher.publish`` also takes serialized bytes (public rclpy API), so the per-step
messages are written straight into a CDR buffer whose layout is found once:

:class:`CdrTemplate` serializes a prototype with rclpy, finds the byte offset of every field that
changes per message (each set to a unique sentinel value, found exactly once in the bytes), and
then only patches those bytes. Everything else (frame ids, labels, sequence lengths) stays as
rclpy wrote it. At construction it encodes random values and checks them against rclpy's own
``deserialize_message``, so a template that got a layout wrong raises instead of publishing
garbage; a prototype whose variable parts change (another frame id, another label) needs a new
template. ``size`` cuts rclpy's trailing alignment padding off where the standard encoding ends
earlier (:func:`joint_state_size`).
"""

from __future__ import annotations

import copy
import re
from collections.abc import Callable, Sequence

import numpy as np

from ..measurement import ns_to_stamp

_ENCAPSULATION_BYTES = 4
_PATH_TOKEN = re.compile(r"([A-Za-z_][A-Za-z0-9_]*)(?:\[(\d+)\])?")


def _resolve(msg, path: str):
    """(parent object, attribute, index or None) of a dotted field path like ``poses[3].pose.x``."""
    obj = msg
    parts = path.split(".")
    for k, part in enumerate(parts):
        m = _PATH_TOKEN.fullmatch(part)
        if m is None:
            raise ValueError(f"bad field path {path!r}")
        name, index = m.group(1), m.group(2)
        if k == len(parts) - 1:
            return obj, name, None if index is None else int(index)
        obj = getattr(obj, name)
        if index is not None:
            obj = obj[int(index)]
    raise ValueError(f"bad field path {path!r}")


def _get(msg, path: str):
    obj, name, index = _resolve(msg, path)
    value = getattr(obj, name)
    return value if index is None else value[index]


def _set(msg, path: str, value) -> None:
    obj, name, index = _resolve(msg, path)
    if index is None:
        setattr(obj, name, value)
    else:
        getattr(obj, name)[index] = value


def _find_once(buf: bytes, pattern: bytes, align: int, what: str) -> int:
    hits = []
    start = buf.find(pattern)
    while start >= 0:
        if (start - _ENCAPSULATION_BYTES) % align == 0:
            hits.append(start)
        start = buf.find(pattern, start + 1)
    if len(hits) != 1:
        raise RuntimeError(f"CdrTemplate: field {what} found {len(hits)} times in the serialized prototype")
    return hits[0]


class CdrTemplate:
    """The serialized bytes of ``prototype`` with ``float_fields`` (float64 leaves, dotted paths
    with ``[i]`` for array items) and ``stamp_fields`` (builtin_interfaces/Time fields) patched
    per :meth:`encode`."""

    def __init__(self, prototype, float_fields: Sequence[str], stamp_fields: Sequence[str] = (),
                 size: Callable[[bytes], int] | None = None):
        # ROS on use: bags and their analysis load this module without rclpy
        from rclpy.serialization import serialize_message

        self.msg_type = type(prototype)
        self.float_fields = tuple(float_fields)
        self.stamp_fields = tuple(stamp_fields)
        probe = copy.deepcopy(prototype)
        floats = [float.fromhex(f"0x1.{0xA5C3E1 + i:06x}8p-511") for i in range(len(self.float_fields))]
        secs = [0x3A5C0000 + 2 * i for i in range(len(self.stamp_fields))]
        for path, v in zip(self.float_fields, floats):
            _set(probe, path, v)
        for path, sec in zip(self.stamp_fields, secs):
            stamp = _get(probe, path)
            stamp.sec, stamp.nanosec = sec, sec + 1
        raw = serialize_message(probe)
        self._float_at = np.array([_find_once(raw, np.float64(v).tobytes(), 8, p)
                                   for p, v in zip(self.float_fields, floats)], dtype=np.intp)
        self._sec_at = np.array([_find_once(raw, np.int32(sec).tobytes() + np.uint32(sec + 1).tobytes(), 4, p)
                                 for p, sec in zip(self.stamp_fields, secs)], dtype=np.intp)
        self._buf = bytearray(serialize_message(prototype))
        if len(self._buf) != len(raw):
            raise RuntimeError("CdrTemplate: the sentinel values changed the serialized size")
        if size is not None:  # drop trailing padding only: every patched field stays inside
            end = size(bytes(self._buf))
            ends = [int(a) + 8 for a in (*self._float_at, *self._sec_at)]
            if not max(ends, default=0) <= end <= len(self._buf):
                raise RuntimeError(f"CdrTemplate: size {end} cuts a field of {self.msg_type.__name__}")
            del self._buf[end:]
        self._bytes = np.frombuffer(self._buf, dtype=np.uint8)
        self._float_idx = self._float_at[:, None] + np.arange(8)
        self._stamp_idx = self._sec_at[:, None] + np.arange(8)
        self._check()

    def encode(self, values, stamp_ns: int | None = None) -> bytes:
        """Bytes of the prototype with ``values`` (one per float field, in order) and every stamp
        field set to ``stamp_ns`` (unchanged when None)."""
        v = np.asarray(values, dtype="<f8")
        if v.shape != (len(self.float_fields),):
            raise ValueError(f"{self.msg_type.__name__}: expected {len(self.float_fields)} values, "
                             f"got shape {v.shape}")
        if len(v):
            self._bytes[self._float_idx] = v.view(np.uint8).reshape(-1, 8)
        if stamp_ns is not None and len(self._sec_at):
            sec, nsec = ns_to_stamp(int(stamp_ns))
            stamp = np.frombuffer(np.int32(sec).tobytes() + np.uint32(nsec).tobytes(), dtype=np.uint8)
            self._bytes[self._stamp_idx] = stamp
        return bytes(self._buf)

    def _check(self) -> None:
        """Random values through :meth:`encode` and rclpy's deserializer (RuntimeError if wrong)."""
        # ROS on use: bags and their analysis load this module without rclpy
        from rclpy.serialization import deserialize_message

        saved = bytes(self._buf)
        values = np.random.default_rng(7).normal(size=len(self.float_fields)) * 1e3
        stamp_ns = 1_234_567_891_011
        msg = deserialize_message(self.encode(values, stamp_ns), self.msg_type)
        self._buf[:] = saved
        got = [float(_get(msg, p)) for p in self.float_fields]
        stamps = [(_get(msg, p).sec, _get(msg, p).nanosec) for p in self.stamp_fields]
        if got != values.tolist() or any(s != ns_to_stamp(stamp_ns) for s in stamps):
            raise RuntimeError(f"CdrTemplate: {self.msg_type.__name__} layout does not round-trip")


# --- reading: the fields a node needs, straight from the bytes of a raw subscription ----------

class CdrReader:
    """Sequential XCDR1 little-endian reader (primitives aligned to their size after the
    4-byte encapsulation header). Raises ValueError on a truncated or malformed buffer."""

    def __init__(self, data: bytes):
        if len(data) < _ENCAPSULATION_BYTES or data[1] != 1:
            raise ValueError("not a little-endian CDR buffer")
        self.data = data
        self.pos = _ENCAPSULATION_BYTES

    def _take(self, size: int, align: int) -> int:
        at = _ENCAPSULATION_BYTES + (self.pos - _ENCAPSULATION_BYTES + align - 1) // align * align
        end = at + size
        if end > len(self.data):
            raise ValueError(f"CDR buffer ends at {len(self.data)} bytes, needs {end}")
        self.pos = end
        return at

    def u32(self) -> int:
        return int.from_bytes(self.data[(at := self._take(4, 4)):at + 4], "little")

    def i32(self) -> int:
        return int.from_bytes(self.data[(at := self._take(4, 4)):at + 4], "little", signed=True)

    def f64s(self, n: int) -> np.ndarray:
        at = self._take(8 * n, 8) if n else self.pos
        return np.frombuffer(self.data, dtype="<f8", count=n, offset=at)

    def string(self) -> str:
        n = self.u32()
        if n == 0:
            return ""
        at = self._take(n, 1)
        if self.data[at + n - 1] != 0:
            raise ValueError("CDR string without its terminating NUL")
        return self.data[at:at + n - 1].decode("utf-8", errors="replace")

    def stamp_ns(self) -> int:
        sec, nsec = self.i32(), self.u32()
        return sec * 1_000_000_000 + nsec

    def header(self) -> tuple[int, str]:
        return self.stamp_ns(), self.string()

    def f64_sequence(self) -> np.ndarray:
        n = self.u32()
        if n > len(self.data):
            raise ValueError(f"sequence of {n} doubles in a {len(self.data)}-byte buffer")
        return self.f64s(n)


def read_stamp_ns(data: bytes, msg_type: str) -> int:
    """The measurement stamp of a serialized message of the stack, without building the message
    (a bag holds ~10 per control step): the ``stamp_ns`` column of a one-row
    std_msgs/Float64MultiArray, else the ``header.stamp`` a stamped type starts with."""
    if msg_type.endswith("Float64MultiArray"):
        dims, offset, values = read_matrix(data)
        keys = dims[1][0].split(",") if len(dims) == 2 else []
        if "stamp_ns" not in keys or offset + keys.index("stamp_ns") >= len(values):
            raise ValueError(f"{msg_type} without a stamp_ns column")
        return int(values[offset + keys.index("stamp_ns")])
    return CdrReader(data).stamp_ns()


def read_odometry(data: bytes) -> tuple[int, str, str, np.ndarray, np.ndarray]:
    """nav_msgs/Odometry: (stamp_ns, frame_id, child_frame_id, pose [x y z qx qy qz qw],
    twist [vx vy vz wx wy wz])."""
    r = CdrReader(data)
    stamp, frame = r.header()
    child = r.string()
    pose = r.f64s(7)
    r.f64s(36)
    twist = r.f64s(6)
    r.f64s(36)
    return stamp, frame, child, pose, twist


def read_imu(data: bytes) -> tuple[int, str, np.ndarray, np.ndarray]:
    """sensor_msgs/Imu: (stamp_ns, frame_id, angular_velocity, linear_acceleration)."""
    r = CdrReader(data)
    stamp, frame = r.header()
    r.f64s(4 + 9)
    angular = r.f64s(3)
    r.f64s(9)
    linear = r.f64s(3)
    r.f64s(9)
    return stamp, frame, angular, linear


def read_joint_state(data: bytes) -> tuple[int, str, list[str], np.ndarray]:
    """sensor_msgs/JointState: (stamp_ns, frame_id, names, positions)."""
    r = CdrReader(data)
    stamp, frame = r.header()
    return stamp, frame, _joint_names(r, len(data)), r.f64_sequence()


def _joint_names(r: "CdrReader", size: int) -> list[str]:
    """A string sequence of joint names, its length checked against the buffer's ``size``."""
    n = r.u32()
    if n > size:
        raise ValueError(f"{n} joint names in a {size}-byte buffer")
    return [r.string() for _ in range(n)]


def read_joint_trajectory(data: bytes) -> tuple[int, str, list[str], list[tuple[np.ndarray, ...]]]:
    """trajectory_msgs/JointTrajectory: (stamp_ns, frame_id, joint_names, points), each point
    (positions, velocities, accelerations, effort) (time_from_start not read)."""
    r = CdrReader(data)
    stamp, frame = r.header()
    names = _joint_names(r, len(data))
    n_points = r.u32()
    if n_points > len(data):
        raise ValueError(f"{n_points} trajectory points in a {len(data)}-byte buffer")
    points = []
    for _ in range(n_points):
        points.append(tuple(r.f64_sequence() for _ in range(4)))
        r.i32(), r.u32()  # time_from_start
    return stamp, frame, names, points


def joint_state_size(data: bytes) -> int:
    """Bytes of a serialized sensor_msgs/JointState in standard XCDR1: up to the end of its last
    field (``effort``'s). rclpy's Fast-CDR 2 also aligns the elements of an EMPTY float64
    sequence to 8 bytes and so writes 4 bytes of padding after it: trailing after an empty
    ``effort``, which rosbags (a message ends at most 3 bytes after its last field) rejects with
    ``CDR message size mismatch``; in the middle after an empty ``position`` or ``velocity``, which
    no cut can mend (the plant fills both). Both decoders read the cut message."""
    r = CdrReader(data)
    r.header()
    n = r.u32()
    if n > len(data):
        raise ValueError(f"{n} joint names in a {len(data)}-byte buffer")
    for _ in range(n):
        r.string()
    for _ in range(3):  # position, velocity, effort
        r.f64_sequence()
    return r.pos


def read_matrix(data: bytes) -> tuple[list[tuple[str, int, int]], int, np.ndarray]:
    """std_msgs/Float64MultiArray: ([(label, size, stride), ...], data_offset, data)."""
    r = CdrReader(data)
    n = r.u32()
    if n > len(data):
        raise ValueError(f"{n} dimensions in a {len(data)}-byte buffer")
    dims = [(r.string(), r.u32(), r.u32()) for _ in range(n)]
    offset = r.u32()
    return dims, offset, r.f64_sequence()
