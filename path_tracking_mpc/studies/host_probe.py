"""A scheduling-jitter probe (a small ``cyclictest``), run beside a real-time lap by ``ptmpc bench --stack``.

It sleeps 1 ms at a time and records how much later than asked it woke up. Run at the loop
chain's SCHED_FIFO priority, no process of the machine's own can hold it off: a stall it sees
is the host's (the hypervisor not running the virtual CPU: steal), and a deadline the stack
missed in the same lap is then not the stack's alone. ROS-free; stdout gets one JSON line when
SIGTERM/SIGINT arrives or ``--duration`` is over.

    python -m path_tracking_mpc.studies.host_probe [--duration S]
"""

from __future__ import annotations

import argparse
import json
import signal
import time

SLEEP_S = 0.001
STALL_BUCKETS_MS = (5.0, 10.0, 20.0)


def probe(stop, duration: float | None = None, sleep_s: float = SLEEP_S) -> dict:
    """Sleep ``sleep_s`` repeatedly until ``stop()`` or ``duration``; the wake-up overshoots."""
    t0 = last = time.perf_counter()
    worst = 0.0
    counts = dict.fromkeys(STALL_BUCKETS_MS, 0)
    n = 0
    while not stop() and (duration is None or last - t0 < duration):
        time.sleep(sleep_s)
        now = time.perf_counter()
        late_ms = (now - last - sleep_s) * 1e3
        last = now
        n += 1
        worst = max(worst, late_ms)
        for b in STALL_BUCKETS_MS:
            if late_ms > b:
                counts[b] += 1
    return {"samples": n, "seconds": last - t0, "max_stall_ms": worst,
            **{f"stalls_over_{b:g}ms": c for b, c in counts.items()}}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=None, help="seconds (default: until SIGTERM)")
    args = ap.parse_args(argv)
    stopped = []
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, lambda *_: stopped.append(True))
    print(json.dumps(probe(lambda: bool(stopped), args.duration)), flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
