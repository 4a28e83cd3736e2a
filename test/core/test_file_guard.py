"""path_tracking_mpc.file_guard: input files only regular and bounded, YAML without aliases,
--out new or empty and never over an input (issue 22, items 7 and 8). The commands' side is
test/studies/test_bounded_input.py."""

from __future__ import annotations

import os
import threading
import time

import pytest

from path_tracking_mpc.config import ConfigError, read_param_file
from path_tracking_mpc.file_guard import (
    MAX_YAML_DEPTH,
    check_out_dir,
    check_regular_file,
    load_yaml,
    read_bytes,
    read_text,
)


def _bomb(levels: int = 24) -> str:
    lines = ["/**:", "  ros__parameters:", "    a0: &a0 {x: 1, y: 2}"]
    for i in range(1, levels + 1):
        lines.append(f"    a{i}: &a{i} {{" + ", ".join(f"k{j}: *a{i - 1}" for j in range(9)) + "}")
    return "\n".join(lines) + "\n"


# --- YAML --------------------------------------------------------------------------------------------

def test_an_alias_bomb_is_refused_at_its_first_alias_in_milliseconds():
    t0 = time.perf_counter()
    with pytest.raises(ConfigError,
                       match=r"bomb.yaml line 4 \(alias \*a0\): YAML aliases \(\*name\) are refused"):
        load_yaml(_bomb(), "bomb.yaml")
    assert time.perf_counter() - t0 < 0.5


@pytest.mark.parametrize("text", [
    "base: &b {x: 1}\nother:\n  <<: *b\n",          # a merge key
    "a: &a [1, 2]\nb: *a\n",                         # a plain alias of a sequence
    "a: &a 1.5\nb: *a\n",                            # of a scalar
    "&r [*r]\n",                                     # a recursive one
])
def test_every_alias_is_refused(text):
    with pytest.raises(ConfigError, match="YAML aliases"):
        load_yaml(text, "f.yaml")


def test_plain_yaml_is_what_safe_load_gives():
    import yaml

    text = "/**:\n  ros__parameters:\n    v: {mass: 1.5e3, names: [a, b], on: true, n: 3, s: '1'}\n"
    assert load_yaml(text, "f") == yaml.safe_load(text)
    assert load_yaml("a: &unused 1\n", "f") == {"a": 1}  # an anchor no alias uses expands nothing
    assert load_yaml("", "f") is None


def test_deep_nesting_bad_yaml_and_huge_integers_are_one_config_error():
    deep = "a:\n" + "".join("  " * i + f"k{i}:\n" for i in range(1, MAX_YAML_DEPTH + 3)) + \
        "  " * (MAX_YAML_DEPTH + 3) + "v: 1\n"
    with pytest.raises(ConfigError, match=f"nested more than {MAX_YAML_DEPTH} deep"):
        load_yaml(deep, "deep.yaml")
    with pytest.raises(ConfigError, match=r"bad.yaml line 2: invalid YAML"):
        load_yaml("a: [1, 2\n", "bad.yaml")
    with pytest.raises(ConfigError, match="invalid YAML"):
        load_yaml("a: 1\n---\nb: 2\n", "two.yaml")
    with pytest.raises(ConfigError, match="int.yaml: invalid YAML"):
        load_yaml("a: " + "9" * 5000 + "\n", "int.yaml")  # more digits than int() converts


def test_a_parameter_file_with_an_alias_is_refused_naming_it(tmp_path):
    f = tmp_path / "car.yaml"
    f.write_text("/**:\n  ros__parameters:\n    vehicle: &v {mass: 1500.0}\n    plant: {mass: *v}\n")
    with pytest.raises(ConfigError, match=r"car.yaml line 4 \(alias \*v\)"):
        read_param_file(f)


# --- files -------------------------------------------------------------------------------------------

def _within(seconds: float, fn):
    """fn() in a thread: its result or exception, or a failure if it blocks (the thread stays
    blocked on its FIFO until the test's writer end opens and closes it)."""
    box = {}

    def run():
        try:
            box["value"] = fn()
        except BaseException as exc:  # noqa: BLE001 - handed to the test
            box["error"] = exc

    t = threading.Thread(target=run, daemon=True)
    t.start()
    t.join(seconds)
    return t, box


def test_a_fifo_a_device_and_a_directory_are_refused_without_opening_them(tmp_path):
    pipe = tmp_path / "pipe.yaml"
    os.mkfifo(pipe)
    t, box = _within(5.0, lambda: read_bytes(pipe, "parameter file", 1000))
    if t.is_alive():  # unblock the reader before failing
        with open(pipe, "wb"):
            pass
        t.join(5.0)
        pytest.fail("read_bytes blocked on a FIFO")
    assert isinstance(box.get("error"), ConfigError), box
    assert "pipe.yaml: a FIFO (named pipe), not a regular file" in str(box["error"])
    with pytest.raises(ConfigError, match="/dev/zero: a character device, not a regular file"):
        read_bytes("/dev/zero", "track file", 1000)
    with pytest.raises(ConfigError, match="a directory, not a regular file"):
        check_regular_file(tmp_path, "track file", 1000)
    with pytest.raises(ConfigError, match="cannot read track file .*missing.csv: No such file"):
        check_regular_file(tmp_path / "missing.csv", "track file", 1000)


def test_a_file_over_the_limit_is_refused_before_it_is_read(tmp_path):
    f = tmp_path / "big.csv"
    f.write_bytes(b"x" * 1001)
    with pytest.raises(ConfigError, match="track file .*big.csv: 1001 bytes, more than the 1000 a track"):
        read_bytes(f, "track file", 1000)
    assert read_bytes(f, "track file", 1001) == b"x" * 1001
    f.write_bytes(b"a\r\nb\xff")
    with pytest.raises(ConfigError, match=r"big.csv: not a text file \(invalid start byte at byte 4\)"):
        read_text(f, "track file", 1000)


# --- --out ----------------------------------------------------------------------------------------------

def test_out_must_be_new_or_empty_unless_overwrite(tmp_path):
    assert check_out_dir(tmp_path / "new") == tmp_path / "new"
    (tmp_path / "empty").mkdir()
    check_out_dir(tmp_path / "empty")
    full = tmp_path / "full"
    full.mkdir()
    for name in ("a", "b", "c", "d"):
        (full / name).write_text(name)
    with pytest.raises(ConfigError, match=r"full: not empty \(holds a, b, c and 1 more\); .*overwrite"):
        check_out_dir(full)
    check_out_dir(full, overwrite=True)
    # a sweep resumes into its own directory (one holding its sweep.csv), without --overwrite
    (full / "sweep.csv").write_text("")
    check_out_dir(full, resume="sweep.csv")
    with pytest.raises(ConfigError, match="not empty"):
        check_out_dir(full, resume="other.csv")
    with pytest.raises(ConfigError, match="--out .*/a: exists and is not a directory"):
        check_out_dir(full / "a", overwrite=True)


def test_out_may_never_be_or_hold_an_input(tmp_path):
    out = tmp_path / "run"
    out.mkdir()
    params = out / "params.yaml"
    params.write_text("x")
    for overwrite in (False, True):
        with pytest.raises(ConfigError, match=r"run: holds the input .*params.yaml; .*overwrite incl"):
            check_out_dir(out, [params], overwrite=overwrite)
        with pytest.raises(ConfigError, match=r"--out .*run: is the input"):
            check_out_dir(out, [out], overwrite=overwrite)
    # deeper, relative, through a symlinked --out, and an input beside it
    (out / "bag").mkdir()
    with pytest.raises(ConfigError, match="holds the input"):
        check_out_dir(out, [out / "bag" / "metadata.yaml"], overwrite=True)
    cwd = os.getcwd()
    os.chdir(tmp_path)
    try:
        with pytest.raises(ConfigError, match="holds the input"):
            check_out_dir("run", ["run/params.yaml"], overwrite=True)
    finally:
        os.chdir(cwd)
    (tmp_path / "alias").symlink_to(out)
    with pytest.raises(ConfigError, match="holds the input"):
        check_out_dir(tmp_path / "alias", [params], overwrite=True)
    check_out_dir(tmp_path / "elsewhere", [params])
    # an input symlinked into --out: writing there would go through the link
    real = tmp_path / "mine.yaml"
    real.write_text("y")
    (out / "link.yaml").symlink_to(real)
    with pytest.raises(ConfigError, match="holds the input .*link.yaml"):
        check_out_dir(out, [out / "link.yaml"], overwrite=True)
    # and one whose link is outside but points in
    (tmp_path / "outside.yaml").symlink_to(params)
    with pytest.raises(ConfigError, match="holds the input .*outside.yaml"):
        check_out_dir(out, [tmp_path / "outside.yaml"], overwrite=True)
