"""``results/rough_track/``: the paper's controllers and tuned ones on rough track (``vbi-jax reproduce``).

At 300 km/h on the paper's bogie and bridge, with a 200 m approach (the profile fades in over its
first 100 m, the bogie settles over the next 100 m) and every metric over the crossing window:

* passive, the paper's PID and the paper's SMC (sign switching, unlimited);
* ``PID tuned (smooth)``: PID tuned on smooth track for RMS body acceleration, 1 kN actuator with a
  5 ms lag (the ``pid_1kN_lag`` case of ``results/tuning``);
* ``PID tuned (rough, Wk)``: the same actuator, tuned on ``TRAIN_SAMPLES`` German low-interference
  samples (seeds 1000…) for the ISO 2631-1 Wk-weighted RMS — what a ride engineer would tune for.

Each is evaluated on ``EVAL_SAMPLES`` independent samples (seeds 0…; none used in training) by one
vmapped sweep per controller: mean ± standard deviation and 5th–95th percentiles of the raw, Wk- and
Wb-weighted RMS body acceleration, Sperling's Wz, EN 12299's vertical term and the peak actuator force,
next to the same controller on smooth track.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

import tuning
import vbi_jax as vj
from vbi_jax import io
from vbi_jax import irregularity as ir
from vbi_jax import montecarlo as mc

from .. import plots
from .paper import SPEED

APPROACH = 200.0
"""Rigid track before the span [m] (fade-in over the first half)."""
SPECTRUM = {"spectrum": "german", "level": "low"}
EVAL_SAMPLES = 32
TRAIN_SAMPLES = 4
TRAIN_SEED = 1000
FORCE_LIMIT, TAU = 1000.0, 5e-3
TUNED_COLOURS = {"PID tuned (smooth)": "#9467bd", "PID tuned (rough, Wk)": "#ff7f0e"}
COLUMNS = ("rms_body_acc", "rms_body_acc_wk", "rms_body_acc_wb", "sperling_wz", "en12299_nz", "max_force")


def rough_run(dt: float) -> vj.Run:
    """The study's crossings: the approach and the crossing window, at ``dt`` [s]."""
    return vj.Run(dt=dt, approach=APPROACH, window="crossing")


def _controllers(veh, br, dt: float, max_steps: int, n_train: int) -> tuple[dict, dict]:
    """The five controllers, and the two tunings' summaries."""
    pid = vj.paper_pid(vj.Actuator(force_limit=FORCE_LIMIT, tau=TAU))
    optimizer = tuning.Optimizer(max_steps=max_steps)
    smooth = tuning.tune(veh, br, pid, speeds=SPEED, run=vj.Run(dt=dt), optimizer=optimizer)
    train = mc.profiles(n_samples=n_train, seed=TRAIN_SEED, **SPECTRUM)
    rough = tuning.tune(veh, br, pid, speeds=SPEED, tracks=train, run=rough_run(dt), objective="rms_body_acc_wk",
                        optimizer=optimizer)
    ctrl = {"passive": vj.Passive(), "pid": vj.paper_pid(), "smc": vj.paper_smc(),
            "PID tuned (smooth)": smooth.controller, "PID tuned (rough, Wk)": rough.controller}
    info = {name: {"gains": r.gains(), "evaluations": r.evaluations, "status": r.status,
                   "wall_time_s": r.wall_time, "cost_start": r.metrics["before"]["cost"],
                   "cost_tuned": r.metrics["after"]["cost"], "objective": r.settings.objective.describe()}
            for name, r in (("PID tuned (smooth)", smooth), ("PID tuned (rough, Wk)", rough))}
    return ctrl, info


def _figure(rows: dict):
    names = list(rows)
    with plots.style():
        fig, axes = plots.plt.subplots(1, 3, figsize=(11.0, 3.8))
        for ax, (metric, label) in zip(axes, (("rms_body_acc_wk", "Wk-weighted RMS r̈₁ [m/s²]"),
                                              ("sperling_wz", "Sperling Wz [-]"),
                                              ("max_force", "peak actuator force [N]"))):
            x = np.arange(len(names))
            rough = [rows[n]["rough"][metric] for n in names]
            mean = np.array([r["mean"] for r in rough])
            err = np.array([[r["mean"] - r["p5"] for r in rough], [r["p95"] - r["mean"] for r in rough]])
            smooth = [rows[n]["smooth"][metric] for n in names]
            ax.bar(x - 0.2, smooth, 0.4, color="#bbbbbb", label="smooth track")
            ax.bar(x + 0.2, mean, 0.4, yerr=err, capsize=3,
                   color=[TUNED_COLOURS.get(n, plots.colour(n)) for n in names],
                   label="German low, mean (p5–p95)")
            ax.set_xticks(x, [plots.label(n).replace("ASS with ", "") for n in names], rotation=30, ha="right")
            ax.set_ylabel(label)
            if metric == "rms_body_acc_wk" and max(mean) > 0:
                ax.set_yscale("log")
        axes[1].legend(loc="upper right")
        fig.suptitle(f"300 km/h, {APPROACH:g} m approach, crossing window: comfort on smooth and rough track")
        fig.tight_layout()
    return fig


def _profile_figure(profile):
    """A sample of the evaluation set and its periodogram against the target spectrum."""
    x = np.linspace(-APPROACH, 100.0, 6001)
    r, _, _ = ir.rail_profile(profile, x, fade=(-APPROACH, APPROACH / 2))
    k = np.asarray(profile.wavenumber)
    with plots.style():
        fig, (a, b) = plots.plt.subplots(1, 2, figsize=(10.0, 3.4))
        a.plot(x, 1e3 * np.asarray(r), lw=0.8)
        a.axvspan(0.0, float(vj.paper_bridge().L), color="#dddddd", label="span")
        a.set_xlabel("position ξ [m] (0: left support)")
        a.set_ylabel("rail profile r [mm]")
        a.legend(loc="lower right")
        d = k[1] - k[0]
        b.loglog(k, np.asarray(profile.amplitude) ** 2 / (2 * d), ".", ms=3, label="sample: a_k² / (2ΔΩ)")
        b.loglog(k, ir.german(k, "low"), "k-", lw=1, label="German low (target)")
        b.set_xlabel("wavenumber Ω [rad/m]")
        b.set_ylabel("one-sided PSD [m²/(rad/m)]")
        b.legend()
        fig.tight_layout()
    return fig


def write(out: str | Path = "results/rough_track", quick: bool = False) -> list[Path]:
    """Tune, evaluate and write ``out/summary.json``, ``comfort.csv``, ``comfort.png``, ``profile.png``
    and ``README.md``.  ``quick``: dt = 4e-4 s, 4 evaluation samples, 1 training sample, two tuning
    iterations — a smoke test of the pipeline, not the published numbers."""
    files = io.Staged(out)
    veh, br = vj.paper_bogie(), vj.paper_bridge()
    dt = 4e-4 if quick else 1e-4
    n_eval = 4 if quick else EVAL_SAMPLES
    started = time.perf_counter()
    ctrl, tuned = _controllers(veh, br, dt, 2 if quick else 50, 1 if quick else TRAIN_SAMPLES)
    rows = {}
    for name, c in ctrl.items():
        # the smooth crossing as one more entry of the same sweep: one compilation per controller
        ens = mc.rough_track(veh, br, c, SPEED, n_samples=n_eval, seed=0, run=rough_run(dt), progress=False,
                             smooth=True, **SPECTRUM)
        rows[name] = {"rough": ens.stats, "smooth": ens.smooth, "labels": mc.comfort_labels(ens.stats)}
        settings = ens.settings
    files.figure(_figure(rows), "comfort.png")
    files.figure(_profile_figure(ir.sample(seed=0, **SPECTRUM)), "profile.png")
    plots.plt.close("all")
    header = ["controller", "track"] + [f"{c}_{s}" for c in COLUMNS for s in ("mean", "std", "p5", "p95")]
    csv_rows = []
    for name, row in rows.items():
        csv_rows.append([name, "smooth"] + sum([[row["smooth"][c], 0.0, row["smooth"][c], row["smooth"][c]]
                                                 for c in COLUMNS], []))
        csv_rows.append([name, "german_low"] + sum([[row["rough"][c][k] for k in ("mean", "std", "p5", "p95")]
                                                     for c in COLUMNS], []))
    files.csv("comfort.csv", header, csv_rows)
    summary = {"controllers": rows, "tuning": tuned, "settings": settings, "quick": quick,
               "wall_time_s": time.perf_counter() - started,
               "provenance": io.provenance(dt=dt, speed=SPEED, approach=APPROACH, eval_samples=n_eval,
                                           train_seed=TRAIN_SEED, force_limit=FORCE_LIMIT, tau=TAU, quick=quick)}
    files.json("summary.json", summary)
    files.text("README.md", _readme(rows, tuned, settings, dt, quick, n_eval))
    return files.commit()


def _readme(rows, tuned, settings, dt, quick, n_eval) -> str:
    def ms(stats, key, fmt="{:.4g}"):
        s = stats[key]
        return f"{fmt.format(s['mean'])} ± {fmt.format(s['std'])}"

    lines = ["# Rough track: comfort of the paper's and tuned controllers", "",
             "Written by `vbi-jax reproduce` (`vbi_app/studies/rough_track.py`)" + (" in quick mode (smoke test: dt = 4e-4 s, "
                                                                            "few samples, two tuning iterations)"
                                                                            if quick else "") + ".",
             "",
             f"300 km/h, the paper's bogie and bridge, dt = {dt:g} s, a {APPROACH:g} m approach (the profile fades in "
             f"over its first {APPROACH / 2:g} m), metrics over the crossing window (front axle on the span until the "
             f"last axle leaves). Rough track: {n_eval} samples (seeds 0…{n_eval - 1}) of the German high-speed "
             f"low-interference spectrum, {settings['n_components']} cosines over wavelengths 1–80 m. Mean ± standard "
             "deviation over the samples (p5–p95 in `comfort.csv` and the figure).",
             "",
             "| controller | smooth: Wk RMS [m/s²] | rough: raw RMS [m/s²] | rough: Wk RMS [m/s²] | rough: Wb RMS [m/s²] "
             "| smooth: Wz | rough: Wz | rough: N_z (EN 12299) | rough: peak force [N] | Sperling (rough) |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for name, row in rows.items():
        r, s = row["rough"], row["smooth"]
        lines.append(f"| {plots.label(name)} | {s['rms_body_acc_wk']:.4g} | {ms(r, 'rms_body_acc')} | "
                     f"{ms(r, 'rms_body_acc_wk')} | {ms(r, 'rms_body_acc_wb')} | {s['sperling_wz']:.3g} | "
                     f"{ms(r, 'sperling_wz', '{:.3g}')} | {ms(r, 'en12299_nz', '{:.3g}')} | "
                     f"{ms(r, 'max_force', '{:.0f}')} | {row['labels']['sperling_comfort']} |")
    lines += ["", "Tuned gains (1 kN actuator, 5 ms lag):", ""]
    for name, t in tuned.items():
        gains = ", ".join(f"{k} = {v:.4g}" for k, v in t["gains"].items())
        lines.append(f"- {name}: {gains}; objective `{t['objective']}`, {t['evaluations']} evaluations, "
                     f"{t['wall_time_s']:.0f} s, {t['status']}")
    lines += ["", "Reading the scales: Sperling Wz 1 just noticeable, 2 clearly noticeable, 2.5 more pronounced but "
              "not unpleasant, 3 strong but tolerable; EN 12299 N < 1 very comfortable, 1–2 comfortable. N_z is the "
              "vertical term alone, over one block: the crossing is shorter than the standard's 5 s blocks, so it is "
              "6 × the Wb RMS of the crossing, indicative only and not the standard's 95th percentile over 5 s "
              "blocks. Sperling's index and EN 12299 are defined for the car body; "
              "the model's body is the bogie frame the paper calls the car body.",
              "", "Files: `comfort.csv` (every metric, mean / std / p5 / p95 per controller and track), `comfort.png`, "
              "`profile.png` (sample 0 with its fade-in, and the sample's per-component PSD against the target), "
              "`summary.json` (all statistics, comfort labels, tuning summaries, provenance).", ""]
    return "\n".join(lines)
