"""Real-time scheduling of the loop chain (processes.set_fifo) and the host stall probe."""

import os
import subprocess
import sys
import time

import pytest

from path_tracking_mpc.stack.launcher import LOOP_CHAIN
from path_tracking_mpc.stack.processes import set_fifo

LINUX = sys.platform.startswith("linux")


def _may_use_fifo() -> bool:
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(1))
    except (OSError, AttributeError):
        return False
    os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    return True


@pytest.mark.skipif(not LINUX, reason="SCHED_FIFO and /proc/PID/task are Linux")
def test_set_fifo_covers_every_thread_or_says_why_not():
    child = subprocess.Popen([sys.executable, "-c",
                              "import threading, time\n"
                              "for _ in range(3):\n"
                              "    threading.Thread(target=time.sleep, args=(30,), daemon=True).start()\n"
                              "print('up', flush=True); time.sleep(30)"], stdout=subprocess.PIPE, text=True)
    try:
        assert child.stdout.readline().strip() == "up"
        tids = [int(t) for t in os.listdir(f"/proc/{child.pid}/task")]
        assert len(tids) == 4
        applied = set_fifo(child.pid, 7)
        if _may_use_fifo():
            assert applied == "SCHED_FIFO 7"
            for tid in tids:
                assert os.sched_getscheduler(tid) == os.SCHED_FIFO
                assert os.sched_getparam(tid).sched_priority == 7
        else:
            assert applied.startswith("SCHED_OTHER (SCHED_FIFO 7 refused:")
            assert all(os.sched_getscheduler(tid) == os.SCHED_OTHER for tid in tids)
    finally:
        child.kill()
        child.wait()


def test_set_fifo_of_a_gone_process_says_why():
    p = subprocess.Popen([sys.executable, "-c", "pass"])
    p.wait()
    assert "refused" in set_fifo(p.pid, 5)


def test_the_chain_is_the_loop():
    assert set(LOOP_CHAIN) == {"plant_simulator", "condition_classifier", "mpc_controller"}


@pytest.mark.skipif(not LINUX, reason="SIGSTOP/SIGCONT")
def test_host_probe_sees_a_stall():
    """The probe process stopped for 80 ms (SIGSTOP/SIGCONT), as a host that stops running the
    virtual CPU would: it reports a stall of about that length, and it prints on SIGTERM."""
    import json
    import signal

    p = subprocess.Popen([sys.executable, "-m", "path_tracking_mpc.studies.host_probe"],
                         stdout=subprocess.PIPE,
                         text=True)
    try:
        time.sleep(1.0)  # interpreter up, probing
        p.send_signal(signal.SIGSTOP)
        time.sleep(0.08)
        p.send_signal(signal.SIGCONT)
        time.sleep(0.2)
        p.terminate()
        r = json.loads(p.communicate(timeout=10)[0])
    finally:
        p.kill()
    assert r["samples"] > 50
    assert 70.0 < r["max_stall_ms"] < 1000.0
    assert r["stalls_over_20ms"] >= 1


def test_host_probe_cli_prints_json():
    out = subprocess.run([sys.executable, "-m", "path_tracking_mpc.studies.host_probe", "--duration", "0.2"],
                         capture_output=True, text=True, timeout=30)
    assert out.returncode == 0, out.stderr
    import json

    r = json.loads(out.stdout)
    assert r["samples"] > 50 and 0.19 < r["seconds"] < 2.0


@pytest.mark.skipif(not LINUX, reason="CPU affinity")
def test_bench_probes_every_cpu_and_reports_the_worst():
    """bench --stack's probes: one per CPU, pinned there; one of them stopped 80 ms (as the host
    stopping that virtual CPU would) makes the worst stall, the others stay small."""
    import signal

    from path_tracking_mpc.studies.bench import start_host_probe, stop_host_probe

    procs = start_host_probe()
    try:
        cpus = sorted(os.sched_getaffinity(0))
        assert [p.cpu for p in procs] == cpus
        assert all(os.sched_getaffinity(p.pid) == {p.cpu} for p in procs)
        time.sleep(1.0)
        procs[-1].send_signal(signal.SIGSTOP)
        time.sleep(0.08)
        procs[-1].send_signal(signal.SIGCONT)
        time.sleep(0.2)
    finally:
        res = stop_host_probe(procs)
    assert set(res) == {f"cpu {c}" for c in cpus} | {"max_stall_ms"}
    assert 70.0 < res["max_stall_ms"] == res[f"cpu {cpus[-1]}"]["max_stall_ms"]
    assert all(res[f"cpu {c}"]["samples"] > 50 for c in cpus)
