"""Parameter files: one schema, clear errors naming the key and file."""

import pytest

from path_tracking_mpc.config import (
    SCHEMA, ConfigError, default_param_files, load_params, load_scenario_params, read_param_file,
    to_param_file_text,
)


def test_shipped_files_cover_the_schema():
    for sc in ("normal", "aggressive", "circle"):
        p = load_scenario_params(sc)
        assert set(SCHEMA) <= set(p)
        assert p["scenario.name"] == sc


def test_unknown_parameter_named(tmp_path):
    f = tmp_path / "x.yaml"
    f.write_text("/**:\n  ros__parameters:\n    mpc:\n      wieght_heading: 3.0\n")
    with pytest.raises(ConfigError, match=r"unknown parameter 'mpc.wieght_heading'.*x.yaml"):
        load_params(default_param_files("normal") + [f])


def test_wrong_type_and_range_named(tmp_path):
    f = tmp_path / "x.yaml"
    f.write_text("/**:\n  ros__parameters:\n    vehicle:\n      mass: heavy\n")
    with pytest.raises(ConfigError, match=r"'vehicle.mass'.*expected a number"):
        load_params(default_param_files("normal") + [f])
    f.write_text("/**:\n  ros__parameters:\n    vehicle:\n      friction_coefficient: -1.0\n")
    with pytest.raises(ConfigError, match=r"'vehicle.friction_coefficient'.*below the minimum"):
        load_params(default_param_files("normal") + [f])
    with pytest.raises(ConfigError, match="mpc.mode"):
        load_scenario_params("normal", {"mpc.mode": "y4"})
    with pytest.raises(ConfigError, match="control_horizon"):
        load_scenario_params("normal", {"mpc.control_horizon": 60})


def test_missing_parameter_named(tmp_path):
    files = default_param_files("normal")
    with pytest.raises(ConfigError, match="missing parameter.*scenario.name"):
        load_params(files[:2])


def test_bad_yaml_names_line(tmp_path):
    f = tmp_path / "bad.yaml"
    f.write_text("/**:\n  ros__parameters:\n    mpc: [1, 2\n")
    with pytest.raises(ConfigError, match=r"bad.yaml line \d+"):
        read_param_file(f)
    f.write_text("mpc:\n  mode: beta\n")
    with pytest.raises(ConfigError, match="ros__parameters"):
        read_param_file(f)


def test_round_trip_param_file(tmp_path):
    p = load_scenario_params("aggressive")
    f = tmp_path / "run.yaml"
    f.write_text(to_param_file_text(p))
    q = load_params([f])
    assert {k: v for k, v in q.items() if not k.startswith("_")} == \
        {k: v for k, v in p.items() if not k.startswith("_")}


def test_unknown_scenario():
    with pytest.raises(ConfigError, match="unknown scenario 'sunday'"):
        default_param_files("sunday")


def test_moved_parameters_named_or_migrated(tmp_path):
    """plant.cg_height & co. moved to vehicle.*: a file naming the old key is refused with the new
    name; the stored parameters of an older bag are migrated (load_params(migrate=True))."""
    from path_tracking_mpc.config import MOVED, load_scenario_params, to_param_file_text

    p = dict(load_scenario_params("normal"))
    old = {({v: k for k, v in MOVED.items()}.get(k, k)): v for k, v in p.items()}
    f = tmp_path / "old.yaml"
    f.write_text(to_param_file_text(old))
    with pytest.raises(ConfigError, match="it is now 'vehicle"):
        load_params([f])
    q = load_params([f], migrate=True)
    assert q.vehicle.cg_height == p["vehicle.cg_height"] and q.vehicle.brake_front_share == 0.75


def test_huge_or_binary_parameter_and_track_files_are_refused_before_parsing(tmp_path):
    """Malformed or huge input gets a clear error naming the file (the loaders never try to
    parse 100 MB, and binary bytes are not a UnicodeDecodeError traceback)."""
    import pytest

    from path_tracking_mpc import config, track_files
    from path_tracking_mpc.config import ConfigError, load_params

    big = tmp_path / "big.yaml"
    with open(big, "wb") as f:
        f.truncate(config.MAX_PARAM_FILE_BYTES + 1)
    with pytest.raises(ConfigError, match="big.yaml.*bytes, more than"):
        load_params([big])
    binary = tmp_path / "bin.yaml"
    binary.write_bytes(b"\xff\xfe\x00garbage")
    with pytest.raises(ConfigError, match="bin.yaml: not a text file"):
        load_params([binary])
    huge_track = tmp_path / "huge.csv"
    with open(huge_track, "wb") as f:
        f.truncate(track_files.MAX_TRACK_FILE_BYTES + 1)
    with pytest.raises(ConfigError, match="huge.csv.*bytes, more than"):
        track_files.load_track_file(huge_track)
    bin_track = tmp_path / "bin.csv"
    bin_track.write_bytes(b"start_s_m\xff\xfe")
    with pytest.raises(ConfigError, match="bin.csv: not a text file"):
        track_files.load_track_file(bin_track)


def test_run_identity_names_the_differing_shared_key_and_compares_the_track_by_content(tmp_path):
    """config.run_identity / identity_difference: node-local values are left out, the track file
    is compared by content (another path to the same bytes agrees), the scenario name first."""
    import shutil

    from path_tracking_mpc.config import identity_difference, load_scenario_params, run_identity, \
        resolve_track_file

    base = load_scenario_params("normal")
    ident = run_identity(base)
    assert identity_difference("plant_simulator", ident, "path_publisher", ident) is None
    copy = tmp_path / "same.csv"
    shutil.copy(resolve_track_file(base), copy)
    same_track = run_identity(base.with_overrides({"scenario.track_file": str(copy),
                                                   "mpc.weight_lateral": base["mpc.weight_lateral"] + 1}))
    assert identity_difference("a", same_track, "b", ident) is None
    other = run_identity(base.with_overrides({"scenario.name": "aggressive", "vehicle.mass": 1.0}))
    assert other["digest"] != ident["digest"]
    assert identity_difference("plant_simulator", other, "path_publisher", ident) == \
        "parameter 'scenario.name' differs: plant_simulator 'aggressive', path_publisher 'normal'"
    copy.write_text(copy.read_text() + "\n")
    assert "'scenario.track_file sha256' differs" in identity_difference(
        "a", run_identity(base.with_overrides({"scenario.track_file": str(copy)})), "b", ident)
    # keys one node does not hold are not compared (the controller holds no scenario.*)
    car_only = {k: v for k, v in ident.items() if k.startswith("vehicle.")}
    assert identity_difference("mpc_controller", car_only, "path_publisher", other) is not None
    assert identity_difference("mpc_controller", car_only, "path_publisher", ident) is None
