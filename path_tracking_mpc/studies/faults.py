"""``ptmpc faults --out DIR``: the fault matrix, run against the real stack from outside.

Every case starts ``ptmpc launch`` as a user would (a subprocess, its own ROS domain), does its
harm from outside (junk published on DDS by this process, ``SIGKILL`` to a node found in
``/proc``, ``SIGINT`` to the launcher, the launcher's ``--link-drop``/``--link-delay`` relay, a
node-local fault parameter) and judges the result from what the run left: the exit codes and
run.json, the node logs, the bag (opened by ``rosbags`` and mcap's indexed reader) and the
processes still alive. ``DIR/faults.json`` holds one row per case:

``case``, ``node`` (the node the fault hits), ``survived`` (every node that was not killed kept
running to the end and exited cleanly, and no process of the run is left: 0 orphans),
``logged`` (the fault is named in a log line), ``safe_stop`` (where it applies, else null: the car
was brought to rest within :data:`~.fault_checks.STOP_WITHIN_S` s of sim time after the fault,
with |e| growing less than :data:`~.fault_checks.MAX_E_GROWTH_M` m; or, for a single bad
measurement, the controller answered it with the safe command), ``messages_lost`` (samples of
the plant's per-step topics missing from the bag inside the recorded range; a killed
recorder's open chunk is counted apart, in ``detail``), ``lap_completed`` (where it applies) and ``detail``.

The cases (:data:`CASES`): junk into each node, then the check that it still commands correctly
(lockstep is deterministic, so every real-stamp command, condition and odometry must equal the
clean reference run's bit for bit); a NaN measurement in lockstep; the controller killed in
lockstep and in real time; the classifier killed (real time); the controller SIGSTOPped for 2 s
(real time: it rejoins, or the run fails naming it); 10 % message drop and 50 ms delay
on every hop of the loop (real time, the normal lap must still complete); the QP forced to
fail; the recorder SIGKILLed (real time: the launcher recovers the bag, which lacks at most the
recorder's time bound of what the plant published); the recorder's disk full (the run fails naming
it, the bag is recovered); SIGINT to the launcher; SIGKILL to the launcher (its nodes go by
themselves, the bag is recoverable, nothing says the run completed); a second launch in the
domain of a running one (refused, exit 2, naming the first's pid; the first runs on untouched).
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path

from ..analysis.from_bag import mpc_steps_from_bag
from ..bag.writer import MAX_CACHE_DURATION
from ..config import to_param_file_text
from ..ros import codecs
from ..ros import interface as iface
from ..ros.node import SHUTDOWN_TIMEOUT, proc_stat
from ..scenario import Scenario
from ..stack.launcher import resolve_params
from ..stack.processes import pick_domain_id
from .fault_checks import (
    _grid_messages,
    bag_opens,
    braked_check,
    command_silence,
    loop_trace,
    lost_in_range,
    safe_stop_check,
    stopped_cleanly,
)
from .fault_injection import INJECTOR_NODE, JunkInjector, PublishedWitness

#: wall seconds after the plant reports ``running`` before a kill or SIGINT
KILL_AFTER_LOCKSTEP_S = 0.8
KILL_AFTER_REALTIME_S = 8.0
#: wall seconds the controller_stalled_realtime case keeps the controller SIGSTOPped
STALL_S = 2.0
#: mpc.input_delay of the 50 ms link case: the actuator's 0.04 s plus three 0.05 s hops
LINK_DELAY_INPUT_DELAY = 0.18
#: recorder_sigkill_recover: wall seconds, beyond the recorder's time bound, that a measurement may
#: take to reach the recorder and the witness (the recorder runs niced: a busy machine delays it)
RECEIVE_SLACK_S = 1.0
#: recorder_disk_full: the bytes the bag's file may take before it runs out of space (a lockstep
#: lap writes ~130 kB per second of sim time: a few seconds get recorded, then the disk is full)
DISK_ROOM_BYTES = 600_000
#: launcher_sigkill: wall seconds the nodes get to go by themselves (the recorder drains up to
#: 2 s; a node's shutdown is forced after ros.node.SHUTDOWN_TIMEOUT = 6 s)
ORPHAN_WAIT_S = 10.0


@dataclass
class FaultRow:
    case: str
    node: str
    survived: bool
    logged: bool
    safe_stop: bool | None
    messages_lost: int | None
    lap_completed: bool | None
    detail: str

    @property
    def passed(self) -> bool:
        return (self.survived and self.logged and self.safe_stop is not False
                and self.messages_lost == 0 and self.lap_completed is not False)


# --- one launched run, seen from outside ------------------------------------------------------

def _default_sigint() -> None:
    """In the launcher's child process, before exec: SIGINT back to its default action."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)


class LaunchedRun:
    """``ptmpc launch`` in a subprocess, with what a fault case needs to watch and hurt it."""

    def __init__(self, out: Path, args: list[str], domain_id: int):
        self.out = out
        out.mkdir(parents=True, exist_ok=True)
        self.domain_id = domain_id
        # --overwrite: the run directory already holds launch.log, opened below
        cmd = [sys.executable, "-m", "path_tracking_mpc.cli", "launch", "--out", str(out), "--overwrite",
               "--no-progress", "--domain-id", str(domain_id), *args]
        self._log = open(out / "launch.log", "wb")  # noqa: SIM115 - open for the run's lifetime
        # SIGINT as from a terminal: a matrix started in the background (``cmd &``) inherits
        # SIGINT ignored, and the launcher would never see the launcher_sigint case's signal
        self.proc = subprocess.Popen(cmd, stdout=self._log, stderr=subprocess.STDOUT,
                                     stdin=subprocess.DEVNULL, start_new_session=True,
                                     preexec_fn=_default_sigint)

    def log(self, node: str | None = None) -> str:
        path = self.out / "launch.log" if node is None else self.out / "logs" / f"{node}.log"
        try:
            return path.read_text(errors="replace")
        except OSError:
            return ""

    def wait_running(self, timeout: float = 90.0) -> bool:
        """Until the plant logs that it runs (False if the launcher ended or time ran out)."""
        t_end = time.monotonic() + timeout
        while time.monotonic() < t_end:
            if "]: running" in self.log("plant_simulator"):
                return True
            if self.proc.poll() is not None:
                return False
            time.sleep(0.05)
        return False

    def node_pids(self) -> dict[str, int]:
        """The run's node processes (their command lines name this run's params.yaml)."""
        marker = str(self.out.resolve() / "params.yaml")
        out = {}
        for d in Path("/proc").iterdir():
            if not d.name.isdigit():
                continue
            try:
                args = (d / "cmdline").read_bytes().split(b"\0")
            except OSError:
                continue
            text = [a.decode(errors="replace") for a in args]
            if marker in text:
                name = next((a.split(":=", 1)[1] for a in text if a.startswith("__node:=")), "?")
                out[name] = int(d.name)
        return out

    def kill(self, node: str, sig: int = signal.SIGKILL) -> bool:
        pid = self.node_pids().get(node)
        if pid is None:
            return False
        os.kill(pid, sig)
        return True

    def wait(self, timeout: float) -> int | None:
        try:
            return self.proc.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            self.proc.send_signal(signal.SIGINT)
            try:
                return self.proc.wait(timeout=30.0)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                return None
        finally:
            self._log.close()

    def orphans(self) -> list[str]:
        """Processes of the run still alive after the launcher exited (killed, then reported as
        ``name[pid: state, parent, threads, kernel wait]``, so that a recurrence says what held it)."""
        left = self.node_pids()
        said = {name: f"{name}[{pid}: {_process_state(pid)}]" for name, pid in left.items()}
        for pid in left.values():
            try:
                os.kill(pid, signal.SIGKILL)
            except OSError:
                pass
        return sorted(said.values())

    def run_json(self) -> dict:
        try:
            return json.loads((self.out / "run.json").read_text())
        except (OSError, ValueError):
            return {}


def _process_state(pid: int) -> str:
    """What /proc says of a live process: its state, parent pid, thread count and kernel wait
    channel (e.g. ``S, ppid 1, 14 threads, wchan futex_wait_queue``); '?' where it cannot be read."""
    fields = proc_stat(pid)
    if fields is None:
        return "?"
    state, ppid, threads = fields[0], fields[1], fields[17]
    try:
        wchan = Path(f"/proc/{pid}/wchan").read_text().strip() or "-"
    except OSError:
        wchan = "?"
    return f"{state}, ppid {ppid}, {threads} threads, wchan {wchan}"


# --- reading a run's bag ---------------------------------------------------------------------


# --- junk on DDS ---------------------------------------------------------------------------------


# --- the cases -------------------------------------------------------------------------------

#: node -> the topics it subscribes that another node publishes (what junk is sent on)
NODE_INPUTS = {
    "plant_simulator": [iface.TOPIC_COMMAND],
    "path_publisher": [iface.TOPIC_TRACK, iface.TOPIC_SPEED_PROFILE],  # as a second publisher
    "condition_classifier": [iface.TOPIC_ODOMETRY, iface.TOPIC_IMU, iface.TOPIC_STEERING, iface.TOPIC_TRACK],
    "mpc_controller": [iface.TOPIC_ODOMETRY, iface.TOPIC_IMU, iface.TOPIC_STEERING, iface.TOPIC_TRACK,
                       iface.TOPIC_SPEED_PROFILE, iface.TOPIC_CONDITION],
}

CASES = (
    *(f"bad_messages:{n}" for n in NODE_INPUTS),
    "nan_measurement_lockstep",
    "controller_killed_lockstep",
    "controller_killed_realtime",
    "classifier_killed_realtime",
    "controller_stalled_realtime",
    "link_drop_10pct",
    "link_delay_50ms",
    "qp_forced_to_fail",
    "recorder_sigkill_recover",
    "recorder_disk_full",
    "launcher_sigint",
    "launcher_sigkill",
    "two_launches_one_domain",
    "replay_into_run",
)

#: words a node's log uses when it refuses input
REFUSAL_WORDS = ("rejected", "dropped", "invalid", "bad ", "non-finite", "implausible")


class FaultMatrix:
    """Runs the cases of :data:`CASES` (scenario ``normal``, controller ``switched``)."""

    def __init__(self, out: Path, scenario: str = "normal", duration: float | None = None,
                 extra_args: list[str] | None = None, progress: Callable[[str], None] | None = None):
        self.out = Path(out)
        self.scenario = scenario
        self.duration = duration
        self.extra = list(extra_args or [])
        self.params = resolve_params(scenario, "switched")
        self.track = Scenario.from_params(self.params).track
        self.ts_ns = round(self.params["mpc.sample_time"] * 1e9)
        self.progress = progress or (lambda s: None)
        self._reference: dict | None = None
        self._hung_teardowns: set[str] = set()  # the case's nodes whose teardown hung (_clean)

    # -- helpers
    def _args(self, *more: str, realtime: bool = False, duration: float | None = None) -> list[str]:
        # the junk injector publishes on the stack's topics by design: admitted, not an intruder
        args = ["--scenario", self.scenario, "--controller", "switched", "--allow-publisher", INJECTOR_NODE,
                *self.extra, *more]
        d = duration if duration is not None else self.duration
        if d is not None:
            args += ["--duration", str(d)]
        if realtime:
            args.append("--realtime")
        return args

    def _launch(self, name: str, args: list[str]) -> LaunchedRun:
        lease = pick_domain_id()
        lease.release()  # the launcher takes it (--domain-id); the probe found it free
        return LaunchedRun(self.out / name.replace(":", "_"), args, lease.domain_id)

    def _timeout(self) -> float:
        return 300.0 + 3.0 * Scenario.from_params(self.params).time_limit()

    def _mpc_overlay(self, case: str, values: dict) -> Path:
        """A ``--params`` file setting ``mpc.*`` ``values`` for one case."""
        path = self.out / f"{case}.params.yaml"
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(to_param_file_text({f"mpc.{k}": v for k, v in values.items()}))
        return path

    def _finish(self, run: LaunchedRun) -> tuple[int | None, list[int], dict]:
        rc = run.wait(self._timeout())
        return rc, run.orphans(), run.run_json()

    def reference(self) -> dict:
        """The clean lockstep run every junk case is compared with."""
        if self._reference is None:
            run = self._launch("reference", self._args())
            rc, orphans, info = self._finish(run)
            if rc != 0:
                raise RuntimeError(f"the clean reference run failed (exit {rc}); see {run.out}/launch.log")
            self._reference = loop_trace(run.out / "bag", self.ts_ns)
        return self._reference

    def run(self, cases: list[str] | None = None) -> list[FaultRow]:
        rows = []
        for case in cases or CASES:
            if case not in CASES:
                raise ValueError(f"unknown fault case {case!r}; known: {', '.join(CASES)}")
            self.progress(case)
            t0 = time.perf_counter()
            self._hung_teardowns = set()
            try:
                row = self._case(case)
            except Exception as exc:  # noqa: BLE001 - a broken case is a failed row, never a crash
                row = FaultRow(case, case.split(":")[-1], False, False, None, None, None,
                               f"the case itself failed: {exc!r}")
            if self._hung_teardowns:
                hung = ", ".join(sorted(self._hung_teardowns))
                row.detail += (f"; teardown hung in rclpy/DDS after the run, cut by the node's "
                               f"{SHUTDOWN_TIMEOUT:g} s bound (exit 1): {hung}")
            row.detail += f" [{time.perf_counter() - t0:.0f} s]"
            rows.append(row)
        return rows

    def _case(self, case: str) -> FaultRow:
        if case.startswith("bad_messages:"):
            return self._bad_messages(case, case.split(":", 1)[1])
        return getattr(self, "_" + case)(case)

    def _clean(self, run: LaunchedRun, info: dict, except_node: str | None = None) -> bool:
        """Every node but ``except_node`` exited 0, or 1 where its log shows that its teardown hung
        in rclpy/DDS after its work and the node's own bound cut it (:func:`teardown_hung`); those
        are named in the row's detail (:meth:`run`), never passed over in silence."""
        codes = info.get("exit_codes") or {}
        others = {n: c for n, c in codes.items() if n != except_node}
        hung = {n for n, c in others.items() if c != 0 and stopped_cleanly(c, run.log(n))}
        self._hung_teardowns.update(hung)
        return bool(codes) and all(c == 0 or n in hung for n, c in others.items())

    # -- junk into each node, then: does it still command correctly?
    def _bad_messages(self, case: str, node: str) -> FaultRow:
        ref = self.reference()
        run = self._launch(case, self._args())
        injector = None
        if run.wait_running():
            injector = JunkInjector(run.domain_id, NODE_INPUTS[node], self.track)
            injector.start()
        rc, orphans, info = self._finish(run)
        if injector is not None:
            injector.stop()
        trace = loop_trace(run.out / "bag", self.ts_ns)
        same = {t: trace[t] == ref[t] for t in ref}
        readers = [n for n in ("condition_classifier", "mpc_controller") if n != node] \
            if node == "path_publisher" else [node]
        logged = any(w in run.log(n) for n in readers for w in REFUSAL_WORDS)
        lost, _ = lost_in_range(run.out / "bag", self.ts_ns, commands=True)
        metrics = _metrics(run.out)
        sent = injector.sent if injector else 0
        detail = (f"{sent} junk messages on {', '.join(NODE_INPUTS[node])}"
                  + (f" (injector error {injector.error})" if injector and injector.error else "")
                  + "; loop identical to the clean run: "
                  + ", ".join(f"{t} {'yes' if ok else 'NO'}" for t, ok in same.items()))
        return FaultRow(case, node, rc == 0 and self._clean(run, info) and not orphans and sent > 0,
                        logged, None, lost, bool(metrics.get("completed")) and all(same.values()),
                        detail + _orphan_note(orphans))

    def _nan_measurement_lockstep(self, case: str) -> FaultRow:
        t_nan = 5.0
        hook = f"plant_simulator:fault_nan_measurement_at:={t_nan}"
        run = self._launch(case, self._args("--node-param", hook))
        rc, orphans, info = self._finish(run)
        bag = run.out / "bag"
        grid = _grid_messages(bag, [iface.TOPIC_COMMAND], self.ts_ns)[iface.TOPIC_COMMAND]

        stamp = round(t_nan * 1e9)
        safe = None
        if stamp in grid and stamp - self.ts_ns in grid:
            _, steer, accel, _ = codecs.command_from_msg(grid[stamp])
            _, prev_steer, _, _ = codecs.command_from_msg(grid[stamp - self.ts_ns])
            safe = steer == prev_steer and accel == -self.params["mpc.safe_stop_deceleration"]
        logged = "non-finite" in run.log("mpc_controller")
        lost, _ = lost_in_range(bag, self.ts_ns, commands=True)
        metrics = _metrics(run.out)
        return FaultRow(case, "mpc_controller", rc == 0 and self._clean(run, info) and not orphans, logged,
                        bool(safe), lost, bool(metrics.get("completed")),
                        f"NaN speed in the measurement at t={t_nan} s: answered with the safe command "
                        f"(steering held, {-self.params['mpc.safe_stop_deceleration']} m/s^2): {bool(safe)}; "
                        f"the loop went on (status {info.get('status')})" + _orphan_note(orphans))

    def _killed(self, case: str, node: str, realtime: bool) -> FaultRow:
        run = self._launch(case, self._args(realtime=realtime, duration=self.duration))
        killed = False
        if run.wait_running():
            time.sleep(KILL_AFTER_REALTIME_S if realtime else KILL_AFTER_LOCKSTEP_S)
            killed = run.kill(node)
        rc, orphans, info = self._finish(run)
        bag = run.out / "bag"
        named = f"node '{node}' died" in run.log()
        opens, how = bag_opens(bag)
        lost, last = lost_in_range(bag, self.ts_ns, commands=not realtime) if opens else (None, -1)
        cmds = _grid_messages(bag, [iface.TOPIC_COMMAND], self.ts_ns)[iface.TOPIC_COMMAND] if opens else {}
        t_fault = max(cmds) if cmds else 0
        if realtime:
            check = safe_stop_check(bag, self.params, t_fault) if opens else {"ok": False, "why": how}
            safe = bool(check.get("ok"))
            stop_note = f"safe stop {check}"
        else:
            # lockstep: the plant steps only on a command, so the car did not move after the kill
            safe = None if not cmds else last <= t_fault + self.ts_ns
            stop_note = (f"the plant froze at t={last / 1e9:.2f} s, its last command at "
                         f"t={t_fault / 1e9:.2f} s (lockstep: no step without a command)")
        survived = killed and rc == 1 and info.get("failed_node") == node and \
            self._clean(run, info, except_node=node) and not orphans
        return FaultRow(case, node, survived, named, safe, lost, None,
                        f"SIGKILL {'sent' if killed else 'NOT sent'}; launcher exit {rc}, "
                        f"{info.get('status')}; {stop_note}; bag: {how}" + _orphan_note(orphans))

    def _controller_killed_lockstep(self, case):
        return self._killed(case, "mpc_controller", realtime=False)

    def _controller_killed_realtime(self, case):
        return self._killed(case, "mpc_controller", realtime=True)

    def _classifier_killed_realtime(self, case):
        return self._killed(case, "condition_classifier", realtime=True)

    def _controller_stalled_realtime(self, case: str) -> FaultRow:
        """The controller (switched) SIGSTOPped for STALL_S s of real time, then SIGCONT: the
        watchdog brakes meanwhile, and then either the controller rejoins (its commands resume
        to the end and the lap completes, exit 0) or the launcher fails the run naming it (exit 1,
        ``failed: <node> unresponsive``); never exit 0 with the controller silent."""
        node = "mpc_controller"
        run = self._launch(case, self._args(realtime=True, duration=self.duration))
        stopped = False
        if run.wait_running():
            time.sleep(KILL_AFTER_REALTIME_S)
            stopped = run.kill(node, signal.SIGSTOP)
            time.sleep(STALL_S)
            run.kill(node, signal.SIGCONT)
        rc, orphans, info = self._finish(run)
        bag = run.out / "bag"
        opens, how = bag_opens(bag)
        lost, last = lost_in_range(bag, self.ts_ns) if opens else (None, -1)
        grid = _grid_messages(bag, [iface.TOPIC_COMMAND], self.ts_ns)[iface.TOPIC_COMMAND] if opens else {}
        cmds = sorted(grid)
        gap = command_silence(bag, self.ts_ns) if opens else (0, 0)   # the stall, in the plant's time
        braked = braked_check(bag, self.params, *gap) if opens and gap[1] > gap[0] else {"ok": False}
        last_cmd = cmds[-1] if cmds else -1
        resumed = last_cmd >= last - self.ts_ns * round(1.0 / self.params["mpc.sample_time"])
        metrics = _metrics(run.out)
        status = str(info.get("status"))
        recovered = rc == 0 and status.startswith(iface.STATUS_FINISHED) and resumed and \
            bool(metrics.get("completed"))
        named = info.get("unresponsive_node")
        failed_named = rc == 1 and named is not None and status == f"failed: {named} unresponsive"
        survived = stopped and (recovered or failed_named) and self._clean(run, info) and not orphans
        timing = info.get("timing") or {}
        verdict = "recovered" if recovered else "failed, named" if failed_named else "NEITHER"
        return FaultRow(case, node, survived, "no valid command" in run.log("plant_simulator"),
                        bool(braked.get("ok")), lost, bool(metrics.get("completed")) if recovered else None,
                        f"SIGSTOP {'sent' if stopped else 'NOT sent'} for {STALL_S:g} s, then SIGCONT; "
                        f"launcher exit {rc}, {status}" + (f" ({info.get('failure')})" if named else "")
                        + f"; {verdict}: commands {'resumed' if resumed else 'did NOT resume'} (the last "
                        f"at t={last_cmd / 1e9:.2f} s of {last / 1e9:.2f} s), unanswered "
                        f"{timing.get('dropped')} of {timing.get('published')}; the stall "
                        f"t={gap[0] / 1e9:.2f}..{gap[1] / 1e9:.2f} s, braked: {braked}; bag: {how}"
                        + _orphan_note(orphans))

    def _link(self, case: str, *link_args: str) -> FaultRow:
        run = self._launch(case, self._args(*link_args, realtime=True))
        rc, orphans, info = self._finish(run)
        bag = run.out / "bag"
        lost, _ = lost_in_range(bag, self.ts_ns)
        metrics = _metrics(run.out)
        timing = info.get("timing") or {}
        logged = "deadline" in run.log("plant_simulator") or "dropped" in run.log("link_relay")
        return FaultRow(case, "link_relay", rc == 0 and self._clean(run, info) and not orphans, logged, None,
                        lost, bool(metrics.get("completed")),
                        f"{' '.join(link_args)}, real time: {info.get('status')}; deadline misses "
                        f"{timing.get('deadline_misses')}, unanswered {timing.get('dropped')}; RMS e "
                        f"{metrics.get('rms_dev_m', float('nan')):.3f} m, max e "
                        f"{metrics.get('max_dev_m', float('nan')):.3f} m" + _orphan_note(orphans))

    def _link_drop_10pct(self, case):
        return self._link(case, "--link-drop", "0.1", "--link-seed", "7")

    def _link_delay_50ms(self, case):
        # 50 ms on every hop makes a 150-170 ms loop (sensors -> classifier -> controller ->
        # plant, plus up to one period): the MPC's delay compensation is told so, as a user would
        # for such a network. Measured with the shipped 0.04 s: the switched controller left the
        # road at t = 17 s (max |e| 8.2 m); with 0.18 s it completes the lap.
        overlay = self._mpc_overlay(case, {"input_delay": LINK_DELAY_INPUT_DELAY})
        return self._link(case, "--link-delay", "0.05", "--params", str(overlay))

    def _qp_forced_to_fail(self, case: str) -> FaultRow:
        """From t = 10 s every QP fails (the controller's fault hook wraps its backend): fallbacks
        (the shifted last plan), then after mpc.max_consecutive_fallbacks the latched safe
        command, which must bring the car to rest."""
        t_fail = 10.0
        hook = f"mpc_controller:fault_qp_fail_from:={t_fail}"
        run = self._launch(case, self._args("--node-param", hook, duration=t_fail + 10.0))
        rc, orphans, info = self._finish(run)
        bag = run.out / "bag"

        steps = mpc_steps_from_bag(bag)
        failed = sorted(s for s, r in steps.items() if str(r["qp_status"]).startswith("fallback"))
        lost, _ = lost_in_range(bag, self.ts_ns, commands=True)
        n = self.params["mpc.max_consecutive_fallbacks"]
        # the safe stop starts with the n-th failure in a row (the first n - 1 fly the shifted plan)
        t_first = failed[n - 1] if len(failed) >= n else None
        check = safe_stop_check(bag, self.params, t_first) if t_first is not None else {"ok": False}
        logged = "QP not solved" in run.log("mpc_controller")
        survived = rc in (0, 1) and self._clean(run, info) and not orphans
        return FaultRow(case, "mpc_controller", survived, logged, bool(check.get("ok")), lost, None,
                        f"every QP fails from t={t_fail} s: {len(failed)} of {len(steps)} steps fell back "
                        f"(the first {n - 1} on the shifted plan, then the safe command); from the safe "
                        f"command on: {check}" + _orphan_note(orphans))

    def _recorder_sigkill_recover(self, case: str) -> FaultRow:
        """Real time (the plant publishes at its own pace, however loaded the machine): the
        recorder SIGKILLed KILL_AFTER_REALTIME_S s in, the launcher recovers the bag. What it lost
        is counted against what the plant published, seen by a witness subscribed to its odometry:
        every measurement that had arrived more than the recorder's time bound (plus
        RECEIVE_SLACK_S) before the kill must be in the bag; only the last bound may be lost."""
        run = self._launch(case, self._args(realtime=True, duration=self.duration))
        witness = PublishedWitness(run.domain_id)
        watching = witness.start()
        killed, t_kill = False, None
        if run.wait_running():
            time.sleep(KILL_AFTER_REALTIME_S)
            t_kill = time.monotonic()
            killed = run.kill("bag_recorder")
        rc, orphans, info = self._finish(run)
        witness.stop()
        bag = run.out / "bag"
        opens, how = bag_opens(bag)
        lost, last = lost_in_range(bag, self.ts_ns, cut_at_first_end=True) if opens else (None, -1)
        odom = iface.TOPIC_ODOMETRY
        in_bag = set(_grid_messages(bag, [odom], self.ts_ns)[odom]) if opens else set()
        bound = MAX_CACHE_DURATION + RECEIVE_SLACK_S
        published = witness.received_before(t_kill) if t_kill is not None else set()
        due = witness.received_before(t_kill - bound) if t_kill is not None else set()
        lost_due = len(due - in_bag)
        # nothing due (no witness, a kill too early): nothing was shown, and the row fails
        messages_lost = lost + lost_due if lost is not None and due else None
        survived = killed and rc == 1 and info.get("failed_node") == "bag_recorder" and \
            self._clean(run, info, except_node="bag_recorder") and not orphans
        recovered = info.get("bag_recovered") or {}
        count = (f"; the plant published {len(published)} measurements before the kill (its odometry, "
                 f"seen by a witness{'' if watching else ' that never subscribed'}"
                 f"{f': {witness.error}' if witness.error else ''}), the bag holds "
                 f"{len(published & in_bag)} of them: the last {len(published - in_bag)} went with the open "
                 f"chunk (bound {MAX_CACHE_DURATION:g} s + {RECEIVE_SLACK_S:g} s slack: {len(due)} were due, "
                 f"{lost_due} of them missing)")
        return FaultRow(case, "bag_recorder", survived and bool(recovered.get("recovered")),
                        "node 'bag_recorder' died" in run.log(), None, messages_lost, None,
                        f"SIGKILL {'sent' if killed else 'NOT sent'} (real time); recovered: {recovered}; "
                        f"bag: {how}, complete up to t={last / 1e9:.2f} s{count}" + _orphan_note(orphans))

    def _recorder_disk_full(self, case: str) -> FaultRow:
        """The recorder's disk fills: its MCAP file runs out of space after DISK_ROOM_BYTES (the
        recorder's fault hook raises ENOSPC as a full disk does). The run must stop at once as
        ``failed: recorder: No space left on device`` (exit 1, no traceback), run.json whole with
        ``completed: false``, the bag recovered up to the failure, no work directory left."""
        hook = f"bag_recorder:fault_write_error_after_bytes:={DISK_ROOM_BYTES}"
        run = self._launch(case, self._args("--node-param", hook))
        rc, orphans, info = self._finish(run)
        bag = run.out / "bag"
        reason = "No space left on device"
        status = info.get("status")
        named = status == f"failed: recorder: {reason}" and info.get("failure") == status
        codes = info.get("exit_codes") or {}
        left = sorted(p.name for p in run.out.iterdir() if p.name.startswith(".") and p.name != ".")
        traceback = "Traceback" in run.log() or "Traceback" in run.log("bag_recorder")
        recovered = info.get("bag_recovered") or {}
        opens, how = bag_opens(bag)
        lost, last = lost_in_range(bag, self.ts_ns, cut_at_first_end=True) if opens else (None, -1)
        survived = (rc == 1 and named and info.get("completed") is False
                    and codes.get("bag_recorder") == iface.RECORDER_WRITE_FAILED_EXIT
                    and self._clean(run, info, except_node="bag_recorder") and not orphans and not left
                    and not traceback and bool(recovered.get("recovered")))
        return FaultRow(case, "bag_recorder", survived, f"recorder: {reason}" in run.log(), None, lost, None,
                        f"the bag's file ran out of space after {DISK_ROOM_BYTES} bytes (ENOSPC); launcher "
                        f"exit {rc}, {status}, run.json completed={info.get('completed')}; recorder exit "
                        f"{codes.get('bag_recorder')}; traceback: {traceback}; left in the run directory: "
                        f"{left or 'nothing stray'}; recovered: {recovered.get('recovered')} "
                        f"({recovered.get('messages')} messages), bag: {how}, complete up to "
                        f"t={last / 1e9:.2f} s"
                        + _orphan_note(orphans))

    def _launcher_sigkill(self, case: str) -> FaultRow:
        """SIGKILL to the launcher (no handler runs): its nodes must go by themselves within
        ORPHAN_WAIT_S (PR_SET_PDEATHSIG, and their parent watch), the recorder closing its bag;
        ``ptmpc bag recover`` must take the bag (complete, or rebuilt) and nothing may say the run
        completed."""
        run = self._launch(case, self._args())
        sent, nodes = False, {}
        if run.wait_running():
            time.sleep(KILL_AFTER_LOCKSTEP_S)
            nodes = run.node_pids()
            run.proc.kill()
            sent = True
        rc = run.wait(30.0)
        t_end = time.monotonic() + ORPHAN_WAIT_S
        while run.node_pids() and time.monotonic() < t_end:
            time.sleep(0.1)
        orphans = run.orphans()
        info = run.run_json()
        claimed = bool(info.get("completed")) or bool(_metrics(run.out).get("completed"))
        bag = run.out / "bag"
        rec = subprocess.run([sys.executable, "-m", "path_tracking_mpc.cli", "bag", "recover", str(bag)],
                             capture_output=True, text=True, timeout=300)
        said = (rec.stdout.strip().splitlines() or [rec.stderr.strip()])[-1]
        recoverable = rec.returncode == 0 and ("nothing to recover" in said or "recovered" in said)
        opens, how = bag_opens(bag)
        lost, last = lost_in_range(bag, self.ts_ns, cut_at_first_end=True) if opens else (None, -1)
        told = [n for n in nodes if ": the launcher is gone" in run.log(n)]
        silent = len(told) < len(nodes)
        survived = sent and rc == -signal.SIGKILL and not orphans and recoverable and opens and not claimed
        return FaultRow(case, "launcher", survived, bool(nodes) and len(told) == len(nodes), None, lost, None,
                        f"SIGKILL {'sent' if sent else 'NOT sent'}; launcher exit {rc}; {len(nodes)} nodes, "
                        f"{len(told)} logged that the launcher is gone"
                        + (f" (not: {', '.join(sorted(set(nodes) - set(told)))})" if silent else "")
                        + f", {len(orphans)} left after "
                        f"{ORPHAN_WAIT_S:g} s; run.json: {'none' if not info else info.get('status')}, "
                        f"completed claimed: {claimed}; `ptmpc bag recover`: exit {rec.returncode}, "
                        f"{said!r}; bag: {how}, complete up to t={last / 1e9:.2f} s" + _orphan_note(orphans))

    def _replay_into_run(self, case: str) -> FaultRow:
        """``ptmpc replay --loop`` of another run's bag (the reference's) into a running launch's
        domain, the mistake of issue 22 item 2: the run must end ``failed`` (exit 1) naming the
        foreign publisher or the other run, never complete on mixed data; no orphan, no traceback."""
        bag = self.out / "reference" / "bag"
        self.reference()
        # in real time: a lockstep lap of 16 s simulated takes ~3 s of wall time with the compiled
        # MPC, less than the replay needs to start and be seen, so the case would test nothing
        run = self._launch(case, self._args(realtime=True))
        replay, said = None, ""
        if run.wait_running():
            env = dict(os.environ, ROS_DOMAIN_ID=str(run.domain_id),
                       ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
            replay = subprocess.Popen([sys.executable, "-m", "path_tracking_mpc.cli", "replay", str(bag),
                                       "--loop"], env=env, stdout=subprocess.DEVNULL,
                                      stderr=subprocess.PIPE, text=True, start_new_session=True)
        rc, orphans, info = self._finish(run)
        if replay is not None:
            replay.send_signal(signal.SIGINT)
            try:
                said = replay.communicate(timeout=30)[1]
            except subprocess.TimeoutExpired:
                replay.kill()
                said = replay.communicate()[1]
        status = str(info.get("status", ""))
        named = "foreign publisher" in status or "another run in this domain" in status
        # what the run's plant published is all in its bag (the replayed messages come on top).
        # The range ends where the first per-step topic ends: the bag's tail is the replay's (the
        # run's plant refuses the lap at once), and the replay, still publishing when the recorder
        # closed, can leave its last step cut apart (a CI run: its last tire utilization missing)
        lost, _ = (lost_in_range(run.out / "bag", self.ts_ns, cut_at_first_end=True)
                   if bag_opens(run.out / "bag")[0] else (None, -1))
        survived = (replay is not None and rc == 1 and status.startswith("failed:") and named
                    and info.get("completed") is False and not orphans and "Traceback" not in run.log())
        return FaultRow(case, "launcher", survived, named and status in run.log(), None, lost, None,
                        f"replay of {bag.parent.name}'s bag {'started' if replay else 'NOT started'} "
                        f"mid-run; launcher exit {rc}, {status!r}, completed={info.get('completed')}; "
                        f"replay traceback: {'Traceback' in said}" + _orphan_note(orphans))

    def _two_launches_one_domain(self, case: str) -> FaultRow:
        """A second ``ptmpc launch`` with the first's ``--domain-id`` while the first runs: it must
        be refused (exit 2, naming the first launcher's pid, no run.json, no traceback) and the
        first must run its lap as if alone (exit 0, nothing lost, lap completed)."""
        first = self._launch(case, self._args())
        second_rc, second = None, None
        if first.wait_running():
            second = LaunchedRun(self.out / f"{case}_second", self._args(), first.domain_id)
            second_rc = second.wait(120.0)
        rc, orphans, info = self._finish(first)
        said = second.log() if second is not None else ""
        named = f"pid {first.proc.pid}" in said
        refused = (second is not None and second_rc == 2 and named and "Traceback" not in said
                   and not second.run_json() and not second.orphans())
        lost, _ = lost_in_range(first.out / "bag", self.ts_ns, commands=True)
        metrics = _metrics(first.out)
        return FaultRow(case, "launcher", refused and rc == 0 and self._clean(first, info) and not orphans,
                        "taken by another ptmpc launch" in said, None, lost, bool(metrics.get("completed")),
                        f"second launch in domain {first.domain_id}: "
                        f"{'exit ' + str(second_rc) if second is not None else 'NOT started'}, names the "
                        f"first's pid: {named}; first launch: exit {rc}, {info.get('status')}"
                        + _orphan_note(orphans))

    def _launcher_sigint(self, case: str) -> FaultRow:
        run = self._launch(case, self._args())
        sent = False
        if run.wait_running():
            time.sleep(KILL_AFTER_LOCKSTEP_S)
            run.proc.send_signal(signal.SIGINT)
            sent = True
        rc, orphans, info = self._finish(run)
        bag = run.out / "bag"
        opens, how = bag_opens(bag)
        lost, last = lost_in_range(bag, self.ts_ns) if opens else (None, -1)
        recovered = bool((info.get("bag_recovered") or {}).get("recovered"))
        survived = sent and rc == 130 and self._clean(run, info) and not orphans and opens and not recovered
        return FaultRow(case, "launcher", survived, "interrupted" in run.log(), None, lost, None,
                        f"SIGINT {'sent' if sent else 'NOT sent'}; exit {rc}; {info.get('status')}; "
                        f"bag closed by the recorder (no recovery needed: {not recovered}), {how}; "
                        f"it ends at t={last / 1e9:.2f} s" + _orphan_note(orphans))


def _orphan_note(orphans: list[str]) -> str:
    return f"; ORPHANS left (killed now): {', '.join(orphans)}" if orphans else ""


def _metrics(run_dir: Path) -> dict:
    try:
        return json.loads((run_dir / "metrics.json").read_text())
    except (OSError, ValueError):
        return {}


def format_table(rows: list[FaultRow]) -> str:
    def cell(v):
        if v is None:
            return "n/a"
        if isinstance(v, bool):
            return "yes" if v else "**NO**"
        return str(v)

    lines = ["| case | node | survived | logged | safe stop | messages lost | lap completed |",
             "|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r.case} | {r.node} | {cell(r.survived)} | {cell(r.logged)} | {cell(r.safe_stop)} | "
                     f"{cell(r.messages_lost)} | {cell(r.lap_completed)} |")
    return "\n".join(lines)


def run_faults(out: Path, cases: list[str] | None = None, scenario: str = "normal",
               duration: float | None = None,
               progress: Callable[[str], None] | None = None) -> list[FaultRow]:
    """Run the matrix, write ``out/faults.json`` and ``out/faults.md``; returns the rows."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    rows = FaultMatrix(out, scenario, duration, progress=progress).run(cases)
    (out / "faults.json").write_text(json.dumps([asdict(r) for r in rows], indent=2))
    details = "\n".join(f"- **{r.case}**: {r.detail}" for r in rows)
    (out / "faults.md").write_text(format_table(rows) + "\n\n" + details + "\n")
    return rows


