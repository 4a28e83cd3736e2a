"""``ptmpc faults``: a subset of the fault matrix against the real stack (short laps).

Each row must pass as the issue defines it: every surviving node ran to the end and exited
cleanly with no orphan process, the fault is logged, the car is made safe where that applies,
nothing the plant published is missing from the bag, and a junk-flooded node still commands
exactly as in the clean run (lockstep is deterministic: bit-equal values).
"""

from __future__ import annotations

import json

import pytest

pytestmark = [pytest.mark.ros, pytest.mark.slow]

CASES = ["bad_messages:mpc_controller", "bad_messages:plant_simulator", "nan_measurement_lockstep",
         "controller_killed_realtime", "controller_stalled_realtime", "qp_forced_to_fail",
         "recorder_sigkill_recover", "recorder_disk_full", "launcher_sigint", "launcher_sigkill",
         "two_launches_one_domain", "replay_into_run"]


@pytest.fixture(scope="module")
def rows(tmp_path_factory):
    from path_tracking_mpc.studies.faults import run_faults

    out = tmp_path_factory.mktemp("faults")
    rows = run_faults(out, CASES, duration=16.0)
    return out, {r.case: r for r in rows}


def test_every_case_passes(rows):
    out, by_case = rows
    assert list(by_case) == CASES
    for case, r in by_case.items():
        assert r.survived and r.logged, (case, r.detail)
        assert r.safe_stop is not False and r.lap_completed is not False, (case, r.detail)
        assert r.messages_lost == 0, (case, r.detail)
    table = json.loads((out / "faults.json").read_text())
    assert [row["case"] for row in table] == CASES
    assert {"case", "node", "survived", "logged", "safe_stop", "messages_lost", "lap_completed",
            "detail"} <= set(table[0])
    assert "| case | node |" in (out / "faults.md").read_text()


def test_rows_say_what_was_checked(rows):
    _, by_case = rows
    junk = by_case["bad_messages:mpc_controller"]
    assert junk.lap_completed is True and "identical to the clean run" in junk.detail
    assert "NO" not in junk.detail.split("identical to the clean run")[1]
    assert by_case["nan_measurement_lockstep"].safe_stop is True
    stop = by_case["controller_killed_realtime"]
    assert stop.safe_stop is True and "'ok': True" in stop.detail
    stall = by_case["controller_stalled_realtime"]   # SIGSTOP 2 s: braked, then rejoined or named
    assert stall.safe_stop is True and ("; recovered:" in stall.detail or "; failed, named:" in stall.detail)
    assert by_case["qp_forced_to_fail"].safe_stop is True
    rec = by_case["recorder_sigkill_recover"]
    assert "'recovered': True" in rec.detail and "rosbags open it" in rec.detail
    # counted against what the plant published: only the last time bound may be missing
    assert "were due, 0 of them missing" in rec.detail and rec.messages_lost == 0
    full = by_case["recorder_disk_full"]
    assert "failed: recorder: No space left on device" in full.detail and "completed=False" in full.detail
    assert "nothing stray" in full.detail and "recovered: True" in full.detail
    assert "exit 130" in by_case["launcher_sigint"].detail
    replayed = by_case["replay_into_run"].detail
    assert "launcher exit 1, 'failed: " in replayed and "completed=False" in replayed
    killed = by_case["launcher_sigkill"]
    assert "0 left after" in killed.detail and "completed claimed: False" in killed.detail
    assert "`ptmpc bag recover`: exit 0" in killed.detail
    two = by_case["two_launches_one_domain"]   # the second refused by name, the first untouched
    assert "exit 2, names the first's pid: True" in two.detail and two.lap_completed is True


def test_unknown_case_is_refused_by_name(tmp_path):
    from path_tracking_mpc.cli import main

    assert main(["faults", "--out", str(tmp_path), "--cases", "no_such_case"]) == 2
