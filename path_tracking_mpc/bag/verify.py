"""What the bag-reading commands do before they read: check the whole bag, refuse a damaged one.

``ptmpc analyze``, ``compare``, ``identify`` and ``replay`` call :func:`checked_bags` with the bags
they were given. A bag with a damaged place (:func:`~.reader.check_bag`: a chunk failing its CRC,
decompression or parse, a summary or data section CRC mismatch, a cut file or one without summary)
is refused with :class:`~.errors.BagError` naming the file, the chunk and the byte offset, unless
``force``: then each damaged place is written to stderr with what it drops (messages, log-time
range) and the readers opened inside the returned context skip the damaged chunks. A bag without
a message is refused either way (:class:`~.errors.NoMessagesError`).
"""

from __future__ import annotations

import contextlib
import os
import sys
from collections.abc import Callable, Iterable
from pathlib import Path

from .errors import BagError, NoMessagesError
from .reader import check_bag, skipping_damaged_chunks
from .recover import lost_messages

__all__ = ["checked_bags"]


def _stderr(line: str) -> None:
    print(line, file=sys.stderr, flush=True)


def checked_bags(bags: Iterable[str | os.PathLike], force: bool = False, prog: str = "ptmpc",
                 warn: Callable[[str], None] = _stderr) -> contextlib.AbstractContextManager:
    """Check every bag; raise :class:`~.errors.BagError` for a damaged one (unless ``force``) or an
    empty one; return the context to read them in (skipping damaged chunks when ``force`` let a
    damaged bag through)."""
    skipping = False
    for bag in bags:
        bag = Path(bag)
        try:
            check = check_bag(bag)
        except OSError as exc:
            raise BagError(f"{bag}: {exc.strerror or exc}") from exc
        if check.problems:
            if not force:
                raise BagError(f"{check.summary()}; `ptmpc bag recover {bag}` rebuilds the bag from its "
                               "intact chunks, --force reads around the damage")
            for p in check.problems:
                warn(f"{prog}: warning: --force: {p.describe()}: skipped")
            warn(f"{prog}: warning: --force: {bag}: {lost_messages(check.problems)} dropped, "
                 f"{check.messages} read")
            skipping = True
        if check.messages == 0:
            raise NoMessagesError(f"{bag}: the bag holds no message")
    return skipping_damaged_chunks() if skipping else contextlib.nullcontext()
