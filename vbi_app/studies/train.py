"""``results/train/``: an 8-car high-speed train over a simply supported girder (``vbi-jax reproduce``).

The train is :func:`vbi_jax.zeng2014_train` (the motor and trailer cars of Zeng et al. 2014, Table 1,
in the 4M4T formation ``TMMTTMMT``, 24.275 m cars, 32 axles, 48 body DOFs); the bridge their
32.5 m girder (f1 = 5.72 Hz) with the damping ratio EN 1991-2 Table 6.6 prescribes for a prestressed
span of 20 m or more (1 %), on :data:`N_MODES` modes (EN 1991-2 6.4.6.5: frequencies up to
max(30 Hz, 1.5 f1, f3) = f3 = 51.5 Hz; the fourth is at 91.5 Hz).  Against speed:

* the bridge: peak midspan deflection and peak deck acceleration (at L/8 … 7L/8), with the EN 1990
  Annex A2 limit of 3.5 m/s² for ballasted track marked and the resonance speeds f1·D/i;
* the passengers: each car's peak and ISO 2631-1 Wk-weighted RMS car-body acceleration over the
  crossing, for the passive train and for two active suspensions tuned by gradients through the
  whole train's rollout (PID gains shared by every actuator, :data:`FORCE_LIMIT` per actuator):
  actuators in the primary suspensions (the paper's layout, four per car) and in the secondary
  suspensions (two per car, between car body and bogies).
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

import tuning
import vbi_jax as vj
from vbi_jax import io

from .. import plots

FORMATION = vj.CRH2_FORMATION
ZETA = 0.01
N_MODES = 4
DT = 2e-4
"""[s]: the peak deck and car-body accelerations of the passive train at 250 and 350 km/h move by less
than 0.1 % from dt = 1e-4 s."""
SPEEDS_KMH = np.arange(150.0, 525.0, 5.0)
DECK_LIMIT = 3.5
"""EN 1990 Annex A2 (A2.4.4.2.1): peak deck acceleration on ballasted track [m/s²] (5 m/s² direct fastened)."""
FORCE_LIMIT = 5000.0
"""[N] per actuator."""
TUNE_SPEEDS_KMH = (250.0, 350.0)
"""The tuning's speeds: the second resonance (f1·D/2 = 250 km/h) and the design speed."""
OBJECTIVE = "rms_car_acc_wk"
STARTS = {"primary": vj.PID(2.0e4, 1.0e4, 5.0e3, vj.Actuator(force_limit=FORCE_LIMIT)),
          "secondary": vj.PID(5.0e5, 1.0e4, 2.0e5, vj.Actuator(force_limit=FORCE_LIMIT))}
NAMES = {"passive": "passive", "primary": "PID tuned, primary actuators", "secondary": "PID tuned, secondary actuators"}
COLOURS = {"passive": "#4d4d4d", "primary": "#1f77b4", "secondary": "#ff7f0e"}


def resonance_speeds(bridge, spacing: float, harmonics=(1, 2, 3)) -> list[float]:
    """``f1·D/i`` [m/s] for the first mode."""
    f1 = float(vj.natural_frequencies(bridge, 1)[0]) / (2 * np.pi)
    return [f1 * spacing / i for i in harmonics]


def crossing_run(dt: float) -> vj.Run:
    """The study's crossings: :data:`N_MODES` modes, the crossing window, at ``dt`` [s]."""
    return vj.Run(dt=dt, n_modes=N_MODES, window="crossing")


def _tune(formation: str, actuation: str, bridge, dt: float, max_steps: int, speeds_kmh):
    trn = vj.zeng2014_train(formation, actuation)
    return tuning.tune(trn, bridge, STARTS[actuation], speeds=[v / 3.6 for v in speeds_kmh], objective=OBJECTIVE,
                       run=crossing_run(dt), optimizer=tuning.Optimizer(max_steps=max_steps))


def _sweep(formation: str, actuation: str, controller, bridge, speeds, dt: float):
    trn = vj.zeng2014_train(formation, actuation)
    return vj.sweep(trn, bridge, controller, speeds, run=crossing_run(dt), progress=False)


def _figures(kmh, results: dict, bridge, formation: str):
    res_kmh = [3.6 * v for v in resonance_speeds(bridge, vj.ZENG2014_CAR_LENGTH)]
    passive = results["passive"]
    with plots.style():
        deck, (a, b) = plots.plt.subplots(1, 2, figsize=(10.5, 3.8))
        for name, res in results.items():
            a.plot(kmh, 1e3 * res.max_midspan, color=COLOURS[name], label=NAMES[name], lw=1.0)
            b.plot(kmh, res.max_deck_acc, color=COLOURS[name], label=NAMES[name], lw=1.0)
        b.axhline(DECK_LIMIT, color="#d62728", ls="--", lw=1.0, label="EN 1990 A2 limit, ballasted (3.5 m/s²)")
        for ax in (a, b):
            for i, v in enumerate(res_kmh):
                if kmh[0] <= v <= kmh[-1]:
                    ax.axvline(v, color="#999999", ls=":", lw=0.8)
                    ax.text(v, 0.99, f" f₁D/{i + 1}", fontsize=8, va="top", transform=ax.get_xaxis_transform())
            ax.set_xlabel("speed [km/h]")
        a.set_ylabel("peak midspan deflection [mm]")
        b.set_ylabel("peak deck acceleration [m/s²]")
        b.set_ylim(0.0, max(DECK_LIMIT * 1.15, float(np.max(passive.max_deck_acc)) * 1.1))
        b.legend(loc="center left")
        deck.suptitle(f"{len(formation)}-car train ({formation}) on the {bridge.L:g} m girder, ζ = {ZETA:.0%}, {N_MODES} modes")
        deck.tight_layout()

        cars, (c, d) = plots.plt.subplots(1, 2, figsize=(10.5, 3.8))
        for name, res in results.items():
            c.plot(kmh, np.max(res.max_car_acc, axis=1), color=COLOURS[name], label=NAMES[name], lw=1.0)
            d.plot(kmh, np.max(res.rms_car_acc_wk, axis=1), color=COLOURS[name], label=NAMES[name], lw=1.0)
        c.set_ylabel("peak car-body acceleration, worst car [m/s²]")
        d.set_ylabel("Wk-weighted RMS, worst car [m/s²]")
        for ax in (c, d):
            ax.set_xlabel("speed [km/h]")
            ax.set_yscale("log")
            for v in TUNE_SPEEDS_KMH:
                ax.axvline(v, color="#cccccc", lw=3, zorder=0)
        c.legend(loc="lower left")
        cars.suptitle("passenger comfort over the crossing (grey bands: the tuning speeds)")
        cars.tight_layout()
    return deck, cars


def write(out: str | Path = "results/train", quick: bool = False) -> list[Path]:
    """Tune both active suspensions, sweep the three trains over speed and write ``out/speed.csv``,
    ``deck.png``, ``cars.png``, ``summary.json`` and ``README.md``.  ``quick``: dt = 4e-4 s, a
    two-car train, three speeds and one tuning iteration at one speed — a smoke test of the pipeline,
    not the published numbers."""
    out = io.ensure_dir(out)
    bridge = vj.zeng2014_bridge(ZETA)
    formation = "MT" if quick else FORMATION
    dt = 4e-4 if quick else DT
    kmh = np.array([250.0, 350.0, 500.0]) if quick else SPEEDS_KMH
    tune_kmh = TUNE_SPEEDS_KMH[:1] if quick else TUNE_SPEEDS_KMH
    started = time.perf_counter()
    tuned, info = {}, {}
    for actuation in ("primary", "secondary"):
        r = _tune(formation, actuation, bridge, dt, 1 if quick else 15, tune_kmh)
        tuned[actuation] = r.controller
        info[actuation] = {"gains": r.gains(), "evaluations": r.evaluations, "status": r.status,
                           "wall_time_s": r.wall_time, "cost_start": r.metrics["before"]["cost"],
                           "cost_tuned": r.metrics["after"]["cost"], "objective": r.settings.objective.describe(),
                           "max_force_N": r.metrics["after"]["mean"]["max_force"]}
    speeds = kmh / 3.6
    results = {"passive": _sweep(formation, "primary", vj.Passive(), bridge, speeds, dt)}
    for actuation, controller in tuned.items():
        results[actuation] = _sweep(formation, actuation, controller, bridge, speeds, dt)
    deck, cars = _figures(kmh, results, bridge, formation)
    paths = [io.save_figure(deck, out / "deck.png"), io.save_figure(cars, out / "cars.png")]
    plots.plt.close("all")
    header = ["speed_kmh", "max_midspan_mm", "max_deck_acc_m_s2"] + [
        f"{name}_{metric}" for name in results for metric in ("worst_car_max_acc", "worst_car_wk_rms", "max_force_N")]
    rows = []
    for i, v in enumerate(kmh):
        row = [v, 1e3 * results["passive"].max_midspan[i], results["passive"].max_deck_acc[i]]
        for res in results.values():
            row += [float(np.max(res.max_car_acc[i])), float(np.max(res.rms_car_acc_wk[i])),
                    float(np.max(res.max_force[i]))]
        rows.append(row)
    paths.append(io.write_csv(out / "speed.csv", header, rows))
    summary = _summary(kmh, results, info, bridge, dt, formation, quick, time.perf_counter() - started, tune_kmh)
    paths.append(io.write_json(out / "summary.json", summary))
    paths.append(io.write_text_atomic(out / "README.md", _readme(summary)))
    return paths


def _summary(kmh, results, info, bridge, dt, formation, quick, wall, tune_kmh) -> dict:
    def worst(res, field):
        values = np.asarray(getattr(res, field))
        values = np.max(values, axis=1) if values.ndim == 2 else values
        i = int(np.argmax(values))
        return {"value": float(values[i]), "speed_kmh": float(kmh[i])}

    at = {}
    for v in tune_kmh:
        i = int(np.argmin(np.abs(kmh - v)))
        at[f"{kmh[i]:g}"] = {name: {"worst_car_wk_rms": float(np.max(res.rms_car_acc_wk[i])),
                                    "worst_car_max_acc": float(np.max(res.max_car_acc[i])),
                                    "max_force_N": float(np.max(res.max_force[i])),
                                    "max_deck_acc": float(res.max_deck_acc[i])}
                             for name, res in results.items()}
    p = results["passive"]
    return {
        "train": {"formation": formation, "car_length_m": vj.ZENG2014_CAR_LENGTH, "source": vj.ZENG2014_SOURCE,
                  "n_axles": vj.zeng2014_train(formation).n_axles},
        "bridge": {"L_m": float(bridge.L), "zeta": ZETA, "n_modes": N_MODES,
                   "frequencies_hz": [float(f) / (2 * np.pi) for f in vj.natural_frequencies(bridge, N_MODES)],
                   "resonance_speeds_kmh": [3.6 * v for v in resonance_speeds(bridge, vj.ZENG2014_CAR_LENGTH)]},
        "deck_limit_m_s2": DECK_LIMIT,
        "passive": {"max_deck_acc": worst(p, "max_deck_acc"), "max_midspan_m": worst(p, "max_midspan"),
                    "deck_acc_ratio_to_limit": float(np.max(p.max_deck_acc) / DECK_LIMIT),
                    "speeds_over_limit_kmh": [float(v) for v, a in zip(kmh, p.max_deck_acc) if a > DECK_LIMIT]},
        "comfort_worst_car": {name: {"wk_rms": worst(res, "rms_car_acc_wk"), "max_acc": worst(res, "max_car_acc")}
                              for name, res in results.items()},
        "at_tuning_speeds": at, "tuning": info, "speeds_kmh": [float(v) for v in kmh], "dt_s": dt,
        "force_limit_N": FORCE_LIMIT, "objective": OBJECTIVE, "tune_speeds_kmh": list(tune_kmh),
        "quick": quick, "wall_time_s": wall,
        "provenance": io.provenance(dt=dt, formation=formation, zeta=ZETA, n_modes=N_MODES, quick=quick),
    }


def _readme(s: dict) -> str:
    b, p = s["bridge"], s["passive"]
    n = len(s["train"]["formation"])
    lines = [f"# {'An' if n in (8, 11, 18) else 'A'} {n}-car train over a simply supported girder", "",
             "Written by `vbi-jax reproduce` (`vbi_app/studies/train.py`)" + (
                 " in quick mode (smoke test: a two-car train, dt = 4e-4 s, three speeds, one tuning iteration)"
                 if s["quick"] else "") + ".", "",
             f"Train: {s['train']['formation']} ({s['train']['n_axles']} axles), the motor (M) and trailer (T) cars of "
             f"{s['train']['source']}, coupled {s['train']['car_length_m']:.3f} m apart. Bridge: their girder on a "
             f"{b['L_m']:g} m span (f = " + ", ".join(f"{f:.2f}" for f in b["frequencies_hz"]) + " Hz), "
             f"ζ = {b['zeta']:.0%} (EN 1991-2 Table 6.6, prestressed, L ≥ 20 m), {b['n_modes']} modes, dt = "
             f"{s['dt_s']:g} s, smooth track, every metric over the crossing window. Resonance speeds f1·D/i: "
             + ", ".join(f"{v:.0f}" for v in b["resonance_speeds_kmh"]) + " km/h.", "",
             "## The bridge", "",
             f"- peak deck acceleration {p['max_deck_acc']['value']:.3g} m/s² at {p['max_deck_acc']['speed_kmh']:g} km/h "
             f"= {p['deck_acc_ratio_to_limit']:.0%} of the {s['deck_limit_m_s2']:g} m/s² limit (ballasted); "
             + ("no speed in the sweep exceeds it" if not p["speeds_over_limit_kmh"] else
                "over the limit at " + ", ".join(f"{v:g}" for v in p["speeds_over_limit_kmh"]) + " km/h"),
             f"- peak midspan deflection {1e3 * p['max_midspan_m']['value']:.3g} mm at "
             f"{p['max_midspan_m']['speed_kmh']:g} km/h", "",
             "## The passengers (worst car)", "",
             "| suspension | peak Wk RMS [m/s²] (speed) | peak acceleration [m/s²] (speed) | "
             + " | ".join(f"Wk RMS at {v} km/h" for v in s["at_tuning_speeds"]) + " | peak force [N] |",
             "|---|---|---|" + "---|" * len(s["at_tuning_speeds"]) + "---|"]
    for name, row in s["comfort_worst_car"].items():
        at = [s["at_tuning_speeds"][v][name] for v in s["at_tuning_speeds"]]
        lines.append(f"| {NAMES[name]} | {row['wk_rms']['value']:.3g} ({row['wk_rms']['speed_kmh']:g}) | "
                     f"{row['max_acc']['value']:.3g} ({row['max_acc']['speed_kmh']:g}) | "
                     + " | ".join(f"{a['worst_car_wk_rms']:.3g}" for a in at)
                     + f" | {max(a['max_force_N'] for a in at):.0f} |")
    lines += ["", f"Tuning: `{s['objective']}` (the Wk-weighted car-body acceleration of every car together) at "
              + ", ".join(f"{v:g}" for v in s["tune_speeds_kmh"]) + f" km/h, {s['force_limit_N']:g} N per actuator, "
              "L-BFGS on the log-gains through the whole train's rollout:", ""]
    for name, t in s["tuning"].items():
        gains = ", ".join(f"{k} = {v:.4g}" for k, v in t["gains"].items())
        lines.append(f"- {NAMES[name]}: {gains}; cost {t['cost_start']:.3g} → {t['cost_tuned']:.3g} m/s², "
                     f"{t['evaluations']} evaluations, {t['wall_time_s']:.0f} s, {t['status']}")
    lines += ["", "Files: `deck.png` (midspan deflection and deck acceleration against speed, limit and resonance "
              "speeds marked), `cars.png` (worst-car peak and Wk RMS car-body acceleration), `speed.csv` (every "
              "speed), `summary.json` (all of it, with provenance).", ""]
    return "\n".join(lines)
