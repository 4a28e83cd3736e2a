"""``ptmpc bench [--out DIR]``: speed figures of the core, printed as a table and written to JSON.

Everything is measured in one run over one full aggressive lap in switched mode, in-process:

* ``mpc_step_ms``: :meth:`PathTrackingMPC.solve`, build + solve (``MpcSolution.solve_time``);
* ``qp_solve_ms``: the QP backend alone (``extras["qp_solve_time"]``);
* ``dense_qp_ms``: DAQP's one-shot ``daqp.solve`` on the identical QPs, captured step by step:
  the floor; ``qp_max_abs_diff`` is our solution against it, in QP units (kN, slack units);
* ``cvxpy_step_ms``: the same QP written in cvxpy as a Python user would (build + solve with
  cvxpy's default solver, every ``CVXPY_EVERY``-th QP); null, with a note, without cvxpy
  (``pip install .[bench]``);
* ``inprocess_lap_rtf``: simulated seconds per wall second of that lap;
* ``mpc_build_s``: the process's first :class:`PathTrackingMPC` (``mpc.compiled``: numba compiles
  its kernels or loads them from its cache), built before the lap and not in its wall time;
* ``table3_wall_s``: the 8 Table 3 laps in-process (``experiments.run_table3``, one worker).

Targets (2-core machine, issue 8): step median <= 0.25 ms, p99 <= 0.6 ms, max <= 2 ms;
qp_max_abs_diff <= 1e-4; cvxpy / ours >= 30; ours / dense floor <= 3; lap >= 30x real time;
Table 3 <= 30 s. The figures are printed, never asserted in tests (they depend on the machine).
"""

from __future__ import annotations

import json as _json
import os
import platform
import resource
import shutil
import subprocess
import sys
import tempfile
import time
import warnings
from pathlib import Path

import numpy as np

from sim_plant import make_plant

from ..classifier import ConditionClassifier
from ..config import MpcParams, PlantParams, VehicleParams, load_scenario_params
from ..file_guard import write_text_atomic
from ..json_out import dumps as strict_json
from ..measurement import Measurement
from ..mpc import PathTrackingMPC
from ..qp_solvers import solve_dense_reference
from ..scenario import Scenario
from ..speed_profile import CACHE_ENV
from ..stack.launcher import LaunchOptions
from ..stack.processes import DEFAULT_RT_PRIORITY, set_fifo
from .experiments import run_table3
from .runner import run_closed_loop
from .stack_run import launch_scored

CVXPY_EVERY = 10

TARGETS = {  # figure: (bound, "<=" or ">=")
    "mpc_step_ms.median": (0.25, "<="), "mpc_step_ms.p99": (0.6, "<="), "mpc_step_ms.max": (2.0, "<="),
    "qp_max_abs_diff": (1e-4, "<="), "cvxpy_over_ours": (30.0, ">="), "ours_over_dense": (3.0, "<="),
    "inprocess_lap_rtf": (30.0, ">="), "table3_wall_s": (30.0, "<="),
    # --stack (issue 9): the DDS stack, one process per node
    "fullstack_lap_rtf": (10.0, ">="), "startup_s": (3.0, "<="), "realtime_deadline_misses": (0, "<="),
    "realtime_metrics_rel_diff": (0.01, "<="),
    # the same targets for the loop's nodes composed in one process (ptmpc launch --compose)
    "composed_lap_rtf": (10.0, ">="), "composed_startup_s": (3.0, "<="),
    "composed_realtime_deadline_misses": (0, "<="), "composed_realtime_metrics_rel_diff": (0.01, "<="),
}


def _stats(samples_s) -> dict:
    a = np.asarray(samples_s, dtype=float) * 1e3
    if a.size == 0:
        return {"median": None, "p99": None, "max": None, "mean": None, "n": 0}
    return {"median": float(np.median(a)), "p99": float(np.percentile(a, 99)), "max": float(a.max()),
            "mean": float(a.mean()), "n": int(a.size)}


def cvxpy_problem(qp):
    """The QP as a typical cvxpy user writes it: a variable, the objective, the constraints."""
    import cvxpy as cp  # optional (extra "bench")

    n = qp.q.shape[0]
    z = cp.Variable(n)
    P = 0.5 * (qp.P + qp.P.T)
    cons = []
    for lo, up, expr in ((qp.lb, qp.ub, z), (qp.lo, qp.up, qp.A @ z)):
        fin_lo, fin_up = np.isfinite(lo), np.isfinite(up)
        if fin_lo.all():
            cons.append(expr >= lo)
        elif fin_lo.any():
            cons.append(expr[np.flatnonzero(fin_lo)] >= lo[fin_lo])
        if fin_up.all():
            cons.append(expr <= up)
        elif fin_up.any():
            cons.append(expr[np.flatnonzero(fin_up)] <= up[fin_up])
    return cp.Problem(cp.Minimize(0.5 * cp.quad_form(z, P) + qp.q @ z), cons), z


def _value(z):
    return None if z.value is None else np.asarray(z.value, dtype=float)


def qp_reference_figures(qp_log, cvxpy_every: int = CVXPY_EVERY) -> dict:
    """Floor, agreement and cvxpy figures over the captured (QuadraticProgram, QPResult) pairs."""
    dense_t, diffs, unsolved_ref = [], [], 0
    for qp, res in qp_log:
        ref = solve_dense_reference(qp)
        dense_t.append(ref.solve_time)
        if not ref.solved:
            unsolved_ref += 1
        elif res.solved:
            diffs.append(float(np.max(np.abs(res.x - ref.x))))
    out = {"dense_qp_ms": _stats(dense_t), "qp_max_abs_diff": max(diffs) if diffs else None,
           "qp_compared": len(diffs), "reference_unsolved": unsolved_ref}
    try:
        import cvxpy  # noqa: F401
    except ImportError:
        out["cvxpy_step_ms"] = {"median": None}
        out["cvxpy_note"] = "cvxpy not installed (pip install 'path_tracking_mpc[bench]')"
        return out

    cvx_t, cvx_diff, ind_diff, solver = [], [], [], None
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        for qp, res in qp_log[::max(1, cvxpy_every)]:
            t0 = time.perf_counter()
            prob, z = cvxpy_problem(qp)
            prob.solve()  # cvxpy's default solver and settings
            cvx_t.append(time.perf_counter() - t0)
            solver = prob.solver_stats.solver_name if prob.solver_stats else solver
            x = _value(z)
            if x is not None and res.solved:
                cvx_diff.append(float(np.max(np.abs(x - res.x))))
            # An independent reference for the accuracy: Clarabel (interior point) at tight tolerances.
            prob.solve(solver="CLARABEL", tol_gap_abs=1e-10, tol_gap_rel=1e-10, tol_feas=1e-10)
            x = _value(z)
            if x is not None and res.solved:
                ind_diff.append(float(np.max(np.abs(x - res.x))))
    out["cvxpy_step_ms"] = {"median": _stats(cvx_t)["median"], "n": len(cvx_t)}
    out["cvxpy_max_abs_diff"] = max(cvx_diff) if cvx_diff else None
    out["clarabel_tight_max_abs_diff"] = max(ind_diff) if ind_diff else None
    out["cvxpy_note"] = (f"build + solve() with cvxpy's default solver ({solver}), every {cvxpy_every}th "
                         "QP of the lap; clarabel_tight_max_abs_diff: ours vs Clarabel at 1e-10 on the "
                         "same QPs")
    return out


def _micro(params, scen) -> dict:
    """Projection, classifier and plant alone (the figures kept from the earlier bench)."""
    out = {}
    tr = scen.track
    xs = np.linspace(0, tr.length, 2000)
    pts = tr.position(xs) + 0.7
    t0 = time.perf_counter()
    hint = None
    for p in pts:
        hint = tr.project(float(p[0]), float(p[1]), s_hint=hint).s
    out["projection_us"] = (time.perf_counter() - t0) / len(pts) * 1e6
    plant = make_plant(VehicleParams.from_params(params), PlantParams.from_params(params))
    plant.reset(**scen.initial_state())
    t0 = time.perf_counter()
    for _ in range(500):  # 10 s of sim time
        plant.step(0.01, 0.0, 0.02)
        plant.measure()
    out["plant_realtime_factor"] = 10.0 / (time.perf_counter() - t0)
    cls = ConditionClassifier.from_params(params, tr, scen.profile)
    t0 = time.perf_counter()
    for k in range(2000):
        cls.update(Measurement(k * 20_000_000, float(pts[k % len(pts)][0]), float(pts[k % len(pts)][1]),
                               0.1, 20.0, 0.1, 0.2, 0.0, 1.0, 0.0))
    out["classifier_us"] = (time.perf_counter() - t0) / 2000 * 1e6
    return out


def run_bench(scenario: str = "aggressive", out_dir: str | Path | None = None, table3: bool = True,
              cvxpy_every: int = CVXPY_EVERY) -> dict:
    params = load_scenario_params(scenario)
    mp = MpcParams.from_params(params)
    out: dict = {"scenario": scenario, "mode": "switched", "qp_solver": mp.qp_solver,
                 "machine": {"cpus": os.cpu_count(), "processor": platform.processor() or platform.machine(),
                             "python": platform.python_version(), "load_avg_1min": os.getloadavg()[0]},
                 "mpc": {"control_horizon": mp.control_horizon, "prediction_horizon": mp.prediction_horizon,
                         "decision_variables": mp.control_horizon + 4,
                         "constraint_rows": mp.control_horizon + 4 * min(mp.envelope_horizon,
                                                                         mp.prediction_horizon)}}

    saved = os.environ.get(CACHE_ENV)
    os.environ[CACHE_ENV] = "off"   # the build itself: track, LP speed profile (no cache)
    try:
        t0 = time.perf_counter()
        scen = Scenario.from_params(params)
        out["scenario_build_s"] = time.perf_counter() - t0
    finally:
        if saved is None:
            os.environ.pop(CACHE_ENV, None)
        else:
            os.environ[CACHE_ENV] = saved
    Scenario.from_params(params)    # fills the cache (if it was empty)
    t0 = time.perf_counter()
    Scenario.from_params(params)
    out["scenario_build_cached_s"] = time.perf_counter() - t0
    out.update(_micro(params, scen))
    # the first MPC of the process: numba compiles its kernels (mpc.compiled), or loads them from
    # its cache; kept out of the lap's wall time, as it is out of a node's 20 ms steps
    t0 = time.perf_counter()
    PathTrackingMPC(VehicleParams.from_params(params), MpcParams.from_params(params))
    out["mpc_build_s"] = time.perf_counter() - t0

    qp_log: list = []
    r = run_closed_loop(params, mode="switched", scenario=scen, qp_log=qp_log)
    sols = [c.solution for c in r.commands]
    sim_s = float(r.trace.time[-1])
    out["mpc_step_ms"] = _stats([s.solve_time for s in sols])
    out["qp_solve_ms"] = _stats([s.extras["qp_solve_time"] for s in sols])
    out["qp_iterations"] = {"mean": float(np.mean([s.iterations for s in sols])),
                            "max": int(max(s.iterations for s in sols))}
    out["qp_status_counts"] = dict(sorted(r.qp_status_counts.items()))
    out["fallbacks"] = sum(n for k, n in r.qp_status_counts.items() if k.startswith("fallback"))
    out["inprocess_lap_rtf"] = sim_s / r.wall_time
    out["lap"] = {"sim_s": sim_s, "wall_s": r.wall_time, **{k: r.table3_metrics()[k]
                                                            for k in ("max_dev_m", "rms_dev_m", "completed")}}
    out.update(qp_reference_figures(qp_log, cvxpy_every))
    del qp_log
    med = out["qp_solve_ms"]["median"]
    out["ours_over_dense"] = med / out["dense_qp_ms"]["median"] if out["dense_qp_ms"]["median"] else None
    cvx = out["cvxpy_step_ms"]["median"]
    out["cvxpy_over_ours"] = cvx / out["mpc_step_ms"]["median"] if cvx is not None else None

    if table3:
        tmp = Path(os.environ.get("TMPDIR", "/tmp"))
        t3_dir = Path(out_dir) / "table3" if out_dir else tmp / "ptmpc_bench_t3"
        t0 = time.perf_counter()
        run_table3(t3_dir, workers=1)
        out["table3_wall_s"] = time.perf_counter() - t0
        out["table3_note"] = f"8 laps, one worker, figures included; written to {t3_dir}"
    else:
        out["table3_wall_s"] = None
    out["peak_rss_mb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    out["targets"] = check_targets(out)
    return out


def _lookup(b: dict, key: str):
    v = b
    for part in key.split("."):
        v = v.get(part) if isinstance(v, dict) else None
    return v


def check_targets(b: dict) -> dict:
    res = {}
    for key, (bound, op) in TARGETS.items():
        v = _lookup(b, key)
        res[key] = None if v is None else bool(v <= bound if op == "<=" else v >= bound)
    return res


def _fmt(v, unit="") -> str:
    if v is None:
        return "n/a"
    if isinstance(v, float):
        return (f"{v:.3g}" if abs(v) < 1e-2 and v != 0 else f"{v:.3f}") + unit
    return f"{v}{unit}"


def format_bench(b: dict) -> str:
    m = b["mpc"]
    tg = b.get("targets", {})

    def mark(key):
        ok = tg.get(key)
        bound, op = TARGETS[key]
        return "" if ok is None else f"{op} {bound:g} {'ok' if ok else 'MISSED'}"

    rows = [("figure", "value", "target")]
    for name in ("mpc_step_ms", "qp_solve_ms"):
        for stat in ("median", "p99", "max"):
            key = f"{name}.{stat}"
            rows.append((key, _fmt(b[name][stat]), mark(key) if key in TARGETS else ""))
    rows += [
        ("dense_qp_ms.median (DAQP floor)", _fmt(b["dense_qp_ms"]["median"]), ""),
        ("ours_over_dense (qp_solve median)", _fmt(b["ours_over_dense"]), mark("ours_over_dense")),
        ("cvxpy_step_ms.median", _fmt(b["cvxpy_step_ms"]["median"]), ""),
        ("cvxpy_over_ours (mpc_step median)", _fmt(b["cvxpy_over_ours"]), mark("cvxpy_over_ours")),
        ("qp_max_abs_diff (vs DAQP, QP units)", _fmt(b["qp_max_abs_diff"]), mark("qp_max_abs_diff")),
        ("cvxpy_max_abs_diff (its default tolerances)", _fmt(b.get("cvxpy_max_abs_diff")), ""),
        ("clarabel_tight_max_abs_diff (independent)", _fmt(b.get("clarabel_tight_max_abs_diff")), ""),
        ("qp_iterations mean / max", f"{b['qp_iterations']['mean']:.1f} / {b['qp_iterations']['max']}", ""),
        ("fallbacks", str(b["fallbacks"]), ""),
        ("inprocess_lap_rtf", _fmt(b["inprocess_lap_rtf"]), mark("inprocess_lap_rtf")),
        ("table3_wall_s", _fmt(b["table3_wall_s"]), mark("table3_wall_s")),
        ("plant_realtime_factor (1 ms RK4)", _fmt(b["plant_realtime_factor"]), ""),
        ("projection_us", _fmt(b["projection_us"]), ""),
        ("classifier_us", _fmt(b["classifier_us"]), ""),
        ("scenario_build_s (LP solved)", _fmt(b["scenario_build_s"]), ""),
        ("scenario_build_cached_s (profile cache)", _fmt(b.get("scenario_build_cached_s")), ""),
        ("mpc_build_s (first MPC: numba compile or cache)", _fmt(b.get("mpc_build_s")), ""),
        ("peak_rss_mb", _fmt(b["peak_rss_mb"]), ""),
    ]
    w0, w1 = max(len(r[0]) for r in rows), max(len(r[1]) for r in rows)
    mach = b["machine"]
    lines = [f"scenario: {b['scenario']} lap, {b['mode']} (Nc={m['control_horizon']}, "
             f"Np={m['prediction_horizon']}, {m['decision_variables']} QP variables, "
             f"{m['constraint_rows']} rows), qp_solver={b['qp_solver']}; "
             f"{mach['cpus']} CPUs, load {mach['load_avg_1min']:.2f}"]
    lines += [f"{r[0]:<{w0}}  {r[1]:>{w1}}  {r[2]}".rstrip() for r in rows]
    if b.get("cvxpy_note"):
        lines.append(f"cvxpy: {b['cvxpy_note']}")
    return "\n".join(lines)


def host_steal_ms() -> float | None:
    """Steal time of all CPUs so far (ms, /proc/stat), None where the kernel does not say."""
    try:
        fields = Path("/proc/stat").read_text().splitlines()[0].split()
        return float(fields[8]) * 1000.0 / os.sysconf("SC_CLK_TCK")
    except (OSError, IndexError, ValueError):
        return None


def start_host_probe() -> list:
    """:mod:`~path_tracking_mpc.studies.host_probe` beside the real-time lap: one probe pinned to each CPU
    (the host may stop one virtual CPU and not the other, and a probe sees only its own), one
    SCHED_FIFO priority above the loop chain where the OS allows it (else at SCHED_OTHER, and
    it says so): then no process of ours can hold it off, and a stall it sees is the kernel's or
    the host's."""


    try:
        cpus = sorted(os.sched_getaffinity(0))
    except AttributeError:  # not Linux: one probe, unpinned
        cpus = [None]
    procs = []
    for cpu in cpus:
        proc = subprocess.Popen([sys.executable, "-m", "path_tracking_mpc.studies.host_probe"],
                                stdout=subprocess.PIPE, stdin=subprocess.DEVNULL, text=True)
        if cpu is not None:
            os.sched_setaffinity(proc.pid, {cpu})
        proc.cpu = cpu
        proc.scheduling = set_fifo(proc.pid, DEFAULT_RT_PRIORITY + 1)
        procs.append(proc)
    return procs


def stop_host_probe(procs: list) -> dict:
    """{"cpu N": the probe's JSON, ..., "max_stall_ms": the worst of them}."""

    out: dict = {}
    for proc in procs:
        proc.terminate()
    for proc in procs:
        key = f"cpu {proc.cpu}"
        try:
            text, _ = proc.communicate(timeout=10)
            res = _json.loads(text.strip().splitlines()[-1])
        except Exception as exc:  # noqa: BLE001 - the probe only explains the figures, never fails them
            proc.kill()
            out[key] = {"error": str(exc)}
            continue
        res["scheduling"] = proc.scheduling
        out[key] = res
    stalls = [r["max_stall_ms"] for r in out.values() if "max_stall_ms" in r]
    out["max_stall_ms"] = max(stalls) if stalls else None
    return out


#: bench --stack's two shapes of the stack: (key prefix, ``ptmpc launch --compose``); each runs a
#: lockstep and a real-time lap, ``<prefix>lockstep`` and ``<prefix>realtime``
STACK_SHAPES = (("", False), ("composed_", True))


def run_stack_bench(out_dir: str | Path | None = None, scenario: str = "aggressive") -> dict:
    """The DDS stack: one aggressive switched lap in lockstep and one in real time, through
    ``ptmpc launch``, with one process per node and again with the loop's three nodes composed
    in one process (``--compose``); figures from their run.json and metrics.json, those of the
    composed laps prefixed ``composed_``."""


    base = Path(out_dir) / "stack" if out_dir else Path(tempfile.mkdtemp(prefix="ptmpc_bench_stack_"))
    out: dict = {}
    runs = {}
    for (prefix, composed), realtime in ((shape, rt) for shape in STACK_SHAPES for rt in (False, True)):
        name = prefix + ("realtime" if realtime else "lockstep")
        d = base / name
        if d.exists():
            shutil.rmtree(d)
        steal0 = host_steal_ms()
        probe = start_host_probe() if realtime else None
        try:
            r = launch_scored(LaunchOptions(scenario=scenario, controller="switched", realtime=realtime,
                                            out=d, progress=False, compose=composed))
        finally:
            stalls = stop_host_probe(probe) if probe is not None else None
        runs[name] = r
        if realtime and steal0 is not None:
            # CPU time the hypervisor gave to other guests while the lap ran: a deadline missed
            # then may be the machine's, not the stack's
            out[f"{prefix}realtime_host_steal_ms"] = host_steal_ms() - steal0
        if stalls is not None:
            out[f"{prefix}realtime_host_max_stall_ms"] = stalls.pop("max_stall_ms")
            out[f"{prefix}realtime_host_probe"] = stalls
    for prefix, _ in STACK_SHAPES:
        out.update(_stack_figures(runs[prefix + "lockstep"], runs[prefix + "realtime"], prefix))
    out["stack_runs"] = {k: {"exit_code": v.exit_code, "status": v.status, "dir": str(base / k)}
                         for k, v in runs.items()}
    return out


def _stack_figures(lockstep, realtime, prefix: str) -> dict:
    """The figures of one lockstep and one real-time launch (LaunchResults), keys ``prefix...``;
    the lockstep rate of the one-process-per-node stack is ``fullstack_lap_rtf``."""
    lock, rt = lockstep.run, realtime.run
    out: dict = {}
    out[stack_key("fullstack_lap_rtf", prefix)] = (
        lock["sim_time_s"] / lock["run_wall_time_s"] if lock.get("run_wall_time_s") else None)
    out[f"{prefix}fullstack_wall_s_per_sim_s"] = lock.get("wall_s_per_sim_s")
    out[f"{prefix}startup_s"] = lock.get("startup_s")
    timing = rt.get("timing") or {}
    out[f"{prefix}realtime_deadline_misses"] = timing.get("deadline_misses")
    out[f"{prefix}realtime_max_latency_ms"] = timing.get("max_latency_ms")
    out[f"{prefix}realtime_dropped"] = timing.get("dropped")
    out[f"{prefix}realtime_max_publish_lateness_ms"] = timing.get("max_publish_lateness_ms")
    out[f"{prefix}realtime_misses_after_late_publish"] = timing.get("misses_after_late_publish")
    out[f"{prefix}realtime_scheduling"] = rt.get("scheduling")
    out[f"{prefix}lockstep_max_latency_ms"] = (lock.get("timing") or {}).get("max_latency_ms")
    m_l, m_r = lockstep.metrics or {}, realtime.metrics or {}
    diffs = [abs(m_r[k] - m_l[k]) / abs(m_l[k]) for k in ("max_dev_m", "rms_dev_m", "std_yaw_rate_radps")
             if k in m_l and k in m_r and m_l[k]]
    out[f"{prefix}realtime_metrics_rel_diff"] = max(diffs) if diffs else None
    return out


STACK_ROWS = ("fullstack_lap_rtf", "startup_s", "realtime_deadline_misses", "realtime_max_latency_ms",
              "realtime_dropped", "realtime_max_publish_lateness_ms", "realtime_misses_after_late_publish",
              "realtime_host_steal_ms", "realtime_host_max_stall_ms", "realtime_metrics_rel_diff",
              "lockstep_max_latency_ms")


def stack_key(figure: str, prefix: str) -> str:
    """The bench.json key of a stack figure for the laps ``prefix`` names ("" or "composed_")."""
    return "composed_lap_rtf" if prefix and figure == "fullstack_lap_rtf" else prefix + figure


def format_stack(b: dict) -> str:
    tg = check_targets(b)
    lines = []
    titles = {"": "DDS stack (ptmpc launch, aggressive switched lap), one process per node:",
              "composed_": "The same, the loop's three nodes composed in one process (--compose):"}
    for prefix, _ in STACK_SHAPES:
        title = titles[prefix]
        keys = [stack_key(k, prefix) for k in STACK_ROWS]
        keys = [k for k in keys if k in b]
        if not keys:
            continue
        w0 = max(len(k) for k in keys)
        lines.append(title)
        for k in keys:
            mark = ""
            if k in TARGETS and tg.get(k) is not None:
                bound, op = TARGETS[k]
                mark = f"{op} {bound:g} {'ok' if tg[k] else 'MISSED'}"
            lines.append(f"{k:<{w0}}  {_fmt(b.get(k)):>10}  {mark}".rstrip())
    return "\n".join(lines)


def main(json_out: str | None = None, out_dir: str | None = None, table3: bool = True,
         stack: bool = False) -> int:
    b = run_bench(out_dir=out_dir, table3=table3)
    print(format_bench(b))
    if stack:
        b.update(run_stack_bench(out_dir))
        b["targets"] = check_targets(b)
        print(format_stack(b))
    text = strict_json(b, indent=2)
    if out_dir:
        Path(out_dir).mkdir(parents=True, exist_ok=True)
        (Path(out_dir) / "bench.json").write_text(text)
        print(f"wrote {Path(out_dir) / 'bench.json'}")
    if json_out:
        write_text_atomic(json_out, text)
    return 0
