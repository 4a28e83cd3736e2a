"""Bags are verified on read: chunk, summary and data section CRCs, decompression, cut files,
ambiguous directories, bad metadata.yaml; every bag-reading command refuses what it cannot trust
with exit 2 and one line on stderr (issue 22, items 3 and 9)."""

from __future__ import annotations

import re
import shutil
import struct
import subprocess
import sys
from pathlib import Path

import pytest

from path_tracking_mpc.bag.errors import BagCorruptError, BagError, NoMessagesError
from path_tracking_mpc.bag.mcapfile import McapFile
from path_tracking_mpc.bag.reader import BagReader, check_bag, read_metadata, skipping_damaged_chunks
from path_tracking_mpc.bag.recover import recover
from path_tracking_mpc.bag.writer import BagWriter

rclpy = pytest.importorskip("rclpy")

from std_msgs.msg import String  # noqa: E402

T0 = 1_000_000_000
N = 300


def _text(i: int) -> str:
    return f"message {i:04d} " + "x" * (i % 41)


def make_bag(path: Path, compression: str = "zstd", n: int = N, chunk_size: int = 2048) -> Path:
    """A closed bag of ``n`` String messages on /a (10 ms apart), several chunks."""
    with BagWriter(path, compression=compression, chunk_size=chunk_size) as w:
        w.add_topic("/a", "std_msgs/msg/String")
        for i in range(n):
            w.write("/a", String(data=_text(i)), T0 + i * 10_000_000)
    return path


def mcap_of(bag: Path) -> Path:
    return next(bag.glob("*.mcap"))


def texts(reader: BagReader) -> list[str]:
    return [m[3].data for m in reader.messages()]


def chunk_data_range(mcap: Path, number: int) -> tuple[int, int]:
    """[start, end) of chunk ``number``'s compressed bytes in the file."""
    ci = McapFile(mcap).summary.chunk_indexes[number]
    start = ci.chunk_start_offset + 9 + 8 + 8 + 8 + 4 + 4 + len(ci.compression) + 8
    return start, start + ci.compressed_size


def flip(path: Path, offset: int, bit: int = 0) -> None:
    data = bytearray(path.read_bytes())
    data[offset] ^= 1 << bit
    path.write_bytes(bytes(data))


def flip_that_matters(mcap: Path, number: int, where: float, bit: int = 3) -> int:
    """Flip ``bit`` of the first byte from ``where`` (fraction) into chunk ``number``'s compressed
    data whose flip changes what it decompresses to (lz4 and zstd can reference repeated bytes
    whose offsets may flip to identical bytes); returns the offset."""
    from path_tracking_mpc.bag.mcapfile import ChunkDamage, _decompress

    ci = McapFile(mcap).summary.chunk_indexes[number]
    start, end = chunk_data_range(mcap, number)
    data = mcap.read_bytes()
    clean_bytes = _decompress(ci.compression, data[start:end], ci.uncompressed_size)
    first = start + int((end - start) * where)
    if not ci.compression:  # a digit of a message's text: only the CRC can see it
        first = data.index(b"message ", first) + 9
    for at in range(first, end):
        buf = bytearray(data[start:end])
        buf[at - start] ^= 1 << bit
        try:
            if _decompress(ci.compression, bytes(buf), ci.uncompressed_size) == clean_bytes:
                continue
        except ChunkDamage:
            pass
        flip(mcap, at, bit)
        return at
    raise AssertionError("no flip that matters")


def chunk_messages(bag: Path, number: int) -> list[str]:
    """The texts of chunk ``number`` of a clean bag (log times from its index)."""
    ci = McapFile(mcap_of(bag)).summary.chunk_indexes[number]
    return [m[3].data for m in BagReader(bag).messages()
            if ci.message_start_time <= m[2] <= ci.message_end_time]


@pytest.fixture(scope="module")
def clean(tmp_path_factory) -> dict[str, Path]:
    root = tmp_path_factory.mktemp("clean")
    return {c: make_bag(root / c, c) for c in ("zstd", "lz4", "none")}


def copy(clean_bag: Path, tmp_path: Path, name: str = "bag") -> Path:
    dst = tmp_path / name
    shutil.copytree(clean_bag, dst)
    return dst


# --- chunk CRCs ---------------------------------------------------------------------------------

@pytest.mark.parametrize("compression", ["zstd", "lz4", "none"])
@pytest.mark.parametrize("where", [0.3, 0.5, 0.9])
def test_a_flipped_bit_in_a_chunk_is_named_by_our_reader_and_by_rosbags(clean, tmp_path, compression, where):
    from rosbags.rosbag2 import Reader

    bag = copy(clean[compression], tmp_path)
    mcap = mcap_of(bag)
    offset = McapFile(mcap).summary.chunk_indexes[2].chunk_start_offset
    flip_that_matters(mcap, 2, where)
    lost = chunk_messages(clean[compression], 2)
    assert lost
    with pytest.raises(BagCorruptError) as err:
        texts(BagReader(bag))
    p = err.value.problem
    assert (p.file, p.kind, p.chunk, p.offset) == (mcap, "chunk", 2, offset)
    assert f"chunk 2 at byte {offset}" in str(err.value) and str(mcap) in str(err.value)
    check = check_bag(bag)
    assert [(q.kind, q.chunk, q.messages) for q in check.problems] == [("chunk", 2, len(lost))]
    assert check.messages == N - len(lost)
    with pytest.raises(Exception):  # noqa: B017, PT011 - rosbags rejects the same file
        with Reader(bag) as reader:
            list(reader.messages())
    # skipping: everything but that chunk, in order
    with skipping_damaged_chunks():
        reader = BagReader(bag)
        got = texts(reader)
    assert got == [_text(i) for i in range(N) if _text(i) not in lost]
    assert [q.chunk for q in reader.skipped] == [2]


def test_the_crc_is_what_catches_a_flip_that_decompresses(clean, tmp_path):
    """Uncompressed chunk data, one payload bit flipped: nothing but the CRC can see it (with the
    chunk's CRC zeroed, "not checked" in MCAP, the reader returns the wrong text)."""
    bag = copy(clean["none"], tmp_path)
    mcap = mcap_of(bag)
    start, _ = chunk_data_range(mcap, 1)
    at = mcap.read_bytes().index(b"message ", start) + 9  # a digit of a text
    flip(mcap, at, 0)
    assert check_bag(bag).problems[0].detail.startswith("CRC mismatch")
    with pytest.raises(BagCorruptError, match="chunk 1 at byte .*CRC mismatch"):
        texts(BagReader(bag))
    ci = McapFile(mcap).summary.chunk_indexes[1]
    data = bytearray(mcap.read_bytes())
    data[ci.chunk_start_offset + 9 + 24:ci.chunk_start_offset + 9 + 28] = b"\0\0\0\0"
    mcap.write_bytes(bytes(data))
    assert sum(t != _text(i) for i, t in enumerate(texts(BagReader(bag)))) == 1


@pytest.mark.parametrize("compression", ["zstd", "lz4"])
def test_a_chunk_that_does_not_decompress_is_named(clean, tmp_path, compression):
    bag = copy(clean[compression], tmp_path)
    mcap = mcap_of(bag)
    start, _ = chunk_data_range(mcap, 1)
    data = bytearray(mcap.read_bytes())
    data[start:start + 4] = b"\0\0\0\0"  # the frame's magic number
    mcap.write_bytes(bytes(data))
    with pytest.raises(BagCorruptError, match=f"chunk 1 at byte .*{compression} decompression failed"):
        texts(BagReader(bag))


def test_a_flip_in_the_summary_fails_its_crc_and_the_data_is_scanned_instead(clean, tmp_path):
    bag = copy(clean["zstd"], tmp_path)
    mcap = mcap_of(bag)
    m = McapFile(mcap)
    summary_start = m.data_end + 13
    data = mcap.read_bytes()
    at = data.index(b"/a", summary_start)  # the topic name in the summary's Channel record
    flip(mcap, at + 1, 0)
    with pytest.raises(BagCorruptError, match="summary section CRC mismatch"):
        BagReader(bag)
    reader = BagReader(bag, on_corrupt="skip")
    assert reader.recovered and texts(reader) == [_text(i) for i in range(N)]
    assert [p.kind for p in check_bag(bag).problems] == ["summary"]


def test_a_flip_outside_the_chunks_fails_the_data_section_crc(clean, tmp_path):
    bag = copy(clean["zstd"], tmp_path)
    mcap = mcap_of(bag)
    ci = McapFile(mcap).summary.chunk_indexes[0]
    flip(mcap, ci.chunk_start_offset + ci.chunk_length + 20, 1)  # in chunk 0's MessageIndex
    assert texts(BagReader(bag)) == [_text(i) for i in range(N)]  # the chunks pass their CRCs
    assert [p.kind for p in check_bag(bag).problems] == ["data_section"]


def test_a_clean_bag_checks_clean_and_a_cut_one_is_recovery_mode(clean, tmp_path):
    for c in clean.values():
        check = check_bag(c)
        assert check.ok and check.messages == N
    bag = copy(clean["zstd"], tmp_path)
    mcap = mcap_of(bag)
    ci = McapFile(mcap).summary.chunk_indexes[3]
    data = mcap.read_bytes()
    mcap.write_bytes(data[:ci.chunk_start_offset + 40])
    reader = BagReader(bag)
    assert reader.recovered
    assert [(p.kind, p.chunk, p.offset) for p in reader.problems] == [("cut", 3, ci.chunk_start_offset)]
    assert texts(reader) == [_text(i) for i in range(len(texts(reader)))]


# --- recover ------------------------------------------------------------------------------------

@pytest.mark.parametrize("compression", ["zstd", "none"])
def test_recover_drops_a_damaged_chunk_and_says_how_much(clean, tmp_path, compression):
    from rosbags.rosbag2 import Reader

    bag = copy(clean[compression], tmp_path)
    mcap = mcap_of(bag)
    flip_that_matters(mcap, 2, 0.5, 5)
    lost = chunk_messages(clean[compression], 2)
    res = recover(bag)
    assert res["recovered"] and res["messages"] == N - len(lost)
    assert [(d["kind"], d["chunk"], d["messages"]) for d in res["dropped"]] == [("chunk", 2, len(lost))]
    assert res["dropped_messages"] == f"{len(lost)} messages"
    assert check_bag(bag).ok
    assert texts(BagReader(bag)) == [_text(i) for i in range(N) if _text(i) not in lost]
    with Reader(bag) as reader:
        assert sum(1 for _ in reader.messages()) == N - len(lost)


@pytest.mark.parametrize("compression", ["lz4", "none"])
def test_recover_a_flip_plus_a_cut_tail_keeps_only_intact_data(clean, tmp_path, compression):
    """The reported case: a killed writer's file with a flipped bit was re-signed as it was."""
    bag = copy(clean[compression], tmp_path)
    mcap = mcap_of(bag)
    m = McapFile(mcap)
    flip_that_matters(mcap, 1, 0.5, 2)
    cut = m.summary.chunk_indexes[5].chunk_start_offset + 30
    mcap.write_bytes(mcap.read_bytes()[:cut])  # no summary, no footer: the scan path
    with pytest.raises(BagCorruptError, match="chunk 1 at byte"):
        BagReader(bag)
    res = recover(bag)
    kinds = [(d["kind"], d["chunk"]) for d in res["dropped"]]
    assert kinds == [("chunk", 1), ("cut", 5)]
    got = texts(BagReader(bag))
    lost = set(chunk_messages(clean[compression], 1))
    assert got == [_text(i) for i in range(N) if _text(i) not in lost][:len(got)]
    assert len(got) == res["messages"] and check_bag(bag).ok


def test_recover_an_empty_bag_says_there_is_no_message(tmp_path):
    bag = make_bag(tmp_path / "empty", n=0)
    with pytest.raises(NoMessagesError):
        recover(bag)


# --- files of a bag, metadata.yaml --------------------------------------------------------------

def test_two_runs_in_one_directory_are_refused(clean, tmp_path):
    d = tmp_path / "mixed"
    d.mkdir()
    shutil.copy(mcap_of(clean["zstd"]), d / "run1_0.mcap")
    shutil.copy(mcap_of(clean["lz4"]), d / "run2_0.mcap")
    with pytest.raises(BagError, match="2 .mcap files .* no metadata.yaml"):
        BagReader(d)
    shutil.copy(clean["zstd"] / "metadata.yaml", d / "metadata.yaml")  # names zstd_0.mcap
    with pytest.raises(BagError, match="lists zstd_0.mcap, which is not there"):
        BagReader(d)
    shutil.copy(mcap_of(clean["zstd"]), d / "zstd_0.mcap")
    with pytest.raises(BagError, match="run1_0.mcap, run2_0.mcap is not in metadata.yaml"):
        BagReader(d)
    one = tmp_path / "one"
    one.mkdir()
    shutil.copy(mcap_of(clean["zstd"]), one / "x.mcap")
    assert len(texts(BagReader(one))) == N  # one file without metadata.yaml: fine


@pytest.mark.parametrize("text, match", [
    (b"\x89\xff\x00garbage\x01", "not a YAML text file"),
    (b"\x01\x02\x03 binary", "not valid YAML"),
    (b"- a\n- b\n", "no 'rosbag2_bagfile_information' mapping"),
    (b"rosbag2_bagfile_information: 5\n", "no 'rosbag2_bagfile_information' mapping"),
    (b"rosbag2_bagfile_information:\n  relative_file_paths: 7\n", "relative_file_paths must be"),
    (b"rosbag2_bagfile_information:\n  topics_with_message_count: [1, 2]\n", "topics_with_message_count"),
    (b"rosbag2_bagfile_information:\n  custom_data: [x]\n", "custom_data must be"),
    (b"rosbag2_bagfile_information: {a: [\n", "not valid YAML"),
])
def test_garbage_metadata_yaml_is_a_bag_error(clean, tmp_path, text, match):
    bag = copy(clean["zstd"], tmp_path)
    (bag / "metadata.yaml").write_bytes(text)
    with pytest.raises(BagError, match=match):
        read_metadata(bag)
    with pytest.raises(BagError):
        BagReader(bag)


# --- every bag-reading command ------------------------------------------------------------------

#: the commands that read a bag given on the command line (grep cli.py: analyze, compare,
#: identify, replay, bag recover); BAG and OUT are filled in
COMMANDS = {
    "analyze": ["analyze", "BAG", "--out", "OUT"],
    "compare": ["compare", "BAG", "--out", "OUT"],
    "identify": ["identify", "BAG", "--out", "OUT"],
    "replay": ["replay", "BAG", "--wait-subscribers", "0"],
    "bag recover": ["bag", "recover", "BAG"],
}


def _cut(n):
    def make(bag: Path) -> None:
        mcap = mcap_of(bag)
        mcap.write_bytes(mcap.read_bytes()[:n])
    return make


def _cut_mid_chunk(bag: Path) -> None:
    mcap = mcap_of(bag)
    ci = McapFile(mcap).summary.chunk_indexes[4]
    mcap.write_bytes(mcap.read_bytes()[:ci.chunk_start_offset + ci.chunk_length // 2])


def _flip_chunk(bag: Path) -> None:
    flip_that_matters(mcap_of(bag), 1, 0.5, 4)


def _bad_frame(bag: Path) -> None:
    mcap = mcap_of(bag)
    start, _ = chunk_data_range(mcap, 1)
    data = bytearray(mcap.read_bytes())
    data[start:start + 4] = b"\xde\xad\xbe\xef"
    mcap.write_bytes(bytes(data))


def _meta(text: bytes):
    def make(bag: Path) -> None:
        (bag / "metadata.yaml").write_bytes(text)
    return make


def _two_runs(bag: Path) -> None:
    (bag / "metadata.yaml").unlink()
    shutil.copy(mcap_of(bag), bag / "other_run_0.mcap")


def _meta_names_other(bag: Path) -> None:
    mcap_of(bag).rename(bag / "other_run_0.mcap")


def _empty(bag: Path) -> None:
    shutil.rmtree(bag)
    make_bag(bag, n=0)


#: case -> (compression of the bag, what is done to it, what stderr must say (a regex), exit code of
#: ``bag recover`` where it differs from 2: it rebuilds what has intact chunks left)
CASES = {
    "cut_0": ("zstd", _cut(0), r"empty \(0 bytes\)", 2),
    "cut_1": ("zstd", _cut(1), "cut to 1 bytes", 2),
    "cut_8": ("zstd", _cut(8), "ends at byte 8", 2),
    "cut_100": ("zstd", _cut(100), "ends at byte 100", 2),
    "cut_4096": ("zstd", _cut(4096), "ends at byte 4096", 0),
    "cut_mid_chunk": ("zstd", _cut_mid_chunk, "bytes into this", 0),
    "crc": ("none", _flip_chunk, r"chunk 1 at byte \d+: CRC mismatch", 0),
    "zstd_flip": ("zstd", _flip_chunk, "chunk 1 at byte", 0),
    "zstd_error": ("zstd", _bad_frame, "zstd decompression failed", 0),
    "lz4_error": ("lz4", _bad_frame, "lz4 decompression failed", 0),
    "meta_binary": ("zstd", _meta(bytes(range(256)) * 4), "metadata.yaml: not", 2),
    "meta_types": ("zstd", _meta(b"rosbag2_bagfile_information:\n  relative_file_paths: {a: 1}\n"),
                   "relative_file_paths must be", 2),
    "meta_list": ("zstd", _meta(b"[1, 2, 3]\n"), "rosbag2_bagfile_information", 2),
    "two_runs": ("zstd", _two_runs, r"2 \.mcap files", 2),
    "meta_names_other_files": ("zstd", _meta_names_other, "which is not there", 2),
    "empty_bag": ("zstd", _empty, "no message", 2),
    "out_is_a_file": ("zstd", None, "exists and is not a directory", 2),
}


@pytest.mark.parametrize("command", list(COMMANDS))
@pytest.mark.parametrize("case", list(CASES))
def test_every_bag_command_refuses_with_exit_2_and_one_line(clean, tmp_path, capsys, command, case):
    from path_tracking_mpc.cli import main

    compression, damage, says, recover_code = CASES[case]
    argv = COMMANDS[command]
    if case == "out_is_a_file" and "OUT" not in argv:
        pytest.skip(f"{command} has no --out")
    bag = copy(clean[compression], tmp_path)
    out = tmp_path / "out"
    if damage is None:
        out.write_text("a file, not a directory")
    else:
        damage(bag)
    argv = [str(bag) if a == "BAG" else str(out) if a == "OUT" else a for a in argv]
    code = main(argv)
    cap = capsys.readouterr()
    assert "Traceback" not in cap.err + cap.out
    want = recover_code if command == "bag recover" else 2
    assert code == want, cap.err + cap.out
    assert re.search(says, cap.err), cap.err
    if code == 2:
        assert len(cap.err.strip().splitlines()) == 1, cap.err  # one line
        assert str(bag) in cap.err or str(out) in cap.err
    else:  # bag recover rebuilt what was intact and said what it dropped
        assert "dropped:" in cap.err and "recovered" in cap.out
        assert check_bag(bag).ok


@pytest.mark.parametrize("command", list(COMMANDS))
def test_the_reported_flip_through_the_real_entry_point(clean, tmp_path, command):
    """A chunk's flipped bit, ``python -m path_tracking_mpc.cli``: named, exit 2 (recover: 0,
    dropped), no traceback."""
    bag = copy(clean["zstd"], tmp_path)
    _flip_chunk(bag)
    name = mcap_of(bag).name
    offset = McapFile(mcap_of(bag)).summary.chunk_indexes[1].chunk_start_offset
    argv = [str(bag) if a == "BAG" else str(tmp_path / "out") if a == "OUT" else a for a in COMMANDS[command]]
    r = subprocess.run([sys.executable, "-m", "path_tracking_mpc.cli", *argv], capture_output=True,
                       text=True, timeout=120)
    assert "Traceback" not in r.stderr
    assert f"chunk 1 at byte {offset}" in r.stderr and name in r.stderr, r.stderr
    assert r.returncode == (0 if command == "bag recover" else 2), r.stderr


@pytest.mark.parametrize("compression", ["zstd", "none"])
def test_force_reads_around_the_damage_and_says_what_it_dropped(clean, tmp_path, capsys, compression):
    from path_tracking_mpc.bag.verify import checked_bags

    bag = copy(clean[compression], tmp_path)
    _flip_chunk(bag)
    lost = chunk_messages(clean[compression], 1)
    with pytest.raises(BagError, match="--force reads around the damage"):
        checked_bags([bag])
    with checked_bags([bag], force=True, prog="ptmpc analyze"):
        got = texts(BagReader(bag))
    err = capsys.readouterr().err
    assert got == [_text(i) for i in range(N) if _text(i) not in lost]
    assert "chunk 1 at byte" in err and f"{len(lost)} messages" in err and "log time" in err
    assert f"{len(lost)} messages dropped, {N - len(lost)} read" in err
    # analyze --force gets past the check (this synthetic bag then lacks a run's parameters)
    from path_tracking_mpc.cli import main

    code = main(["analyze", str(bag), "--out", str(tmp_path / "o"), "--force"])
    err = capsys.readouterr().err
    assert "warning: --force" in err and "skipped" in err
    assert code == 2 and "no parameters" in err


def test_chunk_offsets_are_where_the_file_has_them(clean):
    """(the helper the tests flip with) the chunk record's opcode is at the offset named."""
    mcap = mcap_of(clean["zstd"])
    data = mcap.read_bytes()
    for ci in McapFile(mcap).summary.chunk_indexes:
        assert data[ci.chunk_start_offset] == 0x06
        assert struct.unpack_from("<Q", data, ci.chunk_start_offset + 1)[0] == ci.chunk_length - 9


def test_replay_refuses_an_empty_bag_before_dds(tmp_path):
    from path_tracking_mpc.nodes.replay import replay

    bag = make_bag(tmp_path / "empty", n=0)
    with pytest.raises(NoMessagesError, match="the bag is empty"):
        replay(str(bag))
