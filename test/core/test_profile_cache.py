"""The solved-profile cache: same bits as solving, a changed input solves again, ``off`` disables."""

from __future__ import annotations

import numpy as np

from path_tracking_mpc.config import load_scenario_params
from path_tracking_mpc.scenario import Scenario


def _profile(monkeypatch, cache, **overrides):
    monkeypatch.setenv("PTMPC_CACHE_DIR", str(cache))
    params = load_scenario_params("normal").with_overrides(overrides) if overrides else load_scenario_params(
        "normal")
    return Scenario.from_params(params).profile


def _same(a, b) -> bool:
    return all(np.array_equal(getattr(a, k), getattr(b, k)) for k in ("s", "speed", "acceleration"))


def test_cached_profile_is_the_solved_profile_and_inputs_key_it(monkeypatch, tmp_path):
    solved = _profile(monkeypatch, "off")
    first = _profile(monkeypatch, tmp_path)
    files = list(tmp_path.glob("*.npz"))
    assert len(files) == 1 and _same(first, solved)
    again = _profile(monkeypatch, tmp_path)
    assert _same(again, solved) and list(tmp_path.glob("*.npz")) == files
    # a different car or limit is a different profile, never the cached one
    slower = _profile(monkeypatch, tmp_path, **{"scenario.combined_acceleration_limit": 4.0})
    heavier = _profile(monkeypatch, tmp_path, **{"vehicle.mass": 2400.0})
    assert len(list(tmp_path.glob("*.npz"))) == 3
    assert not _same(slower, solved) and not _same(heavier, solved)
    assert _same(heavier, _profile(monkeypatch, "off", **{"vehicle.mass": 2400.0}))


def test_a_damaged_cache_file_is_solved_again(monkeypatch, tmp_path):
    solved = _profile(monkeypatch, "off")
    _profile(monkeypatch, tmp_path)
    (f,) = tmp_path.glob("*.npz")
    f.write_bytes(b"not an npz")
    assert _same(_profile(monkeypatch, tmp_path), solved)


def test_off_writes_nothing(monkeypatch, tmp_path):
    monkeypatch.setenv("HOME", str(tmp_path))
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    _profile(monkeypatch, "off")
    assert not any(tmp_path.rglob("*.npz"))
