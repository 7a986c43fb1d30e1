"""How far the control and train studies' figures are from converged in the time step, and how sensitive
the tuned closed loops are to a perturbation (the evidence for ``results/README.md``, "Time steps").

    python benchmarks/time_step.py [--study control|train|both] [--dts 2.5e-5,5e-5,1e-4,2e-4,5e-4]
                                   [--no-quanta] [--no-rate-limit] [--sensitivity]

Every published controller (its gains read from ``results/<study>/summary.json``) reads its study's sensors
with the noise off (bias and quanta kept; ``--no-quanta`` drops the quanta, ``--no-rate-limit`` the
actuator's rate limit) and runs at every time step of ``--dts``: the control study on its training
entries (the paper bogie, 3 speeds × 4 tracks), the train study over five speeds on its first validation
track.  The sensor noise is drawn per time step, so with it on another time step is another realisation;
with it off what remains is the discretisation and how strongly the closed loop amplifies it.

Prints, per controller and time step, the largest relative difference of the study's figures (the
control study's table columns, the train study's per-speed figures) from the finest time step's, and the
Wk-weighted RMS's own.  ``--sensitivity`` adds, at the study's time step, the control study's Wk RMS with
each tuned controller's gains scaled by 1 + ε for ε = 1e-9 … 1e-2.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time

import jax

jax.config.update("jax_enable_x64", True)
import numpy as np  # noqa: E402

import vbi_jax as vj  # noqa: E402
from vbi_app.studies import control, train  # noqa: E402
from vbi_jax import lqg  # noqa: E402
from vbi_jax.sensors import ACCELEROMETER, DEFLECTION, Channel  # noqa: E402

TRAIN_KMH = np.array([150.0, 250.0, 300.0, 350.0, 500.0])
EPSILONS = (1e-9, 1e-6, 1e-4, 1e-3, 1e-2)


def quiet_sensors(quanta: bool) -> vj.Sensors:
    """The studies' sensors without noise (bias kept; the quanta unless ``quanta`` is false)."""
    q = 1.0 if quanta else 0.0
    return vj.Sensors(accelerometer=Channel(0.0, ACCELEROMETER.bias, q * ACCELEROMETER.quantum),
                      deflection=Channel(0.0, DEFLECTION.bias, q * DEFLECTION.quantum))


def control_controllers(dt: float, sensors, rate_limit: bool, scale: float = 1.0) -> dict:
    """The control study's passive bogie and its tuned PID, skyhook and LQG (K tuned), gains × ``scale``."""
    gains = json.load(open("results/control/summary.json"))["tuning"]
    act = control.ACTUATOR if rate_limit else dataclasses.replace(control.ACTUATOR, rate_limit=None)
    design = lqg.lqg(vj.paper_bogie(), 300 / 3.6, act, sensors, dt)
    pid = gains["PID tuned"]["gains"]
    return {"passive": vj.Passive(vj.Actuator(bump_stop=act.bump_stop)),
            "PID tuned": vj.PID(*(scale * pid[k] for k in ("kp", "ki", "kd")), act, sensors),
            "Skyhook tuned": vj.Skyhook(scale * gains["Skyhook tuned"]["gains"]["c_sky"], act, sensors=sensors),
            "LQG, K tuned": dataclasses.replace(design, K=scale * np.asarray(gains["LQG, K tuned"]["gains"]["K"]))}


def control_figures(dt: float, sensors, rate_limit: bool) -> dict:
    """``{controller: {column: value}}``: the control study's table columns over its training entries."""
    _, _, entries = control.training_and_validation_sets(False)
    out = {}
    for name, c in control_controllers(dt, sensors, rate_limit).items():
        row = control.summarise(control.evaluate(c, entries["training"], dt))
        out[name] = {k: row[k] for k in control.COLUMNS}
    return out


def train_figures(dt: float, sensors, rate_limit: bool) -> dict:
    """``{controller: {figure: (speeds,)}}``: the train study's per-speed figures at :data:`TRAIN_KMH`."""
    gains = json.load(open("results/train/summary.json"))["tuning"]
    bridge = vj.zeng2014_bridge(train.ZETA)
    out = {}
    for name in ("passive", "primary", "secondary"):
        c = train.controller(name, None if name == "passive" else gains[name]["gains"])
        if name != "passive":
            act = c.actuator if rate_limit else dataclasses.replace(c.actuator, rate_limit=None)
            c = dataclasses.replace(c, sensors=sensors, actuator=act)
        res = train.sweep(train.FORMATION, name, c, bridge, TRAIN_KMH / 3.6, dt)
        figures = {k: np.asarray([train.figure_at(res, k, i) for i in range(len(TRAIN_KMH))]) for k in train.FIELDS}
        figures["max_deck_acc"] = np.asarray(res.max_deck_acc)
        out[name] = figures
    return out


def differences(runs: dict, objective: str) -> None:
    """Print each controller's largest relative difference from the finest time step's figures."""
    finest = min(runs)
    for name in runs[finest]:
        ref = runs[finest][name]
        for dt in sorted(runs):
            if dt == finest:
                continue
            rel = {k: np.max(np.abs(v / ref[k] - 1.0)) for k, v in runs[dt][name].items() if np.all(ref[k] != 0)}
            worst = max(rel, key=rel.get)
            print(f"  {name:16s} dt = {dt:.1e} s: Wk RMS {rel[objective]:.1e}, largest {rel[worst]:.1e} ({worst})")


def sensitivity(sensors, rate_limit: bool) -> None:
    """Print the control study's Wk RMS with the tuned gains scaled by 1 + ε, at its time step."""
    dt = 1e-4
    _, _, entries = control.training_and_validation_sets(False)
    for eps in (0.0,) + EPSILONS:
        row = []
        for name, c in control_controllers(dt, sensors, rate_limit, 1.0 + eps).items():
            if name != "passive":
                row.append(f"{name} {np.mean(control.evaluate(c, entries['training'], dt)['rms_body_acc_wk']):.6f}")
        print(f"  gains × (1 + {eps:g}): " + ", ".join(row), flush=True)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--study", choices=("control", "train", "both"), default="both")
    p.add_argument("--dts", default="2.5e-5,5e-5,1e-4,2e-4,5e-4", help="time steps [s], comma-separated")
    p.add_argument("--no-quanta", action="store_true", help="sensors without quantisation")
    p.add_argument("--no-rate-limit", action="store_true", help="actuators without their rate limit")
    p.add_argument("--sensitivity", action="store_true", help="the control study's Wk RMS at gains × (1 + ε)")
    args = p.parse_args()
    dts = sorted(float(x) for x in args.dts.split(","))
    sensors = quiet_sensors(not args.no_quanta)
    rate_limit = not args.no_rate_limit
    studies = ("control", "train") if args.study == "both" else (args.study,)
    for study in studies:
        figures, objective = ((control_figures, "rms_body_acc_wk") if study == "control"
                              else (train_figures, "worst_car_wk_rms"))
        t0 = time.perf_counter()
        runs = {}
        for dt in dts:
            runs[dt] = figures(dt, sensors, rate_limit)
            print(f"{study}: dt = {dt:.1e} s done ({time.perf_counter() - t0:.0f} s)", flush=True)
        print(f"{study}: largest relative difference from dt = {dts[0]:.1e} s (sensor noise off"
              f"{', no quanta' if args.no_quanta else ''}{', no rate limit' if not rate_limit else ''})")
        differences(runs, objective)
    if args.sensitivity:
        print("control: Wk RMS over the training entries at dt = 1e-4 s, noise off")
        sensitivity(sensors, rate_limit)


if __name__ == "__main__":
    main()
