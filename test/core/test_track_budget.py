"""A path's size is bounded before it is built (track.MAX_PATH_SAMPLES, track_files.MAX_TRACK_ROWS,
MAX_TABLE_CURVATURE), and Track._close_pairs / doubling_back run in memory linear in the samples,
with the same answers as before (issue 22, item 7: --laps 100 was a MemoryError in _close_pairs)."""

from __future__ import annotations

import math
import time
import tracemalloc
from pathlib import Path

import numpy as np
import pytest

from path_tracking_mpc import track as track_mod
from path_tracking_mpc.config import ConfigError
from path_tracking_mpc.track import MAX_PATH_SAMPLES, Track, _close_pairs
from path_tracking_mpc.track_files import MAX_TABLE_CURVATURE, MAX_TRACK_ROWS

ROOT = Path(__file__).resolve().parents[2]
TRACKS = ROOT / "config" / "tracks"
HEADER = "segment,length_m,start_s_m,kappa_start_per_m,kappa_end_per_m\n"


def _circle(tmp_path: Path, laps: float, radius: float = 50.0) -> Track:
    f = tmp_path / f"circle_{laps}.csv"
    f.write_text(HEADER + f"0,{laps * 2 * math.pi * radius},0,{1 / radius},{1 / radius}\n")
    return Track.from_file(f)


def _brute_force_pairs(x, y, r, rows=512):
    """Every pair (i < j) closer than r, row block by row block of the distance matrix."""
    out = []
    for a in range(0, len(x), rows):
        d = np.hypot(x[a:a + rows, None] - x[None], y[a:a + rows, None] - y[None])
        i, j = np.nonzero(d < r)
        i = i + a
        keep = i < j
        out += list(zip(i[keep].tolist(), j[keep].tolist()))
    return sorted(out)


SHIPPED = [("circle_kappa_0p02.csv", 1), ("straight.csv", 1), ("synthetic_circuit.csv", 1),
           ("synthetic_circuit.csv", 3), ("thunderhill_race_clothoids.csv", 1)]


@pytest.mark.parametrize("name,laps", SHIPPED)
def test_close_pairs_on_the_shipped_tracks_are_every_close_pair_whatever_the_block(name, laps, monkeypatch):
    t = Track.from_file(TRACKS / name)
    if laps > 1:
        t = t.circuit(laps, name)
    d = t.to_samples()
    x, y = d["x"], d["y"]
    whole = _close_pairs(x, y, 2.0)
    assert sorted(zip(*(a.tolist() for a in whole))) == _brute_force_pairs(x, y, 2.0)
    # one point per block (on the short ones) up to a few hundred
    for block in ((1,) if len(x) < 5000 else ()) + (1000, 20000):
        monkeypatch.setattr(track_mod, "PAIR_BLOCK", block)
        got = _close_pairs(x, y, 2.0)
        assert all(np.array_equal(g, w) and g.dtype == w.dtype for g, w in zip(got, whole)), block
    assert t.doubling_back() is None


def test_doubling_back_finds_the_same_first_pair_in_blocks(tmp_path, monkeypatch):
    k, deg = 1 / 20.0, math.pi / 180.0
    rows = [(200.0, 0.0, 0.0), (60 * deg * 20, -k, -k), (300 * deg * 20, k, k), (60 * deg * 20, -k, -k),
            (200.0, 0.0, 0.0)]
    f = tmp_path / "balloon.csv"
    s = 0.0
    text = HEADER
    for i, (length, k0, k1) in enumerate(rows):
        text += f"{i},{length},{s},{k0},{k1}\n"
        s += length
    f.write_text(text)
    t = Track.from_file(f)
    whole = t.doubling_back()
    assert whole is not None and whole[:2] == (17, 1077)
    for block in (1, 50, 3000):
        monkeypatch.setattr(track_mod, "PAIR_BLOCK", block)
        assert t.doubling_back() == whole


def _peak_bytes(fn) -> int:
    tracemalloc.start()
    try:
        fn()
        return tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()


def test_doubling_back_memory_is_linear_in_the_laps(tmp_path, monkeypatch):
    """A circle driven 8 and 32 times over (the Fig. 4 circle's repeated laps, 2 500 and 10 000
    samples): 4 times the samples take about 4 times the memory, not 16 (every point has N laps'
    worth of neighbours: held at once, the candidates grow as N**2)."""
    monkeypatch.setattr(track_mod, "PAIR_BLOCK", 1 << 14)
    small, big = _circle(tmp_path, 8), _circle(tmp_path, 32)
    assert big.num_samples > 3.9 * small.num_samples
    p_small = _peak_bytes(small.doubling_back)
    p_big = _peak_bytes(big.doubling_back)
    assert p_big < 6 * p_small, (p_small, p_big)
    assert p_big < 8 * 1024 ** 2, p_big


def test_laps_beyond_the_budget_are_refused_before_they_are_laid_out():
    one = Track.from_file(TRACKS / "thunderhill_race_clothoids.csv")
    t0 = time.perf_counter()
    with pytest.raises(ConfigError, match=r"th.csv: laps 100 \(--laps, scenario.laps\) of 9129 samples each "
                                          r"would have 912801 samples, more than the 30000"):
        one.circuit(100, "th.csv")
    assert time.perf_counter() - t0 < 0.1
    n = (MAX_PATH_SAMPLES - 1) // (one.num_samples - 1)
    assert one.circuit(n, "th.csv").num_samples <= MAX_PATH_SAMPLES
    with pytest.raises(ConfigError, match=f"laps {n + 1} "):
        one.circuit(n + 1, "th.csv")


def test_a_table_or_window_of_too_many_samples_is_refused_before_it_is_integrated(tmp_path):
    f = tmp_path / "long.csv"
    f.write_text(HEADER + "0,1e9,0,0,0\n")
    t0 = time.perf_counter()
    with pytest.raises(ConfigError, match=r"long.csv: the window \[0, 1e\+09\] m at 0.5 m spacing would have "
                                          r"2000000001 samples, more than the 30000"):
        Track.from_file(f)
    assert time.perf_counter() - t0 < 1.0
    assert Track.from_file(f, window=(0.0, 1000.0)).num_samples == 2001
    # a point track resampled finer than the budget: refused before the spline is evaluated
    th = np.linspace(0.0, 2 * math.pi, 400, endpoint=False)
    pts = np.c_[1000.0 * np.cos(th), 1000.0 * np.sin(th)]
    with pytest.raises(ConfigError, match="ring: the window .* at 0.01 m spacing would have"):
        Track.from_point_array(pts, "ring", sample_spacing=0.01, closed=True)


def test_table_curvature_and_row_counts_are_bounded_as_the_file_is_read(tmp_path):
    f = tmp_path / "tight.csv"
    f.write_text(HEADER + "0,100,0,0,0\n1,100,100,0,1e6\n")
    t0 = time.perf_counter()
    with pytest.raises(ConfigError, match=f"tight.csv line 3: kappa_end_per_m 1000000.0 is beyond "
                                          f"\\+-{MAX_TABLE_CURVATURE} 1/m"):
        Track.from_file(f)
    assert time.perf_counter() - t0 < 1.0  # it integrated for minutes
    many = tmp_path / "many.csv"
    many.write_text(HEADER + "".join(f"{i},1,{i},0,0\n" for i in range(MAX_TRACK_ROWS + 1)))
    with pytest.raises(ConfigError, match=f"many.csv: {MAX_TRACK_ROWS + 1} rows, more than"):
        Track.from_file(many)
    lines = tmp_path / "lines.csv"  # blank lines count too, before the rows are split
    lines.write_text("x_m,y_m\n" + "\n" * (2 * MAX_TRACK_ROWS + 1))
    with pytest.raises(ConfigError, match="lines, more than the"):
        Track.from_file(lines)
    gpx = tmp_path / "huge.gpx"
    gpx.write_text("<gpx>" + "<trkpt lat='1' lon='1'/>" * (8 * MAX_TRACK_ROWS + 1) + "</gpx>")
    with pytest.raises(ConfigError, match="huge.gpx: .* XML tags, more than"):
        Track.from_file(gpx)
