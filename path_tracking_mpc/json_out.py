"""JSON that every reader parses: a non-finite float (NaN, inf) is written as ``null``.

Python's ``json`` writes NaN as the bare token ``NaN``, which RFC 8259 does not have: ``jq``,
JavaScript's ``JSON.parse`` and strict parsers reject the whole file. The outputs that can hold a
figure that could not be computed (``identify.json``: a parameter the run does not excite;
``calibrate.json``; ``bench.json``: a figure without its package) go through :func:`dumps`.
"""

from __future__ import annotations

import json
import math
from typing import Any


def finite_or_none(obj: Any) -> Any:
    """``obj`` with every non-finite float (numpy scalars too) replaced by None, recursively
    through dicts, lists and tuples (tuples become lists, as json writes them)."""
    if isinstance(obj, dict):
        return {k: finite_or_none(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [finite_or_none(v) for v in obj]
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if hasattr(obj, "dtype") and getattr(obj, "ndim", None) == 0:  # a numpy scalar
        value = obj.item()
        return finite_or_none(value)
    return obj


def dumps(obj: Any, **kwargs) -> str:
    """``json.dumps`` of :func:`finite_or_none` (``obj``), refusing any NaN left (``allow_nan=False``)."""
    return json.dumps(finite_or_none(obj), allow_nan=False, **kwargs)
