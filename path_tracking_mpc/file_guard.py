"""What the commands read and where they write, bounded (issue 22, items 7 and 8).

* Input files (parameter files, track files, sweep configs, a bag's ``metadata.yaml``, a sweep's
  ``sweep.csv``) are read only from regular files under a size limit: :func:`check_regular_file`
  looks with ``os.stat`` first (which never blocks), so a FIFO, ``/dev/zero``, a directory or a
  socket is refused before it is opened, and :func:`read_bytes` opens with ``O_NONBLOCK`` and reads
  at most the limit (a file swapped or grown after the check still cannot hang or fill memory).
* YAML is parsed by :func:`load_yaml`: libyaml's safe loader, with aliases (``*name``) refused,
  as rcl's own parameter parser refuses them ("Will not support aliasing"). A 1 kB alias bomb
  (each mapping nine aliases of the one before) expands to 9**24 nodes; refused, it costs the
  parse of its 1 kB. Nesting deeper than :data:`MAX_YAML_DEPTH` is refused too.
* ``--out`` directories (:func:`check_out_dir`): new or empty, unless ``--overwrite``; never one
  that is or holds an input of the command.
* Small outputs that must never be seen half-written (``run.json``, a bag's ``metadata.yaml``):
  :func:`write_text_atomic` (a temporary file beside it, then a rename).

Every refusal is a :class:`~path_tracking_mpc.errors.ConfigError` naming the file or argument
(exit code 2 in ``ptmpc``).
"""

from __future__ import annotations

import os
import stat
from pathlib import Path
from typing import Any, Iterable

import yaml

from .errors import ConfigError

__all__ = ["MAX_YAML_DEPTH", "check_out_dir", "check_regular_file", "load_yaml", "read_bytes",
           "read_text", "write_text_atomic"]

#: libyaml's loader where PyYAML has it (~10x faster than the pure-Python one)
YAML_LOADER = getattr(yaml, "CSafeLoader", yaml.SafeLoader)

#: mappings and sequences nested deeper than this are refused (the shipped files nest 4 deep)
MAX_YAML_DEPTH = 64

_KINDS = ((stat.S_ISDIR, "a directory"), (stat.S_ISFIFO, "a FIFO (named pipe)"),
          (stat.S_ISCHR, "a character device"), (stat.S_ISBLK, "a block device"),
          (stat.S_ISSOCK, "a socket"))


def _kind(mode: int) -> str:
    return next((name for test, name in _KINDS if test(mode)), "not a regular file")


def check_regular_file(path: str | os.PathLike, what: str, max_bytes: int) -> os.stat_result:
    """The ``os.stat`` of ``path`` (symlinks followed) if it is a regular file of at most
    ``max_bytes``; else ConfigError naming ``what`` and the file. Never opens the file."""
    try:
        st = os.stat(path)
    except OSError as exc:
        raise ConfigError(f"cannot read {what} {path}: {exc.strerror}") from exc
    if not stat.S_ISREG(st.st_mode):
        raise ConfigError(f"{what} {path}: {_kind(st.st_mode)}, not a regular file")
    if st.st_size > max_bytes:
        raise ConfigError(f"{what} {path}: {st.st_size} bytes, more than the {max_bytes} a {what} may have")
    return st


def read_bytes(path: str | os.PathLike, what: str, max_bytes: int) -> bytes:
    """The bytes of a regular file of at most ``max_bytes`` (:func:`check_regular_file`). Opened
    non-blocking and checked again on the open descriptor; at most ``max_bytes + 1`` are read."""
    check_regular_file(path, what, max_bytes)
    try:
        fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK | getattr(os, "O_CLOEXEC", 0))
    except OSError as exc:
        raise ConfigError(f"cannot read {what} {path}: {exc.strerror}") from exc
    try:
        st = os.fstat(fd)
        if not stat.S_ISREG(st.st_mode):  # swapped after the check
            raise ConfigError(f"{what} {path}: {_kind(st.st_mode)}, not a regular file")
        chunks, left = [], max_bytes + 1
        while left > 0:
            chunk = os.read(fd, min(left, 1 << 20))
            if not chunk:
                break
            chunks.append(chunk)
            left -= len(chunk)
    except OSError as exc:
        raise ConfigError(f"cannot read {what} {path}: {exc.strerror}") from exc
    finally:
        os.close(fd)
    data = b"".join(chunks)
    if len(data) > max_bytes:  # grown after the check
        raise ConfigError(f"{what} {path}: more than the {max_bytes} bytes a {what} may have")
    return data


def read_text(path: str | os.PathLike, what: str, max_bytes: int) -> str:
    """:func:`read_bytes` decoded as UTF-8 (ConfigError ``not a text file`` naming the byte);
    newlines translated as ``Path.read_text`` does."""
    data = read_bytes(path, what, max_bytes)
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise ConfigError(f"{path}: not a text file ({exc.reason} at byte {exc.start})") from exc
    return text.replace("\r\n", "\n").replace("\r", "\n")


def load_yaml(text: str, source: str) -> Any:
    """The YAML document of ``text`` (safe tags only), ``source`` naming it in errors.

    Refused (ConfigError naming ``source`` and the line): aliases (``*name``, merge keys
    ``<<: *name`` included) and nesting deeper than :data:`MAX_YAML_DEPTH`. The document is
    composed first (libyaml; an alias there is a reference to its anchor's node, nothing is
    expanded yet), its node graph walked once, and only then constructed."""
    loader = YAML_LOADER(text)
    try:
        try:
            node = loader.get_single_node()
            if node is None:
                return None
            _check_nodes(node, text, source)
            return loader.construct_document(node)
        finally:
            loader.dispose()
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        line = f" line {mark.line + 1}" if mark is not None else ""
        raise ConfigError(f"{source}{line}: invalid YAML: {' '.join(str(exc).split())}") from exc
    except (ValueError, RecursionError) as exc:  # e.g. an integer of more digits than Python converts
        if isinstance(exc, ConfigError):
            raise
        raise ConfigError(f"{source}: invalid YAML: {' '.join(str(exc).split())}") from exc


def _check_nodes(root: yaml.Node, text: str, source: str) -> None:
    """Walk the composed node graph: a node reached twice is an alias (the composer hands back
    the anchored node itself), depth beyond :data:`MAX_YAML_DEPTH` is refused."""
    seen: set[int] = set()
    stack: list[tuple[yaml.Node, int]] = [(root, 0)]
    while stack:
        node, depth = stack.pop()
        if id(node) in seen:
            raise ConfigError(f"{source}{_alias_line(text)}: YAML aliases (*name) are refused (an alias "
                              "can expand a small file without bound; ROS 2's own parameter parser "
                              "refuses them too): write the values out")
        seen.add(id(node))
        if depth > MAX_YAML_DEPTH:
            raise ConfigError(f"{source} line {node.start_mark.line + 1}: YAML nested more than "
                              f"{MAX_YAML_DEPTH} deep")
        if isinstance(node, yaml.MappingNode):
            for k, v in node.value:
                stack.append((k, depth + 1))
                stack.append((v, depth + 1))
        elif isinstance(node, yaml.SequenceNode):
            stack.extend((v, depth + 1) for v in node.value)


def _alias_line(text: str) -> str:
    """`` line N`` of the first alias event of ``text`` (only on the error path: a second parse)."""
    try:
        for event in yaml.parse(text, Loader=YAML_LOADER):
            if isinstance(event, yaml.AliasEvent):
                return f" line {event.start_mark.line + 1} (alias *{event.anchor})"
    except yaml.YAMLError:
        pass
    return ""


def check_out_dir(out: str | os.PathLike, inputs: Iterable[str | os.PathLike] = (), overwrite: bool = False,
                  resume: str | None = None, option: str = "--out") -> Path:
    """Refuse, before any work, an output directory ``out`` that

    * exists and is not a directory;
    * is, or holds, one of ``inputs`` (a command never writes over what it reads, --overwrite or
      not; an input counts where it is and where it points, when it is a symlink);
    * exists and is not empty, unless ``overwrite`` (the files the command writes are replaced,
      others stay), or unless it holds ``resume`` (``ptmpc sweep``'s ``sweep.csv``: a sweep
      resumes into its own directory).

    Returns ``out`` as a Path. ConfigError names ``option`` and the directory."""
    p = Path(out)
    if p.exists() and not p.is_dir():
        raise ConfigError(f"{option} {out}: exists and is not a directory")
    target = p.resolve()
    for f in inputs:
        # where the input is (its directory resolved, the name as given: a symlink in --out is
        # written through) and where it points
        given = Path(f).absolute()
        for src in (given.parent.resolve() / given.name, given.resolve()):
            if src == target or target in src.parents:
                what = "is" if src == target else "holds"
                raise ConfigError(f"{option} {out}: {what} the input {f}; a command never writes where "
                                  "its inputs are (--overwrite included): choose another directory")
    if not p.is_dir() or overwrite:
        return p
    try:
        entries = sorted(os.listdir(p))
    except OSError as exc:
        raise ConfigError(f"{option} {out}: cannot list it: {exc.strerror}") from exc
    if entries and not (resume is not None and resume in entries):
        shown = ", ".join(entries[:3]) + (f" and {len(entries) - 3} more" if len(entries) > 3 else "")
        raise ConfigError(f"{option} {out}: not empty (holds {shown}); use a new or empty directory, or "
                          "--overwrite to write over the files this command writes")
    return p


def check_out_file(out: str | os.PathLike, overwrite: bool = False, option: str = "--json") -> Path:
    """Refuse, before any work, an output file ``out`` that exists (unless ``overwrite``), is not a
    regular file, or whose directory does not exist: a long command must not find out at its end
    that it cannot write, or silently replace a file. ConfigError names ``option`` and the path."""
    p = Path(out)
    if p.exists() and not p.is_file():
        raise ConfigError(f"{option} {out}: exists and is not a regular file")
    if p.exists() and not overwrite:
        raise ConfigError(f"{option} {out}: exists; choose another file, or --overwrite to replace it")
    parent = p.absolute().parent
    if not parent.is_dir():
        raise ConfigError(f"{option} {out}: its directory {parent} does not exist")
    if not os.access(parent, os.W_OK):
        raise ConfigError(f"{option} {out}: its directory {parent} is not writable")
    return p


def write_text_atomic(path: str | os.PathLike, text: str) -> Path:
    """Write ``text`` (UTF-8) to ``path`` through ``.<name>.tmp`` beside it and a rename: readers see
    the old file or the whole new one, never a part (a full disk leaves the old file, or none, and
    no temporary file). Raises the ``OSError``."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.tmp")
    try:
        with open(tmp, "w", encoding="utf-8") as f:
            f.write(text)
        os.replace(tmp, path)
    except BaseException:
        try:
            tmp.unlink()
        except OSError:
            pass
        raise
    return path
