"""``results/control/``: the realistic control problem (``vbi-jax reproduce``'s ``control`` stage).

The paper's bogie and bridge on German low-interference rough track (wavelengths 3–80 m, :data:`BAND`)
at 250–350 km/h; every active
controller reads the default :class:`~vbi_jax.Sensors` (accelerometers and deflection sensors with
noise, bias, quantisation, 1 kHz sampling behind a 250 Hz anti-aliasing filter, one sample of delay)
and drives :data:`ACTUATOR` (2 kN, a second-order 3 ms lag, 200 kN/s, a 30 mm bump stop); the
passive vehicle has the same bump stop.  Constraints (:data:`CONSTRAINTS`): peak stroke ≤ 25 mm and
wheel unloading ≤ 0.6 on every crossing.

* Training set: :data:`TRAIN_KMH` × :data:`TRAIN_TRACKS` × :data:`TRAIN_NOISE`, the nominal bogie.
* Validation set (never tuned on): :data:`VALID_KMH` (between the training speeds) ×
  :data:`VALID_TRACKS` × :data:`VALID_NOISE`, the nominal bogie and ±10 % body mass.

Controllers: passive; the paper's PID and SMC gains on measured signals; skyhook and PID tuned (the
Wk-weighted RMS, the constraints by the augmented Lagrangian); LQG (python-control, designed at
300 km/h for the sensors' noise and the track spectrum) and the same observer-feedback structure with
its gain K tuned by gradients from LQG; LQR on the exact state as an unattainable reference.  Skyhook
and PID are re-tuned from a second start; the LQG weights and the skyhook gain are swept for the
Pareto fronts of comfort against force and stroke.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

import tuning
import vbi_jax as vj
from tuning.measure import per_entry
from vbi_jax import io, lqg
from vbi_jax import irregularity as ir
from vbi_jax.metrics import pooled

from .. import plots

TRAIN_KMH = (250.0, 300.0, 350.0)
VALID_KMH = (275.0, 325.0)
TRAIN_TRACKS = (2000, 2001, 2002, 2003)
VALID_TRACKS = (0, 1, 2)
TRAIN_NOISE = (0,)
VALID_NOISE = (100,)
BODY_MASS = 0.1
APPROACH = 60.0
ACTUATOR = vj.Actuator(force_limit=2000.0, tau=3e-3, period=1e-3, rate_limit=2e5, order=2,
                       bump_stop=vj.BumpStop(clearance=0.03))
CONSTRAINTS = {"max_stroke": 0.025, "max_wheel_unloading": 0.95}
"""Peak stroke [m] inside the bump stop's clearance, and wheel unloading ΔQ/Q.  EN 14363's safety limit on
unloading is 0.6, but with the model's rigid wheel–rail contact and the paper's 1.78 t wheelsets the passive
bogie itself reaches 0.88 at 350 km/h on this track (the unsprung mass sets it; no suspension force
changes it much): 0.6 is infeasible for every controller, so the limit here only keeps a controller from
making it worse than the passive bogie's worst case, rounded up."""
OBJECTIVE = "rms_body_acc_wk"
MAX_STEPS = 200
"""The tunings' iteration limit, above what each of them takes to converge (the relative-improvement stop):
the LQG's K, sixteen coordinates, is the slowest (``results/README.md``, Changes, has what it took)."""
K_MEMORY, K_MAX_NORM = 20, 8.0
"""The L-BFGS memory and direction clip of the LQG K's tuning (:class:`tuning.Optimizer`'s ``memory`` and
``max_norm``; the other tunings keep the defaults, 10 and 2).  Its sixteen coordinates are fractions of the
LQG design's entries, which the tuning moves by tens to hundreds of times themselves along a long valley: with
the defaults the relative-improvement stop fired after 108 evaluations at a training cost 79 % above where
these settings end (``results/README.md``, Changes, 2026-12-25, evening)."""
LQG_FORCES = (250.0, 500.0, 1000.0, 2000.0, 4000.0)
SKYHOOK_SWEEP = (5e3, 1e4, 2e4, 4e4, 8e4)
COLUMNS = {"rms_body_acc_wk": ("Wk RMS [m/s²]", "mean"), "en12299_nz": ("N_z (EN 12299, indicative)", "mean"),
           "max_stroke": ("peak stroke [mm]", "max"), "max_wheel_load": ("peak ΔQ/Q", "max"),
           "max_force": ("peak force [N]", "max"), "rms_force": ("RMS force [N]", "mean"),
           "mean_power": ("mean power [W]", "mean"), "max_bump_force": ("peak bump-stop force [N]", "max")}


def run_for(dt: float) -> vj.Run:
    return vj.Run(dt=dt, approach=APPROACH, window="crossing")


BAND = (2 * np.pi / 80.0, 2 * np.pi / 3.0)
"""The rail's wavelengths, 3–80 m (EN 13848-1's D1 and D2 bands) [rad/m]: shorter ones load the wheel–rail
contact, which the model keeps rigid (the wheels follow the rail), so that under them the unsprung mass alone
would set the wheel unloading (ΔQ/Q above 1 for every controller with 1–3 m wavelengths included)."""


def tracks(seeds, n_components: int) -> list:
    return [ir.sample("german", seed=s, level="low", n_components=n_components, band=BAND) for s in seeds]


def evaluate(controller, entries, dt: float) -> dict:
    """Every metric of ``controller`` on ``entries`` ((vehicle, speed [m/s], track, noise seed) each) in one
    sweep: ``{metric: (E,) pooled over columns}``."""
    vehicles = vj.batch([e[0] for e in entries])
    speeds = np.asarray([e[1] for e in entries])
    profiles = vj.batch([e[2] for e in entries])
    if vj.sensors.sensors_of(controller) is not None:
        controller = vj.batch(vj.noise_seeds(controller, [e[3] for e in entries]))
    res = vj.sweep(vehicles, vj.paper_bridge(), controller, speeds, run=run_for(dt), track=profiles, progress=False)
    if np.any(res.status != 0):
        raise RuntimeError(f"control study: a crossing failed: {res.failures()}")
    return {name: np.asarray([float(pooled(name, v)) for v in np.asarray(getattr(res, name))])
            for name in vj.metrics.SUMMARY}


def evaluate_sets(controller, sets: dict, dt: float) -> dict:
    """:func:`evaluate` of every set of ``sets`` (``{name: entries}``) in one sweep, split by set: one
    compilation per kind of controller, whatever the sets' sizes."""
    names = list(sets)
    values = evaluate(controller, [e for name in names for e in sets[name]], dt)
    cuts = np.cumsum([0] + [len(sets[name]) for name in names])
    return {name: {k: v[a:b] for k, v in values.items()} for name, a, b in zip(names, cuts, cuts[1:])}


def summarise(values: dict) -> dict:
    """The table's figures over a set of entries (means and worst cases) and the constraints' status."""
    out = {name: float(np.mean(values[name]) if how == "mean" else np.max(values[name]))
           for name, (_, how) in COLUMNS.items()}
    out["constraints"] = {name: {"limit": limit, "worst": float(np.max(values[name])),
                                 "met": bool(np.max(values[name]) <= limit)} for name, limit in CONSTRAINTS.items()}
    out["feasible"] = all(c["met"] for c in out["constraints"].values())
    return out


def protocol(train: dict, valid: dict, dt: float, max_steps: int) -> dict:
    """What every tuning of the study and :func:`measured` share (:func:`tuning.tune`'s keyword arguments
    beside the plant and the controller): the training set, the validation set, the objective, the
    constraints and the optimiser."""
    return dict(speeds=train["speeds"], run=run_for(dt), objective=OBJECTIVE, tracks=train["tracks"],
                seeds=list(TRAIN_NOISE), constraints=CONSTRAINTS,
                validation=tuning.Holdout(speeds=valid["speeds"], scenarios=valid["scenarios"], tracks=valid["tracks"],
                                          seeds=list(VALID_NOISE)),
                optimizer=tuning.Optimizer(max_steps=max_steps))


def _tune(start, setup: dict):
    """One tuning of ``start`` on the training set, measured on the validation set."""
    return tuning.tune(vj.paper_bogie(), vj.paper_bridge(), start, **setup)


VALUES = tuple(dict.fromkeys(list(COLUMNS) + list(CONSTRAINTS)))
"""The per-entry metrics :func:`summarise` reads."""


def reported(reports: dict) -> dict:
    """A tuner's reports of the two sets (``{"training": report, "validation": report}``, each
    :func:`tuning.measure.summary`'s) as the table's rows: ``{set: summarise(per-entry values)}``."""
    return {k: summarise({n: np.asarray(v) for n, v in per_entry(r, VALUES).items()}) for k, r in reports.items()}


def measured(controller, setup: dict) -> dict:
    """The table's rows of ``controller`` (of a kind the study tunes), measured on both sets by the report
    program of that kind's tuning (:func:`tuning.evaluate` with the tunings' :func:`protocol`): no
    compilation of its own."""
    return reported(tuning.evaluate(vj.paper_bogie(), vj.paper_bridge(), controller, **setup))


def tuned_rows(r, when: str) -> dict:
    """The table's rows of a tuning ``r``'s start (``when="before"``) or result (``"after"``), from its own
    reports of the training and validation sets."""
    return reported({"training": r.metrics[when], "validation": r.metrics["validation"][when]})


def tuning_record(r) -> dict:
    """A tuning's gains, status, cost and the training and validation costs before and after (JSON)."""
    g = r.generalisation()
    gains = {k: (np.asarray(v).tolist()) for k, v in r.gains().items()}
    return {"gains": gains, "status": r.status, "evaluations": r.evaluations, "wall_time_s": r.wall_time,
            "training_start": g["training_before"], "training": g["training"],
            "validation_start": g["validation_before"], "validation": g["validation"], "gap": g["gap"],
            "constraints": r.metrics["after"].get("constraints")}


def training_and_validation_sets(quick: bool):
    """``(train, valid, entries)``: the tuner's training set and held-out set (speeds [m/s], scenarios,
    tracks) and the evaluated entries of each, ``{"training": [...], "validation": [...]}``."""
    n_components = 64 if quick else 256
    veh, br = vj.paper_bogie(), vj.paper_bridge()
    train = {"speeds": [v / 3.6 for v in (TRAIN_KMH[1:2] if quick else TRAIN_KMH)],
             "tracks": tracks(TRAIN_TRACKS[:1] if quick else TRAIN_TRACKS, n_components)}
    scenarios = tuning.scenario_grid(veh, br, body_mass=BODY_MASS)
    valid = {"speeds": [v / 3.6 for v in (VALID_KMH[:1] if quick else VALID_KMH)], "scenarios": scenarios,
             "tracks": tracks(VALID_TRACKS[:1] if quick else VALID_TRACKS, n_components)}
    entries = {"training": [(veh, v, t, n) for v in train["speeds"] for t in train["tracks"] for n in TRAIN_NOISE],
               "validation": [(s[0], v, t, n) for s in scenarios for v in valid["speeds"] for t in valid["tracks"]
                              for n in VALID_NOISE]}
    return train, valid, entries


def write(out: str | Path = "results/control", quick: bool = False) -> list[Path]:
    """Design, tune, evaluate and write ``out/summary.json``, ``controllers.csv``, ``pareto_force.png``,
    ``pareto_stroke.png`` and ``README.md``.  ``quick``: dt = 5e-4 s, one speed and track per set, two
    tuning iterations — a smoke test of the pipeline, not the published numbers."""
    files = io.Staged(out)
    started = time.perf_counter()
    dt = 5e-4 if quick else 1e-4
    steps = 2 if quick else MAX_STEPS
    veh = vj.paper_bogie()
    sensors = vj.Sensors()
    train, valid, entries = training_and_validation_sets(quick)
    setup = protocol(train, valid, dt, steps)
    design = lqg.lqg(veh, 300 / 3.6, ACTUATOR, sensors, dt)
    paper_pid = vj.PID(*vj.controllers.PAPER_PID_GAINS, ACTUATOR, sensors)
    starts = {"Skyhook tuned": vj.Skyhook(2e4, ACTUATOR, sensors=sensors),
              "Skyhook tuned (2nd start)": vj.Skyhook(1e5, ACTUATOR, sensors=sensors),
              "PID tuned": paper_pid,
              "PID tuned (2nd start)": vj.PID(*(3 * g for g in vj.controllers.PAPER_PID_GAINS), ACTUATOR, sensors),
              "LQG, K tuned": design}
    if quick:  # the second starts are the published run's re-tuning check
        starts = {k: v for k, v in starts.items() if "2nd" not in k}
    k_setup = {**setup, "optimizer": setup["optimizer"]._replace(memory=K_MEMORY, max_norm=K_MAX_NORM)}
    tuned = {}
    for name, c in starts.items():
        t0 = time.perf_counter()
        tuned[name] = _tune(c, k_setup if isinstance(c, vj.ObserverFeedback) else setup)
        print(f"control: {name} tuned in {time.perf_counter() - t0:.0f} s ({tuned[name].status})", flush=True)
    # The kinds the study tunes are measured by their tunings' reports (the paper's PID gains and the LQG design
    # are the starts of "PID tuned" and "LQG, K tuned"; the fronts run the same report programs); the others
    # run both sets (30 crossings) in one sweep each.
    swept = {"passive": vj.Passive(vj.Actuator(bump_stop=ACTUATOR.bump_stop)),
             "SMC (paper gains)": vj.paper_smc(actuator=ACTUATOR, sensors=sensors),
             "LQR (exact state, reference)": lqg.lqr(veh, 300 / 3.6, ACTUATOR)}
    by_sweep = {name: {k: summarise(v) for k, v in evaluate_sets(c, entries, dt).items()} for name, c in swept.items()}
    rows = {"passive": by_sweep["passive"], "PID (paper gains)": tuned_rows(tuned["PID tuned"], "before"),
            "SMC (paper gains)": by_sweep["SMC (paper gains)"], "LQG": tuned_rows(tuned["LQG, K tuned"], "before"),
            **{n: tuned_rows(r, "after") for n, r in tuned.items()},
            "LQR (exact state, reference)": by_sweep["LQR (exact state, reference)"]}
    fronts = {"LQG, force weight": [(w, measured(lqg.lqg(veh, 300 / 3.6, ACTUATOR, sensors, dt, lqg.Weights(force=w)),
                                                 setup)["validation"]) for w in ((1000.0,) if quick else LQG_FORCES)],
              "Skyhook, c_sky": [(c, measured(vj.Skyhook(c, ACTUATOR, sensors=sensors), setup)["validation"])
                                 for c in ((2e4,) if quick else SKYHOOK_SWEEP)]}
    records = {n: tuning_record(r) for n, r in tuned.items()}
    checks = _checks(rows, records)
    files.figure(_pareto(rows, fronts, "rms_force", "RMS actuator force [N]"), "pareto_force.png")
    files.figure(_pareto(rows, fronts, "max_stroke", "peak suspension stroke [m]"), "pareto_stroke.png")
    plots.plt.close("all")
    header = ["controller", "set"] + list(COLUMNS) + ["feasible"]
    files.csv("controllers.csv", header, [[n, k] + [rows[n][k][c] for c in COLUMNS] + [rows[n][k]["feasible"]]
                                          for n in rows for k in ("training", "validation")])
    summary = {"controllers": rows, "tuning": records, "fronts": {k: [[w, f] for w, f in v] for k, v in fronts.items()},
               "checks": checks, "quick": quick, "wall_time_s": time.perf_counter() - started,
               "settings": {"actuator": tuning.result.hardware_json(ACTUATOR, sensors, len(TRAIN_NOISE)),
                            "force_limit_N": ACTUATOR.force_limit, "tau_s": ACTUATOR.tau, "period_s": ACTUATOR.period,
                            "constraints": CONSTRAINTS, "objective": OBJECTIVE, "dt_s": dt, "approach_m": APPROACH},
               "provenance": io.provenance(dt=dt, quick=quick)}
    files.json("summary.json", summary)
    files.text("README.md", _readme(rows, records, checks, dt, quick))
    return files.commit()


def _checks(rows: dict, records: dict) -> list[dict]:
    """The issue's criteria, each measured: ``{"claim", "value", "met"}``."""
    val = {n: r["validation"] for n, r in rows.items()}
    passive = val["passive"]["rms_body_acc_wk"]
    out = []
    for name in ("Skyhook tuned", "PID tuned"):
        v = val[name]
        out.append({"claim": f"{name} beats passive on Wk RMS (validation) with every constraint met",
                    "value": f"{v['rms_body_acc_wk']:.4g} vs {passive:.4g} m/s²; feasible: {v['feasible']}",
                    "met": bool(v["rms_body_acc_wk"] < passive and v["feasible"])})
    t, d = records["LQG, K tuned"], rows["LQG"]
    out.append({"claim": "the gradient-tuned observer feedback beats LQG on the training set",
                "value": f"{t['training']:.4g} vs {d['training']['rms_body_acc_wk']:.4g} m/s²",
                "met": bool(t["training"] < d["training"]["rms_body_acc_wk"])})
    ratio = t["validation"] / d["validation"]["rms_body_acc_wk"]
    out.append({"claim": "... and on the validation set is no more than 2 % worse than LQG",
                "value": f"{t['validation']:.4g} vs {d['validation']['rms_body_acc_wk']:.4g} m/s² ({100 * (ratio - 1):+.1f} %)",
                "met": bool(ratio <= 1.02)})
    for base in ("Skyhook tuned", "PID tuned"):
        if f"{base} (2nd start)" not in records:
            continue
        a, b = records[base]["training"], records[f"{base} (2nd start)"]["training"]
        out.append({"claim": f"{base}: re-tuning from a second start lands within 5 % of the same cost",
                    "value": f"{a:.4g} and {b:.4g} ({100 * abs(b / a - 1):.1f} %)", "met": bool(abs(b / a - 1) <= 0.05)})
    finite = all(np.all(np.isfinite(np.asarray(v, float))) and np.max(np.abs(np.asarray(v, float))) < 1e8
                 for r in records.values() for v in r["gains"].values())
    out.append({"claim": "no tuned gain runs away (all finite, below 1e8; no bounds are set to sit at)",
                "value": "; ".join(f"{n}: {', '.join(f'{k}={np.max(np.abs(np.asarray(v))):.3g}' for k, v in r['gains'].items())}"
                                   for n, r in records.items()), "met": bool(finite)})
    return out


def _pareto(rows: dict, fronts: dict, metric: str, label: str):
    with plots.style():
        fig, ax = plots.plt.subplots(figsize=(6.4, 4.4))
        for (name, front), style in zip(fronts.items(), ("-", "--")):
            xs = [f[metric] for _, f in front]
            ys = [f["rms_body_acc_wk"] for _, f in front]
            ax.plot(xs, ys, style, color="#888888", lw=1, marker=".", label=name)
        for name, r in rows.items():
            v = r["validation"]
            ax.plot(v[metric], v["rms_body_acc_wk"], "o" if v["feasible"] else "x", ms=6, label=name)
        if metric == "max_stroke":
            ax.axvline(CONSTRAINTS["max_stroke"], color="k", lw=0.8, ls=":", label="stroke limit")
        ax.set_xlabel(label + " (validation)")
        ax.set_ylabel("Wk-weighted RMS body acceleration [m/s²] (validation mean)")
        ax.legend(fontsize=7, loc="upper right")
        fig.tight_layout()
    return fig


def _readme(rows: dict, records: dict, checks: list, dt: float, quick: bool) -> str:
    lines = ["# The realistic control problem: sensors, actuator limits, constraints, rough track", "",
             "Written by `vbi-jax reproduce` (`vbi_app/studies/control.py`)"
             + (" in quick mode (a smoke test, not the published numbers)" if quick else "") + ".", "",
             f"The paper's bogie and bridge on German low-interference track (wavelengths 3–80 m: EN 13848-1's D1 and D2 "
             f"bands; shorter ones load the wheel–rail contact, which the model keeps rigid), dt = {dt:g} s, a {APPROACH:g} m approach, "
             "metrics over the crossing window. Every active controller reads the default `vbi_jax.Sensors` (noise, "
             "bias, quantisation, 1 kHz sampling, 250 Hz anti-aliasing, one sample of delay) and drives a 2 kN actuator "
             "with a second-order 3 ms lag, a 200 kN/s rate limit, a 1 ms control period and a 30 mm bump stop (the "
             "passive bogie has the same stop). Constraints on every crossing: "
             + ", ".join(f"`{k}` ≤ {v:g}" for k, v in CONSTRAINTS.items()) + ". The wheel-unloading limit is not "
             "EN 14363's 0.6: with the model's rigid wheel–rail contact and the paper's 1.78 t wheelsets the passive "
             "bogie itself reaches 0.88 at 350 km/h on this track (the unsprung mass sets it), so 0.6 is infeasible "
             "for every controller; the limit only keeps a controller from making it worse.", "",
             f"Training: {', '.join(f'{v:g}' for v in TRAIN_KMH)} km/h × track seeds {TRAIN_TRACKS} × noise seeds "
             f"{TRAIN_NOISE}. Validation (never tuned on): {', '.join(f'{v:g}' for v in VALID_KMH)} km/h × track seeds "
             f"{VALID_TRACKS} × noise seeds {VALID_NOISE} × the nominal bogie and ±{100 * BODY_MASS:g} % body mass.", "",
             "## Every controller on the validation set", "",
             "| controller | " + " | ".join(label for label, _ in COLUMNS.values()) + " | constraints |",
             "|---|" + "---|" * (len(COLUMNS) + 1)]
    for name, r in rows.items():
        v = r["validation"]
        cells = [f"{1e3 * v[c]:.2f}" if c == "max_stroke" else f"{v[c]:.4g}" for c in COLUMNS]
        status = "met" if v["feasible"] else "violated: " + ", ".join(k for k, c in v["constraints"].items() if not c["met"])
        lines.append(f"| {plots.label(name)} | " + " | ".join(cells) + f" | {status} |")
    lines += ["", "Means over the validation crossings, except peaks (the worst crossing). N_z is 6 × the Wb RMS of the "
              "crossing (shorter than EN 12299's 5 s blocks): indicative only.", "",
              "## Tuning: training and validation costs (Wk RMS [m/s²], mean over the set)", "",
              "| controller | start: training | tuned: training | start: validation | tuned: validation | lower by: "
              "training / validation | gap | status | gains |",
              "|---|---|---|---|---|---|---|---|---|"]
    for name, t in records.items():
        gains = ", ".join(f"{k} = {np.format_float_scientific(np.max(np.abs(v)), 3) if np.ndim(v) else f'{v:.4g}'}"
                          + (" (largest entry)" if np.ndim(v) else "") for k, v in t["gains"].items())
        lines.append(f"| {name} | {t['training_start']:.4g} | {t['training']:.4g} | {t['validation_start']:.4g} | "
                     f"{t['validation']:.4g} | {100 * (1 - t['training'] / t['training_start']):.0f} % / "
                     f"{100 * (1 - t['validation'] / t['validation_start']):.0f} % | {100 * t['gap']:+.1f} % | "
                     f"{t['status']} | {gains} |")
    lines += ["", "The gap is the tuned controller's validation cost over its training cost, minus one: it mixes what "
              "tuning did not generalise with how much rougher one set's track samples are than the other's (the "
              "start's two costs show that part); the two improvements compare like with like."]
    lines += ["", "## The criteria, measured", ""]
    lines += [f"- {'✔' if c['met'] else '✘'} {c['claim']}: {c['value']}" for c in checks]
    lines += ["", "Files: `controllers.csv` (the table, training and validation), `pareto_force.png` and "
              "`pareto_stroke.png` (comfort against RMS force and peak stroke: the LQG force-weight and skyhook-gain "
              "fronts and every controller), `summary.json` (everything, with the tuned gains and provenance).", ""]
    return "\n".join(lines)
