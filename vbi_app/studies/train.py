"""``results/train/``: an 8-car high-speed train over a simply supported girder (``vbi-jax reproduce``).

The train is :func:`vbi_jax.zeng2014_train` (the motor and trailer cars of Zeng et al. 2014, Table 1,
in the 4M4T formation ``TMMTTMMT``, 24.275 m cars, 32 axles, 48 body DOFs); the bridge their
32.5 m girder (f1 = 5.72 Hz) with the damping ratio EN 1991-2 Table 6.6 prescribes for a prestressed
span of 20 m or more (1 %), on :data:`N_MODES` modes (EN 1991-2 6.4.6.5: frequencies up to
max(30 Hz, 1.5 f1, f3) = f3 = 51.5 Hz; the fourth is at 91.5 Hz).  The rail is rough: German
low-interference samples over 3–80 m wavelengths (:data:`vbi_app.studies.control.BAND`), faded in over
:data:`APPROACH` m of track before the span.  Against speed:

* the bridge: peak midspan deflection and peak deck acceleration (at L/8 … 7L/8), with the EN 1990
  Annex A2 limit of 3.5 m/s² for ballasted track marked and the resonance speeds f1·D/i;
* the passengers: each car's peak and ISO 2631-1 Wk-weighted RMS car-body acceleration over the
  crossing, for the passive train and for two active suspensions tuned by gradients through the
  whole train's rollout (PID gains shared by every actuator): actuators in the primary suspensions
  (the paper's layout, four per car) and in the secondary suspensions (two per car, between car body
  and bogies).  Each reads the default :class:`~vbi_jax.Sensors` (noisy accelerometers and deflection
  sensors sampled at 1 kHz, the absolute velocity and displacement estimated by leaky integration) and
  drives :data:`ACTUATORS` (5 kN, a second-order lag, a rate limit, a bump stop); the tuning keeps the
  stroke inside the stop and the wheel unloading within EN 14363's 0.6 (:data:`CONSTRAINTS`).

Tuned on :data:`TRAIN_TRACKS` at :data:`TUNE_SPEEDS_KMH` with noise seed :data:`TRAIN_NOISE`; validated
on :data:`VALID_TRACKS` at :data:`VALID_KMH` with :data:`VALID_NOISE`.  The speed sweep runs on the
first validation track with the validation noise: every figure against speed is held-out data.
"""

from __future__ import annotations

import dataclasses
import time
from pathlib import Path

import numpy as np

import tuning
import vbi_jax as vj
from vbi_jax import io

from .. import plots
from .control import tracks, tuning_record

FORMATION = vj.CRH2_FORMATION
ZETA = 0.01
N_MODES = 4
DT = 2e-4
"""[s]: the peak deck and car-body accelerations of the passive train at 250 and 350 km/h move by less
than 0.1 % from dt = 1e-4 s (smooth track)."""
SPEEDS_KMH = np.arange(150.0, 510.0, 10.0)
DECK_LIMIT = 3.5
"""EN 1990 Annex A2 (A2.4.4.2.1): peak deck acceleration on ballasted track [m/s²] (5 m/s² direct fastened)."""
FORCE_LIMIT = 5000.0
"""[N] per actuator."""
APPROACH = 60.0
"""[m] of rough track before the span, over which the profile fades in (the front car's)."""
N_COMPONENTS = 256
SWEEP_GROUPS = 3
"""The speed sweep's groups of entries of similar length (:func:`vbi_jax.sweep.equal_groups`): 36 speeds in
three groups of 12 run fewer padded steps than the default two of 18 (``docs/performance.md``, "Sweeps")."""
TUNE_SPEEDS_KMH = (250.0, 350.0)
"""The tuning's speeds: the second resonance (f1·D/2 = 250 km/h) and the design speed."""
VALID_KMH = (300.0,)
TRAIN_TRACKS, VALID_TRACKS = (3000,), (3001, 3002)
TRAIN_NOISE, VALID_NOISE = (0,), (100,)
SENSORS = vj.Sensors()


def _actuator(clearance: float) -> vj.Actuator:
    return vj.Actuator(force_limit=FORCE_LIMIT, tau=3e-3, period=1e-3, rate_limit=2e5, order=2,
                       bump_stop=vj.BumpStop(clearance=clearance))


ACTUATORS = {"primary": _actuator(0.03), "secondary": _actuator(0.04)}
"""5 kN, a second-order 3 ms lag, 200 kN/s, control at 1 kHz; a bump stop at 30 mm of primary stroke
(the axle-box stops) and 40 mm of secondary stroke (the bolster's)."""
UNLOADING_LIMIT = 0.6
"""EN 14363's limit on the dynamic wheel unloading ΔQ/Q."""
CONSTRAINTS = {"primary": {"max_stroke": 0.025, "max_wheel_unloading": UNLOADING_LIMIT},
               "secondary": {"max_stroke": 0.035, "max_wheel_unloading": UNLOADING_LIMIT}}
"""Peak stroke [m] 5 mm inside the bump stop, and EN 14363's limit on wheel unloading ΔQ/Q (feasible
here: the passive train's worst is about 0.3 at 350 km/h)."""
OBJECTIVE = "rms_car_acc_wk"
STARTS = {"primary": vj.PID(2.0e4, 1.0e4, 5.0e3, ACTUATORS["primary"], SENSORS),
          "secondary": vj.PID(5.0e5, 1.0e4, 2.0e5, ACTUATORS["secondary"], SENSORS)}
NAMES = {"passive": "passive", "primary": "PID tuned, primary actuators", "secondary": "PID tuned, secondary actuators"}
COLOURS = {"passive": "#4d4d4d", "primary": "#1f77b4", "secondary": "#ff7f0e"}


def resonance_speeds(bridge, spacing: float, harmonics=(1, 2, 3)) -> list[float]:
    """``f1·D/i`` [m/s] for the first mode."""
    f1 = float(vj.natural_frequencies(bridge, 1)[0]) / (2 * np.pi)
    return [f1 * spacing / i for i in harmonics]


def crossing_run(dt: float) -> vj.Run:
    """The study's crossings: :data:`N_MODES` modes, the crossing window, :data:`APPROACH`, at ``dt`` [s]."""
    return vj.Run(dt=dt, n_modes=N_MODES, window="crossing", approach=APPROACH)


def controller(name: str, gains: dict | None = None):
    """The swept controller ``name`` (``passive``, ``primary`` or ``secondary``) with ``gains`` (the
    tuned PID's ``{"kp", "ki", "kd"}``; ``None``: the start), reading the validation noise
    (:data:`VALID_NOISE`); the passive train has the primary bump stops."""
    if name == "passive":
        return vj.Passive(vj.Actuator(bump_stop=ACTUATORS["primary"].bump_stop))
    c = STARTS[name] if gains is None else dataclasses.replace(STARTS[name], **gains)
    return vj.noise_seeds(c, VALID_NOISE[:1])[0]


def sweep(formation: str, name: str, control, bridge, speeds, dt: float, n_components: int = N_COMPONENTS):
    """``control`` (:func:`controller`) on the train with ``name``'s actuation over ``speeds`` [m/s], on
    the first validation track."""
    trn = vj.zeng2014_train(formation, "primary" if name == "passive" else name)
    track = tracks(VALID_TRACKS[:1], n_components)[0]
    return vj.sweep(trn, bridge, control, speeds, run=crossing_run(dt), track=track, progress=False,
                    groups=SWEEP_GROUPS)


def _tune(formation: str, actuation: str, bridge, dt: float, max_steps: int, speeds_kmh, valid_kmh, n_components):
    trn = vj.zeng2014_train(formation, actuation)
    holdout = tuning.Holdout(speeds=[v / 3.6 for v in valid_kmh], tracks=tracks(VALID_TRACKS, n_components),
                             seeds=list(VALID_NOISE))
    return tuning.tune(trn, bridge, STARTS[actuation], speeds=[v / 3.6 for v in speeds_kmh], objective=OBJECTIVE,
                       run=crossing_run(dt), tracks=tracks(TRAIN_TRACKS, n_components), seeds=list(TRAIN_NOISE),
                       constraints=CONSTRAINTS[actuation], validation=holdout,
                       optimizer=tuning.Optimizer(max_steps=max_steps))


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


FIELDS = {"worst_car_max_acc": ("max_car_acc", 1.0), "worst_car_wk_rms": ("rms_car_acc_wk", 1.0),
          "max_force_N": ("max_force", 1.0), "max_stroke_mm": ("max_stroke", 1e3),
          "max_wheel_unloading": ("max_wheel_load", 1.0)}
"""The sweep's per-speed figures: column → (metric of :class:`vbi_jax.SweepResult`, scale), the worst
car, actuator or wheel."""


def figure_at(res, column: str, i: int) -> float:
    """Column ``column`` of :data:`FIELDS` at speed ``i`` of the sweep ``res``."""
    field, scale = FIELDS[column]
    return scale * float(np.max(np.asarray(getattr(res, field))[i]))


def write(out: str | Path = "results/train", quick: bool = False) -> list[Path]:
    """Tune both active suspensions, sweep the three trains over speed and write ``out/speed.csv``,
    ``deck.png``, ``cars.png``, ``summary.json`` and ``README.md``.  ``quick``: dt = 5e-4 s, a
    two-car train, 64-component tracks, three speeds and one tuning iteration at one speed — a smoke
    test of the pipeline, not the published numbers."""
    files = io.Staged(out)
    bridge = vj.zeng2014_bridge(ZETA)
    formation = "MT" if quick else FORMATION
    dt = 5e-4 if quick else DT
    n_components = 64 if quick else N_COMPONENTS
    kmh = np.array([250.0, 350.0, 500.0]) if quick else SPEEDS_KMH
    tune_kmh = TUNE_SPEEDS_KMH[:1] if quick else TUNE_SPEEDS_KMH
    started = time.perf_counter()
    tuned, info = {}, {}
    for actuation in ("primary", "secondary"):
        t0 = time.perf_counter()
        r = _tune(formation, actuation, bridge, dt, 1 if quick else 15, tune_kmh, VALID_KMH, n_components)
        print(f"train: {actuation} PID tuned in {time.perf_counter() - t0:.0f} s ({r.status})", flush=True)
        tuned[actuation] = controller(actuation, {k: float(v) for k, v in r.gains().items()})
        info[actuation] = {**tuning_record(r), "objective": r.settings.objective.describe()}
    speeds = kmh / 3.6
    results = {"passive": sweep(formation, "passive", controller("passive"), bridge, speeds, dt, n_components)}
    for actuation, c in tuned.items():
        results[actuation] = sweep(formation, actuation, c, bridge, speeds, dt, n_components)
    for name, res in results.items():
        if np.any(res.status != 0):
            raise RuntimeError(f"train study: a crossing of {name} failed: {res.failures()}")
    deck, cars = _figures(kmh, results, bridge, formation)
    files.figure(deck, "deck.png")
    files.figure(cars, "cars.png")
    plots.plt.close("all")
    header = ["speed_kmh", "max_midspan_mm", "max_deck_acc_m_s2"] + [f"{n}_{m}" for n in results for m in FIELDS]
    rows = []
    for i, v in enumerate(kmh):
        row = [v, 1e3 * results["passive"].max_midspan[i], results["passive"].max_deck_acc[i]]
        for res in results.values():
            row += [figure_at(res, f, i) for f in FIELDS]
        rows.append(row)
    files.csv("speed.csv", header, rows)
    summary = _summary(kmh, results, info, bridge, dt, formation, quick, time.perf_counter() - started, tune_kmh)
    files.json("summary.json", summary)
    files.text("README.md", _readme(summary))
    return files.commit()


def _summary(kmh, results, info, bridge, dt, formation, quick, wall, tune_kmh) -> dict:
    def worst(res, field):
        values = np.asarray(getattr(res, field))
        values = np.max(values, axis=1) if values.ndim == 2 else values
        i = int(np.argmax(values))
        return {"value": float(values[i]), "speed_kmh": float(kmh[i])}

    at = {}
    for v in tune_kmh:
        i = int(np.argmin(np.abs(kmh - v)))
        at[f"{kmh[i]:g}"] = {name: {**{c: figure_at(res, c, i) for c in FIELDS},
                                    "max_deck_acc": float(res.max_deck_acc[i])} for name, res in results.items()}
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
        "comfort_worst_car": {name: {"wk_rms": worst(res, "rms_car_acc_wk"), "max_acc": worst(res, "max_car_acc"),
                                     "max_stroke_m": worst(res, "max_stroke"),
                                     "max_wheel_unloading": worst(res, "max_wheel_load"),
                                     "unloading_over_limit_kmh": [
                                         float(v) for i, v in enumerate(kmh) if figure_at(res, "max_wheel_unloading", i)
                                         > UNLOADING_LIMIT]}
                              for name, res in results.items()},
        "start_gains": {a: {k: float(getattr(STARTS[a], k)) for k in ("kp", "ki", "kd")} for a in STARTS},
        "at_tuning_speeds": at, "tuning": info, "speeds_kmh": [float(v) for v in kmh], "dt_s": dt,
        "force_limit_N": FORCE_LIMIT, "objective": OBJECTIVE, "tune_speeds_kmh": list(tune_kmh),
        "valid_kmh": list(VALID_KMH), "constraints": CONSTRAINTS, "approach_m": APPROACH,
        "tracks": {"training": list(TRAIN_TRACKS), "validation": list(VALID_TRACKS), "sweep": VALID_TRACKS[0],
                   "n_components": 64 if quick else N_COMPONENTS},
        "noise_seeds": {"training": list(TRAIN_NOISE), "validation": list(VALID_NOISE)},
        "hardware": {a: tuning.result.hardware_json(ACTUATORS[a], SENSORS, len(TRAIN_NOISE)) for a in ACTUATORS},
        "quick": quick, "wall_time_s": wall,
        "provenance": io.provenance(dt=dt, formation=formation, zeta=ZETA, n_modes=N_MODES, quick=quick),
    }


def _readme(s: dict) -> str:
    b, p = s["bridge"], s["passive"]
    n = len(s["train"]["formation"])
    tr = s["tracks"]
    lines = [f"# {'An' if n in (8, 11, 18) else 'A'} {n}-car train over a simply supported girder, on rough track", "",
             "Written by `vbi-jax reproduce` (`vbi_app/studies/train.py`)" + (
                 " in quick mode (smoke test: a two-car train, dt = 5e-4 s, 64-component tracks, three speeds, one "
                 "tuning iteration)" if s["quick"] else "") + ".", "",
             f"Train: {s['train']['formation']} ({s['train']['n_axles']} axles), the motor (M) and trailer (T) cars of "
             f"{s['train']['source']}, coupled {s['train']['car_length_m']:.3f} m apart. Bridge: their girder on a "
             f"{b['L_m']:g} m span (f = " + ", ".join(f"{f:.2f}" for f in b["frequencies_hz"]) + " Hz), "
             f"ζ = {b['zeta']:.0%} (EN 1991-2 Table 6.6, prestressed, L ≥ 20 m), {b['n_modes']} modes, dt = "
             f"{s['dt_s']:g} s, every metric over the crossing window. Resonance speeds f1·D/i: "
             + ", ".join(f"{v:.0f}" for v in b["resonance_speeds_kmh"]) + " km/h.", "",
             f"Rail: German low-interference samples ({tr['n_components']} components, wavelengths 3–80 m), faded in "
             f"over {s['approach_m']:g} m before the span. The active suspensions read the default sensors (noisy "
             "accelerometers and deflection sensors sampled at 1 kHz behind a 250 Hz anti-aliasing filter; absolute "
             f"velocity and displacement from leaky integration) and drive {s['force_limit_N']:g} N actuators with a "
             "second-order 3 ms lag, 200 kN/s and a bump stop (30 mm primary, 40 mm secondary); the passive train "
             "has the primary bump stops. Every figure against speed is on a held-out track "
             f"(seed {tr['sweep']}) with held-out sensor noise (seed {s['noise_seeds']['validation'][0]}).", "",
             "## The bridge", "",
             f"- peak deck acceleration {p['max_deck_acc']['value']:.3g} m/s² at {p['max_deck_acc']['speed_kmh']:g} km/h "
             f"= {p['deck_acc_ratio_to_limit']:.0%} of the {s['deck_limit_m_s2']:g} m/s² limit (ballasted); "
             + ("no speed in the sweep exceeds it" if not p["speeds_over_limit_kmh"] else
                "over the limit at " + ", ".join(f"{v:g}" for v in p["speeds_over_limit_kmh"]) + " km/h"),
             f"- peak midspan deflection {1e3 * p['max_midspan_m']['value']:.3g} mm at "
             f"{p['max_midspan_m']['speed_kmh']:g} km/h", "",
             "## The passengers and the suspensions (worst car, actuator or wheel)", "",
             "| suspension | peak Wk RMS [m/s²] (speed) | peak acceleration [m/s²] (speed) | "
             + " | ".join(f"Wk RMS at {v} km/h" for v in s["at_tuning_speeds"])
             + " | peak stroke [mm] | peak ΔQ/Q | peak force [N] |",
             "|---|---|---|" + "---|" * len(s["at_tuning_speeds"]) + "---|---|---|"]
    for name, row in s["comfort_worst_car"].items():
        at = [s["at_tuning_speeds"][v][name] for v in s["at_tuning_speeds"]]
        lines.append(f"| {NAMES[name]} | {row['wk_rms']['value']:.3g} ({row['wk_rms']['speed_kmh']:g}) | "
                     f"{row['max_acc']['value']:.3g} ({row['max_acc']['speed_kmh']:g}) | "
                     + " | ".join(f"{a['worst_car_wk_rms']:.3g}" for a in at)
                     + f" | {1e3 * row['max_stroke_m']['value']:.3g} | {row['max_wheel_unloading']['value']:.3g} | "
                     f"{max(a['max_force_N'] for a in at):.0f} |")
    over = [f"{NAMES[name]} at " + ", ".join(f"{v:g}" for v in row["unloading_over_limit_kmh"]) + " km/h"
            for name, row in s["comfort_worst_car"].items() if row["unloading_over_limit_kmh"]]
    if over:
        lines += ["", f"Wheel unloading ΔQ/Q above EN 14363's {UNLOADING_LIMIT:g}: " + "; ".join(over)
                  + " (outside the tuning speeds: the constraint holds on the training set)."]
    lines += ["", f"Tuning: `{s['objective']}` (the Wk-weighted car-body acceleration of every car together), L-BFGS on "
              "the log-gains through the whole train's rollout, the constraints by the augmented Lagrangian "
              "(peak stroke 5 mm inside the stop, ΔQ/Q ≤ 0.6, EN 14363). Training set: "
              + ", ".join(f"{v:g}" for v in s["tune_speeds_kmh"]) + f" km/h × track {tr['training']} × noise "
              f"{s['noise_seeds']['training']}; validation set (never tuned on): "
              + ", ".join(f"{v:g}" for v in s["valid_kmh"]) + f" km/h × tracks {tr['validation']} × noise "
              f"{s['noise_seeds']['validation']}.", "",
              "| suspension | kp [N/m] | ki [N/(m·s)] | kd [N·s/m] | training: start → tuned [m/s²] | "
              "validation: start → tuned [m/s²] | gap | constraints | evaluations, time |",
              "|---|---|---|---|---|---|---|---|---|"]
    for name, t in s["tuning"].items():
        g = t["gains"]
        cons = t.get("constraints") or {}
        status = ", ".join(f"{k} {c['value']:.3g} / {c['limit']:g} "
                           f"({'binds' if c['binding'] else 'met' if c['satisfied'] else 'VIOLATED'})"
                           for k, c in cons.items()) or "–"
        lines.append(f"| {NAMES[name]} | {g['kp']:.4g} | {g['ki']:.4g} | {g['kd']:.4g} | {t['training_start']:.4g} → "
                     f"{t['training']:.4g} | {t['validation_start']:.4g} → {t['validation']:.4g} | {t['gap']:+.1%} | "
                     f"{status} | {t['evaluations']}, {t['wall_time_s']:.0f} s ({t['status']}) |")
    for name, t in s["tuning"].items():
        start = s["start_gains"][name]
        faded = [k for k, v in t["gains"].items() if v < 1e-3 * start[k]]
        if faded:
            was = ", ".join(f"{k} {start[k]:.3g}" for k in faded)
            skyhook = ("kd" not in faded and "kp" in faded) * (
                ": the tuned controller is a damper on the estimated absolute velocity (skyhook); the displacement "
                "that leaky double integration estimates does not help it")
            lines += ["", f"{NAMES[name]}: {', '.join(faded)} fell by over three decades from the start ({was}), the "
                          f"cost being flat in {'them' if len(faded) > 1 else 'it'} there{skyhook}."]
    lines += ["", "Files: `deck.png` (midspan deflection and deck acceleration against speed, limit and resonance "
              "speeds marked), `cars.png` (worst-car peak and Wk RMS car-body acceleration), `speed.csv` (every "
              "speed, with each suspension's peak stroke and wheel unloading), `summary.json` (all of it, with "
              "provenance).", ""]
    return "\n".join(lines)
