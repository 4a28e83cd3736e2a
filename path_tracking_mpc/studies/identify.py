"""``ptmpc identify``: a car's steering actuator and tires from its own recorded run.

ROS-free: every estimator works on numpy arrays (a :class:`Record` per run: the measurement
stamps, the commanded and the measured road-wheel angle, vx, vy, r, a_y), so the same code reads
a bag (:func:`record_from_bag`) or an in-process run (:func:`record_from_run`). Every figure is
an :class:`Estimate`: a value, an uncertainty, an ``identifiable`` flag and the reason.

The estimators: :mod:`.identify_actuator` (the steering actuator), :mod:`.identify_tires` (tires,
yaw inertia, friction), on the records and with the uncertainty of :mod:`.identify_data`.
Here: reading bags, the identification as a whole, the parameter overlay, the report and figures,
and the command.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np

from .. import json_out, tire
from ..analysis.from_bag import (
    first_per_stamp,
    measurements_from_bag,
    params_from_bag,
    stored_params,
    topic_counts,
)
from ..bag.verify import checked_bags
from ..config import (
    SCHEMA,
    ConfigError,
    Params,
    VehicleParams,
    as_params,
    load_scenario_params,
    overrides_from_files,
    to_param_file_text,
    validate_params,
)
from ..ros import codecs
from ..ros import interface as iface
from .identify_actuator import ActuatorFit, fit_actuator
from .identify_data import Estimate, Record
from .identify_tires import TireFit, fit_tires, single_track_forces

# --- data ---------------------------------------------------------------------------------------


def commands_from_bag(bag_dir) -> dict[int, float]:
    """stamp -> commanded road-wheel angle, from /control/command (the first message per stamp;
    rows that do not decode are skipped)."""
    def decode(msg):
        try:
            stamp, steer, _, _ = codecs.command_from_msg(msg)
        except ValueError:
            return None
        return (stamp, steer) if math.isfinite(steer) else None

    return first_per_stamp(bag_dir, iface.TOPIC_COMMAND, decode)


def record_from_bag(bag_dir, params=None) -> Record:
    """The Record of a bag: the measurements
    (:func:`~path_tracking_mpc.analysis.from_bag.measurements_from_bag`)
    and the commanded steering per stamp."""
    bag_dir = _bag_dir(bag_dir)
    params = params if params is not None else params_from_bag(bag_dir)
    ms = measurements_from_bag(bag_dir, params["mpc.sample_time"])
    if not ms:
        raise ConfigError(f"{bag_dir}: no complete measurement (odometry + imu + steering) in the bag")
    cmd = commands_from_bag(bag_dir)
    if not cmd:
        raise ConfigError(f"{bag_dir}: no /control/command in the bag: the actuator fit needs the "
                          "commanded angle")
    return Record(time=np.array([m.time for m in ms]),
                  command=np.array([cmd.get(m.stamp_ns, np.nan) for m in ms]),
                  steering=np.array([m.steering_angle for m in ms]), vx=np.array([m.vx for m in ms]),
                  vy=np.array([m.vy for m in ms]), yaw_rate=np.array([m.yaw_rate for m in ms]),
                  ay=np.array([m.ay for m in ms]), ax=np.array([m.ax for m in ms]), name=str(bag_dir))


def _bag_dir(path) -> Path:
    """A bag directory, or a launcher run directory holding ``bag/``."""
    p = Path(path)
    if not (p / "metadata.yaml").is_file() and (p / "bag").is_dir():
        return p / "bag"
    return p


# --- estimates ----------------------------------------------------------------------------------


# --- actuator -----------------------------------------------------------------------------------


# --- tires --------------------------------------------------------------------------------------


# --- the whole identification -------------------------------------------------------------------

@dataclass
class Identification:
    actuator: ActuatorFit
    tires: TireFit
    params: Any                  # the run's parameters (Params)
    records: list = field(default_factory=list)
    truth: dict | None = None    # the simulated plant's car, when the runs came from the simulator
    assumed_vehicle: list = field(default_factory=list)  # vehicle.* neither the bags nor --params held

    def estimates(self) -> list[Estimate]:
        return self.actuator.estimates() + self.tires.estimates()

    def warnings(self) -> list[str]:
        """What the figures rest on that the run did not show: a tire that does not fit the model,
        a car taken from the shipped vehicle.yaml."""
        out = list(self.tires.warnings())
        if self.assumed_vehicle:
            names = ("every vehicle.*" if len(self.assumed_vehicle) == sum(k.startswith("vehicle.") for k in
                                                                           SCHEMA)
                     else ", ".join(self.assumed_vehicle))
            out.append(f"{names} of the shipped vehicle.yaml, neither the bag nor --params held it: the tire "
                       "fit takes vehicle.mass and the axle positions as known, so its figures are those of "
                       "that car; give the car's vehicle.* with --params")
        return out

    def as_dict(self) -> dict:
        def row(e):
            d = e.as_dict()
            if self.truth is not None:
                d["truth"] = self.truth.get(e.name)
            return d

        return {"estimates": {e.name: row(e) for e in self.estimates()},
                "actuator_rms_error_rad": self.actuator.rms_error,
                "rate_limited_time_s": self.actuator.rate_limited_time,
                "tire_fit_samples": self.tires.samples, "tire_rms_residual_n": self.tires.rms_residual,
                "tire_model_check": {c.axle: c.as_dict() for c in self.tires.model_checks},
                "tire_shape_free_fit": (dataclasses.asdict(self.tires.shape_free) if self.tires.shape_free
                                        else None),
                "assumed_vehicle_parameters": list(self.assumed_vehicle),
                "warnings": self.warnings(), "overlay": overlay(self)}


def plant_truth(p: Params) -> dict:
    """What the simulator's car really is (``plant.*``, and ``vehicle.*`` x the truth scales), under
    the names of the estimates (stiffness per tire)."""
    true = p.plant.true_vehicle(p.vehicle)
    return {"steering_dead_time": p.plant.steering_dead_time,
            "steering_time_constant": p.plant.steering_time_constant,
            "steering_rate_limit": p.plant.steering_rate_limit,
            "input_delay": p.plant.steering_dead_time + p.plant.steering_time_constant,
            "front_cornering_stiffness": true.front_tire_stiffness,
            "rear_cornering_stiffness": true.rear_tire_stiffness,
            "yaw_inertia": true.yaw_inertia, "friction_coefficient": true.friction_coefficient,
            "mass": true.mass}


def identify(records: Sequence[Record], params, truth: bool = False) -> Identification:
    """Actuator and tire fits of ``records`` with the run's ``params`` (``vehicle.*`` and
    ``identify.*``); ``truth``: attach :func:`plant_truth` (the runs came from the simulator)."""
    p = as_params(params)
    records = list(records)
    act = fit_actuator(records, p.identify)
    tires = fit_tires(records, p.vehicle, p.identify)
    return Identification(act, tires, p, records, plant_truth(p) if truth else None)


def _per_convention(v: VehicleParams, per_tire: float) -> float:
    return 2.0 * per_tire if v.cornering_stiffness_convention == "per_axle" else per_tire


def overlay(ident: Identification) -> dict[str, Any]:
    """The ``--params`` overlay: the identifiable figures as parameters, the stiffness in the
    convention of the run's parameters (written along: ``vehicle.cornering_stiffness_convention``)."""
    v = ident.params.vehicle
    act, t = ident.actuator, ident.tires
    out: dict[str, Any] = {}
    if act.input_delay.identifiable:
        out["mpc.input_delay"] = round(act.input_delay.value, 4)
    if act.rate_limit.identifiable:
        out["mpc.steering_rate_limit"] = round(act.rate_limit.value, 4)
    if t.front_stiffness.identifiable and t.rear_stiffness.identifiable:
        out["vehicle.cornering_stiffness_convention"] = v.cornering_stiffness_convention
        out["vehicle.front_cornering_stiffness"] = round(_per_convention(v, t.front_stiffness.value), 1)
        out["vehicle.rear_cornering_stiffness"] = round(_per_convention(v, t.rear_stiffness.value), 1)
    if t.yaw_inertia.identifiable:
        out["vehicle.yaw_inertia"] = round(t.yaw_inertia.value, 1)
    if t.friction.identifiable:
        out["vehicle.friction_coefficient"] = round(t.friction.value, 3)
    return validate_params(out, "identified overlay", require_all=False)


#: overlay key -> the plant truth scale that multiplies it in the simulator
TRUTH_SCALES = {"vehicle.front_cornering_stiffness": "plant.front_stiffness_scale",
                "vehicle.rear_cornering_stiffness": "plant.rear_stiffness_scale",
                "vehicle.yaw_inertia": "plant.yaw_inertia_scale",
                "vehicle.friction_coefficient": "plant.friction_scale"}


def same_plant_overlay(p: Params, ov: Mapping[str, Any]) -> dict[str, Any]:
    """``ov`` plus the truth scales that keep the SIMULATED car of ``params`` what it is. The plant
    simulates ``vehicle.* x plant.*_scale``, so an overlay that tells the controller other
    vehicle.* values would change the simulated car too; here each changed value's scale becomes
    ``old value x old scale / new value``. (A real car has no plant: use the overlay itself.)"""
    if ov.get("vehicle.cornering_stiffness_convention", p["vehicle.cornering_stiffness_convention"]) \
            != p["vehicle.cornering_stiffness_convention"]:
        raise ConfigError("same-plant overlay: the overlay's stiffness convention differs from the run's")
    out = dict(ov)
    for key, scale_key in TRUTH_SCALES.items():
        if key in ov:
            out[scale_key] = p[key] * p[scale_key] / ov[key]
    return validate_params(out, "same-plant overlay", require_all=False)


def same_plant_overrides(variant: Mapping[str, Any], identified: Mapping[str, Any], scenario: str) -> dict:
    """The overrides of ``scenario`` on the simulated car ``variant`` (overrides of the shipped
    files, e.g. the truth scales) with the controller told the ``identified`` overlay."""
    return {**dict(variant), **same_plant_overlay(load_scenario_params(scenario, variant), identified)}


# --- report -------------------------------------------------------------------------------------

def _fmt(x, unit: str) -> str:
    if x is None or not math.isfinite(x):
        return "-"
    if unit in ("N/rad", "kg m^2", "kg"):
        return f"{x:.0f}"
    return f"{x:.4g}"


#: the table's short name of each uncertainty kind (identify_data.UNCERTAINTY_KINDS)
_KIND_LABELS = {"std_error": "s.e.", "split": "split", "model_error": "model error"}


def format_table(ident: Identification) -> str:
    """Markdown: each figure, its uncertainty, identifiable or not and why; with the simulator's
    truth and the error where the runs came from the simulator."""
    truth = ident.truth
    cols = (["figure", "identified", "+-", "+- is", "identifiable"]
            + (["simulator's truth", "error"] if truth else []) + ["note"])
    lines = ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    for e in ident.estimates():
        rel = f" ({e.relative_uncertainty:.1%})" if math.isfinite(e.uncertainty) and e.value else ""
        value = (">= " if e.lower_bound else "") + _fmt(e.value, e.unit)
        row = [f"{e.name} ({e.unit})", value, _fmt(e.uncertainty, e.unit) + rel,
               _KIND_LABELS.get(e.uncertainty_kind, "-"), "yes" if e.identifiable else "no"]
        if truth:
            tv = truth.get(e.name)
            known = tv and math.isfinite(e.value) and not e.lower_bound
            err = f"{(e.value - tv) / tv:+.1%}" if known else "-"
            row += [_fmt(tv, e.unit), err]
        lines.append("| " + " | ".join(row + [e.reason]) + " |")
    return "\n".join(lines) + "\n"


def format_warnings(ident: Identification) -> str:
    return "".join(f"warning: {w}\n" for w in ident.warnings())


def write_outputs(ident: Identification, out, sources: Sequence[str] = ()) -> dict[str, Path]:
    """``identified.yaml`` (the overlay), ``identify.md`` (table + fit figures), ``identify.json``,
    and, for runs of the simulator, ``identified_same_plant.yaml`` (:func:`same_plant_overlay`)."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    ov = overlay(ident)
    left = [e.name for e in ident.estimates() if not e.identifiable and e.name != "mass"]
    header = ["# Identified by `ptmpc identify` from " + (", ".join(map(str, sources)) or "a run") + ".",
              "# A --params overlay over the run's parameters: ptmpc launch/experiment ... --params THIS",
              "# The figures with their uncertainty, and why any is missing: identify.md beside this file."]
    if left:
        header.append("# Not identifiable from this run, so not written: " + ", ".join(left) + ".")
    files = {"overlay": out / "identified.yaml"}
    files["overlay"].write_text("\n".join(header) + "\n" + to_param_file_text(ov))
    if ident.truth is not None:
        files["same_plant"] = out / "identified_same_plant.yaml"
        files["same_plant"].write_text(
            "# identified.yaml for re-running the SIMULATED car of the run: the plant simulates\n"
            "# vehicle.* x plant.*_scale, so these scales keep it the same car while the controller is\n"
            "# told the identified vehicle.*. After the variant's own file: --params VARIANT.yaml THIS\n"
            + to_param_file_text(same_plant_overlay(ident.params, ov)))
    figs = plot_fits(ident, out)
    (out / "identify.json").write_text(json_out.dumps(ident.as_dict(), indent=2))
    act, t = ident.actuator, ident.tires
    md = ["# ptmpc identify", "", "Runs: " + (", ".join(f"`{s}`" for s in sources) or "-"), "",
          format_table(ident), "", *[f"**Warning:** {w}." for w in ident.warnings()],
          *([""] if ident.warnings() else []),
          f"Actuator model against the measured angle: RMS {act.rms_error * 1e3:.3f} mrad; the fitted "
          f"actuator was at its rate limit for {act.rate_limited_time:.2f} s. Tire fit: {t.samples} samples, "
          f"RMS residual {t.rms_residual:.0f} N.", "",
          "Uncertainty (\"+-\"; \"+- is\" names the term that set it): the largest of the fit's "
          "standard error (s.e.: the residual variance, inflated for correlated residuals), half the "
          "difference between the estimates of the even and the odd "
          f"{ident.params.identify.split_block_time:g} s blocks (split) and the model error: how far the "
          "Fiala fit is from tire curves of no assumed shape (the stiffness: from the zero-slip slope of a "
          "general curve fitted at small slip; I_zz: from the single-track fit with piecewise-linear tire "
          "curves, and that fit's change with dr/dt over twice the step / 3; mu: from those curves' peak "
          "|F| / Fz; each plus twice its standard error). A figure is identifiable when this is at "
          f"most {ident.params.identify.max_relative_uncertainty:g} of its value (dead time and lag: of "
          "their sum).", "",
          "## identified.yaml", "", "```yaml", to_param_file_text(ov).rstrip(), "```", ""]
    for title, f in figs.items():
        md += [f"## {title}", "", f"![{title}]({f.name})", ""]
    files["report"] = out / "identify.md"
    files["report"].write_text("\n".join(md))
    files.update(figs)
    return files


def plot_fits(ident: Identification, out: Path) -> dict[str, Path]:
    """The fits as figures: the actuator (whole run and its largest step), the tire curves, and
    the two force equations over time."""
    import matplotlib  # matplotlib on use: ~1.5 s to import, paid only when a figure is drawn

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # matplotlib on use: ~1.5 s to import, paid only when a figure is drawn

    figs: dict[str, Path] = {}
    act = ident.actuator
    if ident.records:
        rec, mdl = ident.records[0], act.model[0]
        fig, ax = plt.subplots(2, 1, figsize=(10, 6))
        ax[0].plot(rec.time, rec.command, lw=0.8, label="commanded")
        ax[0].plot(rec.time, rec.steering, lw=0.8, label="measured")
        ax[0].plot(rec.time, mdl, "--", lw=0.8, label="model")
        j = int(np.argmax(np.abs(np.diff(rec.command))))
        win = (rec.time > rec.time[j] - 0.5) & (rec.time < rec.time[j] + 1.5)
        ax[1].plot(rec.time[win], rec.command[win], ".-", label="commanded")
        ax[1].plot(rec.time[win], rec.steering[win], "o", ms=3, label="measured")
        ax[1].plot(rec.time[win], mdl[win], "--", label="model")
        for a in ax:
            a.set_ylabel("road-wheel angle (rad)")
            a.legend(loc="upper right")
        ax[1].set_xlabel("time (s)")
        ax[0].set_title(f"actuator: dead time {act.dead_time.value * 1e3:.1f} ms, lag "
                        f"{act.time_constant.value * 1e3:.1f} ms, rate {act.rate_limit.value:.3f} rad/s; "
                        "below: the largest commanded step")
        fig.tight_layout()
        figs["Actuator"] = out / "identify_actuator.png"
        fig.savefig(figs["Actuator"], dpi=100)
        plt.close(fig)
    t, v = ident.tires, ident.params.vehicle
    if t.data is None or t.linear is None or not t.linear.any():
        return figs
    d = t.data
    iz = t.yaw_inertia.value if t.yaw_inertia.identifiable else v.yaw_inertia
    ff, fr = single_track_forces(v, d.ay, d.yaw_acc, iz)
    mu = t.fit_friction if math.isfinite(t.fit_friction) else v.friction_coefficient
    fig, ax = plt.subplots(1, 2, figsize=(11, 4.5))
    for k, (alpha, force, est, c0, fz) in enumerate(
            ((d.alpha_f, ff / np.cos(d.delta), t.front_stiffness, v.front_tire_stiffness, v.front_tire_load),
             (d.alpha_r, fr, t.rear_stiffness, v.rear_tire_stiffness, v.rear_tire_load))):
        out_sel = d.valid & ~t.linear
        ax[k].plot(alpha[out_sel], force[out_sel], ".", ms=2, color="0.7", label="outside the stiffness fit")
        ax[k].plot(alpha[t.linear], force[t.linear], ".", ms=2, label="fitted samples")
        span = max(float(np.max(np.abs(alpha[d.valid]))), 1e-3)
        a = np.linspace(-span, span, 200)
        if math.isfinite(est.value):
            ax[k].plot(a, tire.lateral_force(a, est.value, mu, fz), "r",
                       label=f"fit: C = {est.value:.0f} N/rad, mu {mu:.3g}")
        ax[k].plot(a, tire.lateral_force(a, c0, v.friction_coefficient, fz), "k--", lw=0.8,
                   label=f"vehicle.*: C = {c0:.0f} N/rad, mu {v.friction_coefficient:g}")
        ax[k].set_xlabel("slip angle (rad)")
        ax[k].set_ylabel("lateral force per tire (N), from m a_y and I_zz dr/dt")
        ax[k].set_title(("front" if k == 0 else "rear") + " tire (per tire)")
        ax[k].legend(fontsize=8)
    fig.tight_layout()
    figs["Tires"] = out / "identify_tires.png"
    fig.savefig(figs["Tires"], dpi=100)
    plt.close(fig)
    if math.isfinite(t.front_stiffness.value) and math.isfinite(t.rear_stiffness.value):
        model_f = (tire.lateral_force(d.alpha_f, t.front_stiffness.value, mu, v.front_tire_load)
                   * np.cos(d.delta))
        model_r = tire.lateral_force(d.alpha_r, t.rear_stiffness.value, mu, v.rear_tire_load)
        fig, ax = plt.subplots(2, 1, figsize=(10, 6), sharex=True)
        idx = np.arange(d.time.size)
        ax[0].plot(idx, v.mass * d.ay, lw=0.8, label="m a_y (measured)")
        ax[0].plot(idx, 2.0 * (model_f + model_r), "--", lw=0.8, label="2 F_f cos(delta) + 2 F_r (fit)")
        ax[0].set_ylabel("lateral force (N)")
        ax[1].plot(idx, iz * d.yaw_acc, lw=0.8, label="I_zz dr/dt (measured)")
        ax[1].plot(idx, 2.0 * (v.cg_to_front_axle * model_f - v.cg_to_rear_axle * model_r), "--", lw=0.8,
                   label="2 a F_f cos(delta) - 2 b F_r (fit)")
        ax[1].set_ylabel("yaw moment (N m)")
        ax[1].set_xlabel("sample (every run, end to end)")
        for a in ax:
            a.legend(loc="upper right", fontsize=8)
        fig.tight_layout()
        figs["Single-track equations"] = out / "identify_equations.png"
        fig.savefig(figs["Single-track equations"], dpi=100)
        plt.close(fig)
    return figs


#: the shipped scenario whose file fills ``scenario.*`` for a bag without them (a real car's bag
#: may hold only vehicle.*): identify reads no scenario.*, the excitation is what it is made for
FILL_SCENARIO = "excite"


def identify_bags(bags: Sequence, out,
                  overrides: Mapping[str, Any] | None = None) -> tuple[Identification, dict]:
    """``ptmpc identify``: read the bags (or launcher run directories), fit, write the outputs.
    The bags must be of one car (the same ``vehicle.*``); ``overrides`` (e.g. ``identify.*`` of
    ``--params`` files, or a real car's ``vehicle.*``) apply over each bag's parameters before
    they are validated. What a bag's parameters lack comes from the shipped files
    (:data:`FILL_SCENARIO`); the report warns when that includes ``vehicle.*``, which the tire fit
    takes as known. The simulator's truth is reported when every bag came from it (it has
    /plant/timing)."""
    bags = [_bag_dir(b) for b in bags]
    for b in bags:
        if not (b / "metadata.yaml").is_file():
            raise ConfigError(f"{b}: not a bag directory (no metadata.yaml)")
    loaded = [stored_params(b, overrides, FILL_SCENARIO) for b in bags]
    params = [as_params(pb) for pb, _ in loaded]
    first = params[0]
    for b, pb in zip(bags[1:], params[1:]):
        diff = [k for k in first if k.startswith("vehicle.") and pb.get(k) != first[k]]
        if diff:
            raise ConfigError(f"{b} is of another car than {bags[0]} ({', '.join(diff)} differ): "
                              "identify one car at a time")
    assumed = sorted({k for _, filled in loaded for k in filled if k.startswith("vehicle.")})
    records = [record_from_bag(b, first) for b in bags]
    simulated = all(iface.resolve(iface.TOPIC_TIMING) in topic_counts(b) for b in bags)
    ident = identify(records, first, truth=simulated)
    ident.assumed_vehicle = assumed
    files = write_outputs(ident, out, [str(b) for b in bags])
    return ident, files


# --- ptmpc identify ------------------------------------------------------------------------------

def add_arguments(p) -> None:
    p.add_argument("bags", nargs="+",
                   help="bag directories (or launcher run directories holding bag/), all of one car")
    p.add_argument("--out", required=True, help="output directory (identified.yaml, identify.md, figures)")
    p.add_argument("--params", nargs="+", metavar="FILE",
                   help="parameter files over the bag's parameters (identify.*, or vehicle.* known better)")
    p.add_argument("--force", action="store_true",
                   help="read a damaged bag anyway, skipping the chunks that fail their CRC (stderr says "
                        "what is dropped); without it a damaged bag is refused with exit code 2")


def run_cli(args) -> int:
    """``ptmpc identify``: exit 0 when the overlay holds at least one figure, 1 when nothing was
    identifiable, 2 on bad input."""
    overrides = overrides_from_files(args.params or [])
    try:
        with checked_bags([_bag_dir(b) for b in args.bags], getattr(args, "force", False), "ptmpc identify"):
            ident, files = identify_bags(args.bags, args.out, overrides)
    except (OSError, ValueError) as exc:
        if isinstance(exc, ConfigError):
            raise
        raise ConfigError(str(exc)) from exc
    print(format_table(ident))
    print(format_warnings(ident), end="")
    ov = overlay(ident)
    print(to_param_file_text(ov).rstrip())
    print("wrote " + ", ".join(str(f) for k, f in files.items() if k in ("overlay", "same_plant", "report")))
    return 0 if ov else 1
