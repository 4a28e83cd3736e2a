"""``ros2msg`` schema text for MCAP / rosbag2, built exactly like rosbag2 Jazzy builds it.

Format (``rosbag2_cpp::LocalMessageDefinitionSource::get_full_text`` in Jazzy, which the MCAP
storage plugin stores in the Schema record with encoding ``ros2msg``)::

    <verbatim text of share/<pkg>/msg/<Type>.msg of the root type>
    \\n================================================================================\\n
    MSG: <dep_pkg>/<DepType>\\n
    <verbatim text of the dependency's .msg>
    ... (one block per dependency)

* Dependencies are found with rosbag2's regex: the first token of each line, i.e. the field type
  (array suffixes ``[]``, ``[N]``, ``[<=N]`` stripped).  Primitive types (and bounded strings, whose
  token never matches) are not dependencies.  An unqualified type ``Foo`` resolves to the package
  of the *referring* message (``<pkg>/Foo``), except ``Header`` which means ``std_msgs/Header``
  (ROS convention; rosbag2 itself would look for ``<pkg>/Header``, which does not exist).
* Each message's dependencies are visited in sorted order (rosbag2 keeps them in a
  ``std::set<std::string>``), depth first; every type appears once (the first time it is reached).
  Because rosbag2's dependency names are the strings written in the .msg file, they are
  ``pkg/Type`` (no ``/msg/``); we normalise to that form too, so the separator line is
  ``MSG: std_msgs/Header``.
* Files are located through the ament index (``ament_index_python``), which works on a sourced
  system install and, when ``AMENT_PREFIX_PATH`` is set, with the PyPI wheels; otherwise we fall
  back to ``<sys.prefix>/share/<pkg>/msg/<Type>.msg`` (where the wheels install ``share/``) and to
  every prefix in ``AMENT_PREFIX_PATH``.

``type_description_hash`` returns the RIHS01 hash that rosidl generated next to the .msg file
(``share/<pkg>/msg/<Type>.json``), or ``""`` when unavailable (rosbag2 accepts an empty hash).
"""

from __future__ import annotations

import functools
import json
import os
import re
import sys
from pathlib import Path

__all__ = [
    "PRIMITIVE_TYPES",
    "SEPARATOR",
    "MessageDefinitionNotFound",
    "find_interface_file",
    "message_definition",
    "msg_dependencies",
    "normalize_type",
    "type_description_hash",
]

SEPARATOR = "=" * 80

# rosbag2's list plus wstring (rosbag2 would misread a wstring field as a dependency).
PRIMITIVE_TYPES = frozenset(
    {
        "bool", "byte", "char", "float32", "float64", "int8", "uint8", "int16", "uint16",
        "int32", "uint32", "int64", "uint64", "string", "wstring",
    }
)

# Same expression as rosbag2: start of a line, optional blanks, the type token, optional array
# suffix, then whitespace (so bounded strings such as ``string<=8`` never match).
_MSG_FIELD_TYPE_RE = re.compile(r"(?:^|\n)\s*([a-zA-Z0-9_/]+)(?:\[[^\]]*\])?\s+")
_NAME = r"[a-zA-Z][a-zA-Z0-9_]*"
_TYPE_RE = re.compile(rf"^({_NAME})/(?:({_NAME})/)?({_NAME})$")


class MessageDefinitionNotFound(LookupError):
    """No interface file for the requested type in any known share directory."""


def normalize_type(msg_type: str) -> tuple[str, str, str]:
    """Split ``pkg/msg/Type`` or ``pkg/Type`` into ``(pkg, "msg", Type)``."""
    match = _TYPE_RE.match(msg_type.strip())
    if not match:
        raise ValueError(f"not a ROS interface type name: {msg_type!r}")
    pkg, ns, name = match.groups()
    return pkg, ns or "msg", name


def _share_dirs(pkg: str) -> list[Path]:
    dirs: list[Path] = []
    try:
        # a ROS install's package index, where there is one
        from ament_index_python.packages import get_package_share_directory

        dirs.append(Path(get_package_share_directory(pkg)))
    except Exception:  # noqa: BLE001, S110 - PackageNotFoundError / AMENT_PREFIX_PATH unset
        pass
    for prefix in [sys.prefix, *os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep)]:
        if prefix:
            dirs.append(Path(prefix) / "share" / pkg)
    return dirs


@functools.cache
def find_interface_file(msg_type: str, ext: str = ".msg") -> Path:
    """Path of the ``.msg`` (or ``.json``/``.idl`` with ``ext``) file for ``msg_type``."""
    pkg, ns, name = normalize_type(msg_type)
    for share in _share_dirs(pkg):
        candidate = share / ns / f"{name}{ext}"
        if candidate.is_file():
            return candidate
    raise MessageDefinitionNotFound(f"{pkg}/{ns}/{name}{ext} not found (searched ament index, "
                                    f"{sys.prefix}/share, AMENT_PREFIX_PATH)")


@functools.cache
def _msg_text(msg_type: str) -> str:
    # newline="" keeps the file byte-for-byte (rosbag2 reads it in binary mode).
    with open(find_interface_file(msg_type), encoding="utf-8", newline="") as f:
        return f.read()


def msg_dependencies(text: str, package: str) -> list[str]:
    """Sorted, de-duplicated ``pkg/Type`` names of the non-primitive field types in ``text``."""
    deps: set[str] = set()
    for match in _MSG_FIELD_TYPE_RE.finditer(text):
        token = match.group(1)
        if token in PRIMITIVE_TYPES:
            continue
        if "/" not in token:
            token = "std_msgs/Header" if token == "Header" else f"{package}/{token}"
        try:
            pkg, _, name = normalize_type(token)
        except ValueError:
            continue
        deps.add(f"{pkg}/{name}")
    return sorted(deps)


@functools.cache
def message_definition(msg_type: str) -> str:
    """Full ``ros2msg`` schema text for ``msg_type`` (e.g. ``"nav_msgs/msg/Odometry"``)."""
    root_pkg, _, root_name = normalize_type(msg_type)
    seen: set[str] = {f"{root_pkg}/{root_name}"}

    def append(type_name: str, depth: int) -> str:
        if depth <= 0:
            raise RecursionError(f"max recursion depth resolving definition of {msg_type}")
        text = _msg_text(type_name)
        out = [text]
        for dep in msg_dependencies(text, normalize_type(type_name)[0]):
            if dep in seen:
                continue
            seen.add(dep)
            out.append(f"\n{SEPARATOR}\nMSG: {dep}\n")
            out.append(append(dep, depth - 1))
        return "".join(out)

    return append(f"{root_pkg}/{root_name}", 50)


@functools.cache
def type_description_hash(msg_type: str) -> str:
    """RIHS01 type hash from rosidl's generated ``<Type>.json``; ``""`` if not available."""
    try:
        pkg, ns, name = normalize_type(msg_type)
        with open(find_interface_file(msg_type, ".json"), encoding="utf-8") as f:
            data = json.load(f)
        full = f"{pkg}/{ns}/{name}"
        for entry in data.get("type_hashes", []):
            if entry.get("type_name") == full:
                return str(entry.get("hash_string", ""))
    except (OSError, ValueError, LookupError):
        pass
    return ""
