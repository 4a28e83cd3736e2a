"""QoS profiles <-> the YAML that rosbag2 Jazzy (bag format version 9) stores.

A profile is stored as a mapping with exactly these keys, in this order (``rosbag2_storage/qos.cpp``
``convert<Rosbag2QoS>::encode`` with version 9: policies as the ``rmw_qos_*_policy_to_str`` strings,
durations as ``{sec, nsec}``)::

    history: keep_last            # system_default | keep_last | keep_all | unknown
    depth: 10
    reliability: reliable         # system_default | reliable | best_effort | unknown | best_available
    durability: volatile          # system_default | transient_local | volatile | unknown | best_available
    deadline: {sec: 0, nsec: 0}   # (block style in the file)
    lifespan: {sec: 0, nsec: 0}
    liveliness: automatic         # system_default | automatic | manual_by_topic | unknown | best_available
    liveliness_lease_duration: {sec: 0, nsec: 0}
    avoid_ros_namespace_conventions: false

Infinite durations as reported by the RMW are ``{sec: 9223372036, nsec: 854775807}``.

Where rosbag2 puts it:

* ``metadata.yaml`` (version 9): ``offered_qos_profiles`` is a YAML *sequence* of those mappings
  (version <= 8 stored a string here; Jazzy's reader decodes a sequence for version 9).
* MCAP channel metadata ``offered_qos_profiles``: a *string*, ``YAML::Dump`` of the same sequence
  (``serialize_rclcpp_qos_vector``), i.e. block style without trailing newline, ``[]`` when empty.

This module needs rclpy only for converting to/from :class:`rclpy.qos.QoSProfile`.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from typing import Any

from ..file_guard import load_yaml
from .yamlfmt import dump_yaml

__all__ = [
    "DEFAULT_QOS",
    "INFINITE_NSEC",
    "INFINITE_SEC",
    "normalize_qos",
    "normalize_qos_list",
    "parse_qos_list",
    "qos_list_yaml",
    "qos_to_profile",
]

INFINITE_SEC = 9223372036
INFINITE_NSEC = 854775807

_HISTORY = ("system_default", "keep_last", "keep_all", "unknown")
_RELIABILITY = ("system_default", "reliable", "best_effort", "unknown", "best_available")
_DURABILITY = ("system_default", "transient_local", "volatile", "unknown", "best_available")
_LIVELINESS = ("system_default", "automatic", "manual_by_node", "manual_by_topic", "unknown",
               "best_available")
# rmw enum values (rmw/types.h) - used when a v<=8 bag stored integers.
_HISTORY_INT = {0: "system_default", 1: "keep_last", 2: "keep_all", 3: "unknown"}
_RELIABILITY_INT = {0: "system_default", 1: "reliable", 2: "best_effort", 3: "unknown",
                    4: "best_available"}
_DURABILITY_INT = {0: "system_default", 1: "transient_local", 2: "volatile", 3: "unknown",
                   4: "best_available"}
_LIVELINESS_INT = {0: "system_default", 1: "automatic", 2: "manual_by_node", 3: "manual_by_topic",
                   4: "unknown", 5: "best_available"}

# rmw_qos_profile_default as rosbag2 would write it.
DEFAULT_QOS: dict[str, Any] = {
    "history": "keep_last",
    "depth": 10,
    "reliability": "reliable",
    "durability": "volatile",
    "deadline": {"sec": 0, "nsec": 0},
    "lifespan": {"sec": 0, "nsec": 0},
    "liveliness": "system_default",
    "liveliness_lease_duration": {"sec": 0, "nsec": 0},
    "avoid_ros_namespace_conventions": False,
}


def _policy(value: Any, names: tuple[str, ...], ints: dict[int, str], key: str) -> str:
    if hasattr(value, "name") and not isinstance(value, str):  # rclpy enum member
        value = value.name
    if isinstance(value, bool):
        raise TypeError(f"invalid QoS {key}: {value!r}")
    if isinstance(value, int):
        if value not in ints:
            raise ValueError(f"invalid QoS {key}: {value!r}")
        return ints[value]
    text = str(value).strip().lower()
    if text not in names:
        raise ValueError(f"invalid QoS {key}: {value!r} (expected one of {names})")
    return text


def _duration(value: Any, key: str) -> dict[str, int]:
    if value is None:
        return {"sec": 0, "nsec": 0}
    if hasattr(value, "nanoseconds"):  # rclpy.duration.Duration
        ns = int(value.nanoseconds)
        return {"sec": ns // 1_000_000_000, "nsec": ns % 1_000_000_000}
    if isinstance(value, Mapping):
        return {"sec": int(value.get("sec", 0)), "nsec": int(value.get("nsec", 0))}
    if isinstance(value, (int, float)) and not isinstance(value, bool):
        ns = round(float(value) * 1e9)
        return {"sec": ns // 1_000_000_000, "nsec": ns % 1_000_000_000}
    raise ValueError(f"invalid QoS duration {key}: {value!r}")


def normalize_qos(qos: Any = None) -> dict[str, Any]:
    """One profile (``dict``, ``rclpy.qos.QoSProfile`` or ``None``) as a rosbag2 v9 mapping.

    Missing dict keys take ``rmw_qos_profile_default`` values; float durations are seconds.
    """
    if qos is None:
        return {k: (dict(v) if isinstance(v, dict) else v) for k, v in DEFAULT_QOS.items()}
    if not isinstance(qos, Mapping):  # rclpy QoSProfile (duck-typed)
        qos = {
            "history": qos.history,
            "depth": qos.depth,
            "reliability": qos.reliability,
            "durability": qos.durability,
            "deadline": qos.deadline,
            "lifespan": qos.lifespan,
            "liveliness": qos.liveliness,
            "liveliness_lease_duration": qos.liveliness_lease_duration,
            "avoid_ros_namespace_conventions": qos.avoid_ros_namespace_conventions,
        }
    unknown = set(qos) - set(DEFAULT_QOS)
    if unknown:
        raise ValueError(f"unknown QoS keys: {sorted(unknown)}")
    merged = {**DEFAULT_QOS, **qos}
    return {
        "history": _policy(merged["history"], _HISTORY, _HISTORY_INT, "history"),
        "depth": int(merged["depth"]),
        "reliability": _policy(merged["reliability"], _RELIABILITY, _RELIABILITY_INT,
                               "reliability"),
        "durability": _policy(merged["durability"], _DURABILITY, _DURABILITY_INT, "durability"),
        "deadline": _duration(merged["deadline"], "deadline"),
        "lifespan": _duration(merged["lifespan"], "lifespan"),
        "liveliness": _policy(merged["liveliness"], _LIVELINESS, _LIVELINESS_INT, "liveliness"),
        "liveliness_lease_duration": _duration(merged["liveliness_lease_duration"],
                                               "liveliness_lease_duration"),
        "avoid_ros_namespace_conventions": bool(merged["avoid_ros_namespace_conventions"]),
    }


def normalize_qos_list(qos: Any) -> list[dict[str, Any]]:
    """``None`` -> ``[default]``; a profile -> ``[profile]``; a list of profiles -> list."""
    if qos is None:
        return [normalize_qos(None)]
    if isinstance(qos, (list, tuple)):
        return [normalize_qos(q) for q in qos]
    return [normalize_qos(qos)]


def qos_list_yaml(profiles: Iterable[Mapping[str, Any]]) -> str:
    """The MCAP channel-metadata string: ``YAML::Dump`` of the profile sequence."""
    return dump_yaml([dict(p) for p in profiles]).rstrip("\n")


def parse_qos_list(value: Any) -> list[dict[str, Any]]:
    """Inverse of the above; accepts the v9 sequence, a YAML string (v4..v9) or ``""``."""
    if value is None or value == "":
        return []
    if isinstance(value, str):
        value = load_yaml(value, "offered_qos_profiles")  # no YAML alias expanded
        if not value:
            return []
    if isinstance(value, Mapping):
        value = [value]
    return [normalize_qos(v) for v in value]


def qos_to_profile(profiles: Iterable[Mapping[str, Any]], default_depth: int = 10):
    """An ``rclpy.qos.QoSProfile`` offering what the recorded publishers offered.

    Like ``Rosbag2QoS::adapt_offer_to_recorded_offers``: the first profile's reliability and
    durability, keep_last history (recorded depth if positive, else ``default_depth``), finite
    non-zero deadline/lifespan/lease copied.  No profiles -> rclpy's default (reliable, volatile).
    """
    from rclpy.duration import Duration  # ROS on use: bags and their analysis load this module without rclpy
    from rclpy.qos import (
        DurabilityPolicy,
        HistoryPolicy,
        LivelinessPolicy,
        QoSProfile,
        ReliabilityPolicy,
    )  # ROS on use: bags and their analysis load this module without rclpy

    profiles = [normalize_qos(p) for p in profiles]
    if not profiles:
        return QoSProfile(depth=default_depth)
    p = profiles[0]
    depth = p["depth"] if p["history"] == "keep_last" and p["depth"] > 0 else default_depth
    rel = p["reliability"]
    if rel not in ("reliable", "best_effort"):
        rel = "reliable"
    dur = p["durability"]
    if dur not in ("volatile", "transient_local"):
        dur = "volatile"
    kwargs: dict[str, Any] = {
        "history": HistoryPolicy.KEEP_LAST,
        "depth": max(depth, 1),
        "reliability": ReliabilityPolicy[rel.upper()],
        "durability": DurabilityPolicy[dur.upper()],
    }
    for key in ("deadline", "lifespan", "liveliness_lease_duration"):
        d = p[key]
        if (d["sec"], d["nsec"]) not in ((0, 0), (INFINITE_SEC, INFINITE_NSEC)):
            kwargs[key] = Duration(seconds=d["sec"], nanoseconds=d["nsec"])
    if p["liveliness"] in ("automatic", "manual_by_topic"):
        kwargs["liveliness"] = LivelinessPolicy[p["liveliness"].upper()]
    return QoSProfile(**kwargs)
