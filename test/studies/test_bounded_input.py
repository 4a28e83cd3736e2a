"""Input that hangs or eats memory, and --out over user files (issue 22, items 7 and 8).

Every bad input is fed to every command that takes it, through the real entry point
(``python -m path_tracking_mpc.cli`` in its own session, address space capped, killed as a group
if it outlives its timeout): exit code 2, one line on stderr naming the file or argument, no
traceback, done in seconds, and a user's file left as it was.
"""

from __future__ import annotations

import os
import resource
import signal
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import pytest

from path_tracking_mpc import config, track_files
from path_tracking_mpc.studies import sweep_spec

#: ~80 interpreter starts, ~3 min on a 2-core machine: not in make test-fast (the same checks
#: in-process, without the commands, are test/core/test_file_guard.py and test_track_budget.py)
pytestmark = pytest.mark.slow

ROOT = Path(__file__).resolve().parents[2]
THUNDERHILL = ROOT / "config" / "tracks" / "thunderhill_race_clothoids.csv"

#: wall seconds a refusal may take (an interpreter start and the parser's imports, ~2 s, on a
#: loaded 2-core machine), and after which a command counts as hung and is killed
#: (``PTMPC_TEST_HANG_S``: shorter, to try a test red with its check removed)
REFUSAL_S = 30.0
HANG_S = float(os.environ.get("PTMPC_TEST_HANG_S", "60"))
#: the children's address space: a read to MemoryError stops here, not at the machine's RAM
MEMORY_CAP = 4 * 1024 ** 3


@dataclass
class Result:
    returncode: int
    stdout: str
    stderr: str
    wall: float


def _cap_memory() -> None:
    resource.setrlimit(resource.RLIMIT_AS, (MEMORY_CAP, MEMORY_CAP))


def ptmpc(*args) -> Result:
    """``ptmpc ARGS`` in a new session; a hang fails the test after :data:`HANG_S`, its process
    group terminated (a launcher then stops its nodes, a pool its workers), killed if it stays."""
    env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST", PYTHONPATH=str(ROOT))
    t0 = time.monotonic()
    proc = subprocess.Popen([sys.executable, "-m", "path_tracking_mpc.cli", *map(str, args)], text=True,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, stdin=subprocess.DEVNULL,
                            start_new_session=True, preexec_fn=_cap_memory, env=env, cwd=ROOT)
    try:
        out, err = proc.communicate(timeout=HANG_S)
    except subprocess.TimeoutExpired:
        # SIGTERM first: a launcher stops its nodes (each in its own session) before it exits
        os.killpg(proc.pid, signal.SIGTERM)
        try:
            out, err = proc.communicate(timeout=30)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            out, err = proc.communicate()
        pytest.fail(f"ptmpc {' '.join(map(str, args))} still running after {HANG_S} s (a hang): "
                    f"{err[-2000:]}")
    return Result(proc.returncode, out, err, time.monotonic() - t0)


def assert_refused(res: Result, *names: str) -> None:
    """Exit 2, one line on stderr naming each of ``names``, no traceback, within seconds."""
    text = res.stdout + res.stderr
    assert "Traceback" not in text, text[-3000:]
    assert res.returncode == 2, f"exit {res.returncode}: {text[-3000:]}"
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1, res.stderr
    for name in names:
        assert str(name) in lines[0], lines[0]
    assert res.wall < REFUSAL_S, f"took {res.wall:.1f} s"


# --- the bad files ----------------------------------------------------------------------------------

def alias_bomb(tmp_path: Path) -> Path:
    """The report's 1 kB bomb: nested mappings, each nine aliases of the one before (9**24 leaves)."""
    lines = ["/**:", "  ros__parameters:", "    a0: &a0 {x: 1, y: 2}"]
    for i in range(1, 25):
        lines.append(f"    a{i}: &a{i} {{" + ", ".join(f"k{j}: *a{i - 1}" for j in range(9)) + "}")
    f = tmp_path / "bomb.yaml"
    f.write_text("\n".join(lines) + "\n")
    assert f.stat().st_size < 3000
    return f


def fifo(tmp_path: Path) -> Path:
    f = tmp_path / "pipe.yaml"
    os.mkfifo(f)
    return f


def oversized(tmp_path: Path, limit: int, name: str) -> Path:
    f = tmp_path / name
    with open(f, "wb") as fh:
        fh.truncate(limit + 1)  # sparse: no disk
    return f


BAD_FILES = {
    "alias_bomb": lambda tmp, limit, name: alias_bomb(tmp),
    "dev_zero": lambda tmp, limit, name: Path("/dev/zero"),
    "fifo": lambda tmp, limit, name: fifo(tmp),
    "oversized": lambda tmp, limit, name: oversized(tmp, limit, name),
}

#: what stderr says for each bad file (beside its name)
SAYS = {"alias_bomb": "YAML aliases", "dev_zero": "a character device, not a regular file",
        "fifo": "a FIFO (named pipe), not a regular file", "oversized": "bytes, more than"}


# --- the commands ---------------------------------------------------------------------------------

#: every command taking --params (OUT: a new directory; BAG: a bag argument, never reached)
PARAMS_COMMANDS = {
    "experiment fig4": ["experiment", "fig4", "--out", "OUT"],
    "experiment switching": ["experiment", "switching", "--out", "OUT", "--cars", "shipped",
                             "--roads", "paper"],
    "launch": ["launch", "--scenario", "circle", "--out", "OUT", "--no-progress"],
    "excite": ["excite", "--out", "OUT", "--no-progress"],
    "identify": ["identify", "BAG", "--out", "OUT"],
    "calibrate": ["calibrate", "--out", "OUT"],
    "sweep": ["sweep", "--out", "OUT", "--duration", "1"],
}

#: every command taking --track
TRACK_COMMANDS = {
    "experiment table3": ["experiment", "table3", "--out", "OUT"],
    "launch": ["launch", "--scenario", "normal", "--out", "OUT", "--no-progress"],
}

#: every command writing an --out directory
OUT_COMMANDS = {
    **{k: v for k, v in PARAMS_COMMANDS.items()},
    "experiment table3": ["experiment", "table3", "--out", "OUT"],
    "demo": ["demo", "--out", "OUT"],
    "analyze": ["analyze", "BAG", "--out", "OUT"],
    "compare": ["compare", "BAG", "--out", "OUT"],
    "bench": ["bench", "--out", "OUT"],
    "faults": ["faults", "--out", "OUT", "--cases", "qp_forced_to_fail", "--duration", "2"],
}

#: commands reading a bag given on the command line
BAG_COMMANDS = {k: OUT_COMMANDS[k] for k in ("analyze", "compare", "identify")}


def fill(argv: list[str], tmp_path: Path, out: Path | None = None, bag: Path | None = None) -> list[str]:
    out = out or tmp_path / "out"
    bag = bag or tmp_path / "no_bag"
    return [str(out) if a == "OUT" else str(bag) if a == "BAG" else a for a in argv]


# --- item 7: input that hangs or eats memory --------------------------------------------------------

@pytest.mark.parametrize("bad", list(BAD_FILES))
@pytest.mark.parametrize("command", list(PARAMS_COMMANDS))
def test_a_bad_params_file_is_refused_in_seconds(tmp_path, command, bad):
    f = BAD_FILES[bad](tmp_path, config.MAX_PARAM_FILE_BYTES, "big.yaml")
    res = ptmpc(*fill(PARAMS_COMMANDS[command], tmp_path), "--params", f)
    assert_refused(res, f, SAYS[bad])
    assert not (tmp_path / "out").exists() or not any((tmp_path / "out").iterdir())


@pytest.mark.parametrize("bad", ["dev_zero", "fifo", "oversized"])
@pytest.mark.parametrize("command", list(TRACK_COMMANDS))
def test_a_bad_track_file_is_refused_in_seconds(tmp_path, command, bad):
    f = BAD_FILES[bad](tmp_path, track_files.MAX_TRACK_FILE_BYTES, "big.csv")
    res = ptmpc(*fill(TRACK_COMMANDS[command], tmp_path), "--track", f)
    assert_refused(res, f, SAYS[bad])


@pytest.mark.parametrize("command", list(TRACK_COMMANDS))
def test_a_track_of_too_many_rows_is_refused(tmp_path, command):
    f = tmp_path / "many.csv"
    n = track_files.MAX_TRACK_ROWS + 1
    f.write_text("x_m,y_m\n" + "".join(f"{i * 0.5:.1f},0\n" for i in range(n)))
    res = ptmpc(*fill(TRACK_COMMANDS[command], tmp_path), "--track", f)
    assert_refused(res, f, f"{n} rows, more than the {track_files.MAX_TRACK_ROWS}")


@pytest.mark.parametrize("laps", [100, 5])
@pytest.mark.parametrize("command", list(TRACK_COMMANDS))
def test_laps_beyond_the_memory_budget_are_refused_before_anything_starts(tmp_path, command, laps):
    """--laps 100 (the allowed maximum) was a MemoryError in Track._close_pairs, 5 laps 100 s and
    1.7 GB of speed planning before any node started: both over track.MAX_PATH_SAMPLES."""
    res = ptmpc(*fill(TRACK_COMMANDS[command], tmp_path), "--track", THUNDERHILL, "--laps", laps)
    assert_refused(res, THUNDERHILL, f"laps {laps} (--laps", "more than the 30000")
    assert not (tmp_path / "out" / "logs").exists()  # no node started


@pytest.mark.parametrize("bad", list(BAD_FILES))
def test_a_bad_sweep_config_is_refused_in_seconds(tmp_path, bad):
    f = BAD_FILES[bad](tmp_path, sweep_spec.MAX_SWEEP_CONFIG_BYTES, "big.yaml")
    res = ptmpc("sweep", "--out", tmp_path / "out", "--sweep-config", f)
    assert_refused(res, f, SAYS[bad])


def _bag_with_metadata(tmp_path: Path, make) -> Path:
    bag = tmp_path / "bag"
    bag.mkdir()
    (bag / "bag_0.mcap").write_bytes(b"")
    make(bag / "metadata.yaml")
    return bag


METADATA = {
    "alias_bomb": (lambda p: p.write_text(alias_bomb(p.parent.parent).read_text()
                                          .replace("/**:", "rosbag2_bagfile_information:")), "YAML aliases"),
    "fifo": (os.mkfifo, "a FIFO (named pipe), not a regular file"),
    "oversized": (lambda p: oversized(p.parent, 16 * 1024 ** 2, p.name), "bytes, more than"),
}


@pytest.mark.parametrize("bad", list(METADATA))
@pytest.mark.parametrize("command", list(BAG_COMMANDS))
def test_a_bad_bag_metadata_yaml_is_refused_in_seconds(tmp_path, command, bad):
    make, says = METADATA[bad]
    bag = _bag_with_metadata(tmp_path, make)
    res = ptmpc(*fill(BAG_COMMANDS[command], tmp_path, bag=bag))
    assert_refused(res, bag / "metadata.yaml", says)


# --- item 8: --out never writes over a user's files -----------------------------------------------------

def _user_file(d: Path, name: str = "notes.txt") -> tuple[Path, bytes, int]:
    d.mkdir(parents=True, exist_ok=True)
    f = d / name
    f.write_bytes(b"the user's own notes\n")
    return f, f.read_bytes(), f.stat().st_mtime_ns


def assert_untouched(f: Path, data: bytes, mtime: int) -> None:
    assert f.read_bytes() == data and f.stat().st_mtime_ns == mtime
    assert sorted(p.name for p in f.parent.iterdir()) == [f.name], "the command wrote into --out"


@pytest.mark.parametrize("command", list(OUT_COMMANDS))
def test_an_out_holding_a_user_file_is_refused(tmp_path, command):
    out = tmp_path / "out"
    f, data, mtime = _user_file(out)
    res = ptmpc(*fill(OUT_COMMANDS[command], tmp_path, out=out))
    assert_refused(res, f"--out {out}: not empty (holds notes.txt)", "--overwrite")
    assert_untouched(f, data, mtime)


@pytest.mark.parametrize("command", list(PARAMS_COMMANDS))
def test_an_out_holding_the_params_file_is_refused_even_with_overwrite(tmp_path, command):
    """The report: ``ptmpc launch --out DIR --params DIR/params.yaml`` wrote the merged parameters
    over the very file it was given."""
    out = tmp_path / "out"
    f, data, mtime = _user_file(out, "params.yaml")
    f.write_text("/**:\n  ros__parameters:\n    scenario:\n      duration: 1.0\n")
    data, mtime = f.read_bytes(), f.stat().st_mtime_ns
    res = ptmpc(*fill(PARAMS_COMMANDS[command], tmp_path, out=out), "--params", f, "--overwrite")
    assert_refused(res, f"--out {out}: holds the input {f}")
    assert_untouched(f, data, mtime)


@pytest.mark.parametrize("command", list(TRACK_COMMANDS))
def test_an_out_holding_the_track_file_is_refused(tmp_path, command):
    out = tmp_path / "out"
    f, _, _ = _user_file(out, "road.csv")
    f.write_text(THUNDERHILL.read_text())
    data, mtime = f.read_bytes(), f.stat().st_mtime_ns
    res = ptmpc(*fill(TRACK_COMMANDS[command], tmp_path, out=out), "--track", f, "--overwrite")
    assert_refused(res, f"--out {out}: holds the input {f}")
    assert_untouched(f, data, mtime)


@pytest.mark.parametrize("command", list(BAG_COMMANDS))
def test_an_out_that_is_or_holds_the_bag_is_refused(tmp_path, command):
    run = tmp_path / "run"
    bag = run / "bag"
    f, data, mtime = _user_file(bag, "metadata.yaml")
    for out in (bag, run):
        res = ptmpc(*fill(BAG_COMMANDS[command], tmp_path, out=out, bag=bag), "--overwrite")
        assert_refused(res, f"--out {out}: {'is' if out == bag else 'holds'} the input {bag}")
        assert_untouched(f, data, mtime)


def test_overwrite_lets_a_command_into_a_non_empty_out(tmp_path):
    """--overwrite passes the --out check (here analyze then refuses the missing bag); the user's
    file stays."""
    out = tmp_path / "out"
    f, data, mtime = _user_file(out)
    res = ptmpc("analyze", tmp_path / "no_bag", "--out", out, "--overwrite")
    assert res.returncode == 2 and "not empty" not in res.stderr and "no_bag" in res.stderr, res.stderr
    assert f.read_bytes() == data and f.stat().st_mtime_ns == mtime


def test_an_out_naming_a_file_is_refused(tmp_path):
    f, data, mtime = _user_file(tmp_path / "d", "a_file")
    res = ptmpc("experiment", "fig4", "--out", f, "--overwrite")
    assert_refused(res, f"--out {f}: exists and is not a directory")
    assert f.read_bytes() == data and f.stat().st_mtime_ns == mtime


def test_bench_json_is_checked_before_the_bench_runs(tmp_path):
    """``bench --json FILE``: an existing file is kept (refused without --overwrite), a file in a
    missing directory or a directory is refused, all before any lap runs."""
    f, data, mtime = _user_file(tmp_path / "d", "figures.json")
    assert_refused(ptmpc("bench", "--no-table3", "--json", f), f"--json {f}: exists; choose another file")
    assert f.read_bytes() == data and f.stat().st_mtime_ns == mtime
    missing = tmp_path / "nowhere" / "b.json"
    assert_refused(ptmpc("bench", "--no-table3", "--json", missing),
                   f"its directory {missing.parent} does not")
    assert_refused(ptmpc("bench", "--no-table3", "--json", tmp_path, "--overwrite"),
                   f"--json {tmp_path}: exists and is not a regular file")


#: a directory nobody can make (under /proc even root gets ENOENT)
UNMAKEABLE = Path("/proc/1/ptmpc_out")
#: the --out commands that read no bag first (those refuse the missing bag before any write)
WRITING_COMMANDS = [k for k in OUT_COMMANDS if k not in BAG_COMMANDS]


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="/proc is Linux's")
@pytest.mark.parametrize("command", WRITING_COMMANDS)
def test_an_out_that_cannot_be_made_is_refused(tmp_path, command):
    res = ptmpc(*fill(OUT_COMMANDS[command], tmp_path, out=UNMAKEABLE))
    assert_refused(res, str(UNMAKEABLE), "No such file or directory")


@pytest.fixture
def full_disk(tmp_path):
    """A 64 kB tmpfs, filled to the last byte (where this process may mount one: root)."""
    mnt = tmp_path / "full"
    mnt.mkdir()
    if subprocess.run(["mount", "-t", "tmpfs", "-o", "size=64k", "tmpfs", str(mnt)],
                      capture_output=True).returncode != 0:
        pytest.skip("cannot mount a tmpfs here")
    try:
        with open(mnt / "filler", "wb", buffering=0) as f:
            try:
                while True:
                    f.write(b"\0" * 4096)
            except OSError:
                pass
        yield mnt
    finally:
        subprocess.run(["umount", "-l", str(mnt)], capture_output=True)


def test_a_full_disk_under_out_is_an_error_not_a_traceback(full_disk):
    res = ptmpc("launch", "--scenario", "circle", "--duration", "1", "--no-progress",
                "--out", full_disk / "run")
    assert_refused(res, "No space left on device")
