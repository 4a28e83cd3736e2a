"""Minimal YAML emitter that reproduces yaml-cpp's block style (what rosbag2 writes).

yaml-cpp (``YAML::Emitter`` defaults) emits maps in insertion order, nests maps by 2 spaces, and
indents a sequence that is a map value by 2 spaces with the ``- `` marker, so a rosbag2
``metadata.yaml`` looks like::

    rosbag2_bagfile_information:
      version: 9
      topics_with_message_count:
        - topic_metadata:
            name: /odom

Scalars: ``true``/``false``, integers, ``~`` for null, ``""`` for the empty string, plain strings
when they round-trip as strings, double-quoted (JSON escaping, valid YAML) otherwise; empty
collections as ``[]`` / ``{}``.  The output is parsed back by PyYAML in the tests.
"""

from __future__ import annotations

import json
import re
from collections.abc import Mapping
from typing import Any

__all__ = ["dump_yaml"]

_PLAIN_RE = re.compile(r"^[A-Za-z0-9_/.][A-Za-z0-9_/.\-+]*$")
_NOT_PLAIN = re.compile(
    r"^(?:~|null|Null|NULL|true|True|TRUE|false|False|FALSE|yes|Yes|YES|no|No|NO|on|On|ON|off|Off"
    r"|OFF|y|Y|n|N|[-+]?(?:\d[\d_]*)?(?:\.\d*)?(?:[eE][-+]?\d+)?|\.inf|\.nan|0x[0-9a-fA-F]+|0o[0-7]+)$"
)


def _scalar(value: Any) -> str:
    if value is None:
        return "~"
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        return repr(value)
    text = str(value)
    if text and _PLAIN_RE.match(text) and not _NOT_PLAIN.match(text):
        return text
    return json.dumps(text, ensure_ascii=False)


def _is_block(value: Any) -> bool:
    return isinstance(value, (Mapping, list, tuple)) and len(value) > 0


def _emit(value: Any, indent: int, out: list[str]) -> None:
    pad = " " * indent
    if isinstance(value, Mapping):
        for key, item in value.items():
            if _is_block(item):
                out.append(f"{pad}{_scalar(key)}:")
                child = indent + 2
                _emit(item, child, out)
            else:
                out.append(f"{pad}{_scalar(key)}: {_inline(item)}")
    else:
        for item in value:
            if _is_block(item):
                lines: list[str] = []
                _emit(item, 0, lines)
                first, rest = lines[0], lines[1:]
                out.append(f"{pad}- {first}")
                out.extend(f"{pad}  {line}" for line in rest)
            else:
                out.append(f"{pad}- {_inline(item)}")


def _inline(value: Any) -> str:
    if isinstance(value, Mapping):
        return "{}"
    if isinstance(value, (list, tuple)):
        return "[]"
    return _scalar(value)


def dump_yaml(value: Any) -> str:
    """Block-style YAML for nested dict/list/scalars, ending with a newline."""
    if not _is_block(value):
        return _inline(value) + "\n"
    out: list[str] = []
    _emit(value, 0, out)
    return "\n".join(out) + "\n"
