"""``results/tuning/``: the paper's gains against tuned gains (``vbi-jax reproduce``).

Cases at 300 km/h on the paper's bogie and bridge (RMS body acceleration over the whole
record, the paper's metric):

* ``pid_paper_limit``: PID from the paper's gains, limited to the peak force those gains
  themselves need (measured here, ~343 N over both actuators) — better comfort for the same actuator;
* ``pid_1kN``, ``skyhook_1kN``: a 1 kN actuator; ``pid_1kN_lag``: the same with a 5 ms
  first-order actuator lag (the near-rigid hold of the lag-free optimum is no longer available);
* ``smc_1kN`` (``tanh`` boundary, the controller's model exact) and ``smc_1kN_model_error``
  (its model's suspension stiffness and damping 20 % high, so the switching term has work to do);
* ``pid_robust``: PID over a set of speeds from the paper's sweep (the crossing window),
  starting from ``pid_paper_limit``'s gains, against those single-speed gains;
* ``pareto``: the comfort-versus-force front of tuned PID over six force limits, with the
  paper's PID and SMC points.
"""

from __future__ import annotations

import dataclasses
import time
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

import tuning
import vbi_jax as vj
from vbi_jax import io
from vbi_jax.controllers import PAPER_PID_GAINS

from .. import plots
from . import tuning_report as report
from .paper import PAPER_SWEEP_KMH, SPEED

PARETO_LIMITS = (50.0, 100.0, 200.0, 400.0, 800.0, 1600.0)
ROBUST_KMH = tuple(np.arange(PAPER_SWEEP_KMH[0], PAPER_SWEEP_KMH[1] + 1e-9, 4 * PAPER_SWEEP_KMH[2]).round(1))
"""Every fourth speed of the paper's 3.6 km/h sweep (36 speeds): the robust case's set."""
QUICK_CASES = ("pid_paper_limit", "smc_1kN_model_error", "pid_robust")
"""The cases quick mode runs: PID at one speed, SMC, PID over speeds (the others take the same
code path with other limits, lag or start)."""


class Case(NamedTuple):
    """One tuning case: its ``name``, the ``controller`` it starts from with the actuator it is tuned
    for (``None``: the tuned controller of ``pid_paper_limit``, with that case's actuator), a ``note``,
    the speeds [km/h] (``None``: 300 km/h) and the window."""

    name: str
    controller: Any
    note: str
    speeds_kmh: tuple | None = None
    window: str = "record"


def cases(paper_limit: float, quick: bool = False) -> list[Case]:
    """The cases of :func:`write` in order; ``paper_limit`` [N] is the paper gains' own peak force."""
    def behind(controller, force_limit, tau=0.0):
        return dataclasses.replace(controller, actuator=vj.Actuator(force_limit=force_limit, tau=tau))

    veh = vj.paper_bogie()
    wrong = dataclasses.replace(veh, k=veh.k * 1.2, c=veh.c * 1.2)
    kmh = (150.0, 350.0) if quick else ROBUST_KMH
    return [
        Case("pid_paper_limit", behind(vj.paper_pid(), paper_limit), "same peak force as the paper's gains"),
        Case("pid_1kN", behind(vj.paper_pid(), 1000.0), "1 kN actuator"),
        Case("pid_1kN_lag", behind(vj.paper_pid(), 1000.0, 5e-3), "1 kN actuator with a 5 ms first-order lag"),
        Case("smc_1kN", behind(vj.paper_smc(boundary="tanh"), 1000.0), "1 kN actuator, tanh boundary layer, exact model"),
        Case("smc_1kN_model_error", behind(vj.paper_smc(boundary="tanh", model=wrong), 1000.0),
             "1 kN, tanh, the controller's model has the suspension k and c 20 % high"),
        Case("skyhook_1kN", behind(vj.Skyhook(c_sky=PAPER_PID_GAINS[2]), 1000.0),
             "1 kN actuator, starts from c_sky = paper Kd"),
        Case("pid_robust", None, f"{len(kmh)} speeds {kmh[0]:g}-{kmh[-1]:g} km/h, crossing window, from "
             "pid_paper_limit's gains", tuple(kmh), "crossing"),
    ]


def _row(name, result, note: str) -> dict:
    b, a = result.metrics["before"], result.metrics["after"]
    s = result.settings.to_json()
    return {"case": name, "controller": type(result.controller).__name__,
            "force_limit_N": s["force_limit_N"], "tau_s": s["tau_s"],
            "speeds": len(s["speeds_m_s"]), "window": s["window"],
            "start": report.gains_text(result.start, s["gains"]),
            "tuned": report.gains_text(result.controller, s["gains"]),
            "cost_start": b["cost"], "cost_tuned": a["cost"],
            "improvement_pct": 100 * (1 - a["cost"] / b["cost"]),
            "max_force_start_N": b["mean"]["max_force"], "max_force_tuned_N": a["mean"]["max_force"],
            "evaluations": result.evaluations, "rollouts": result.rollouts, "wall_time_s": result.wall_time,
            "status": result.status, "note": note}


def write(out: str | Path = "results/tuning", quick: bool = False) -> list[Path]:
    """Run the cases above and write them to ``out`` (one folder per case, ``pareto.png``,
    ``summary.json``, ``README.md``).  ``quick``: dt = 4e-4 s, two iterations, only the cases in
    ``QUICK_CASES``, two robust speeds and two Pareto limits — a smoke test of the pipeline (one
    case per controller kind and per problem shape), not the published numbers."""
    out = Path(out)
    files = io.Staged(out)
    veh, br = vj.paper_bogie(), vj.paper_bridge()
    dt = 4e-4 if quick else 1e-4
    optimizer = tuning.Optimizer(max_steps=2 if quick else 50)
    started = time.perf_counter()
    paper_run = vj.summary(vj.simulate(veh, br, vj.paper_pid(), speed=SPEED, run=vj.Run(dt=dt)))
    smc_run = vj.summary(vj.simulate(veh, br, vj.paper_smc(), speed=SPEED, run=vj.Run(dt=dt)))
    paper_limit = max(paper_run["max_force"])
    rows, tuned = [], {}
    for case in cases(paper_limit, quick):
        if quick and case.name not in QUICK_CASES:
            continue
        controller = case.controller or tuned["pid_paper_limit"]
        speeds = SPEED if case.speeds_kmh is None else np.asarray(case.speeds_kmh) / 3.6
        r = tuning.tune(veh, br, controller, speeds=speeds, run=vj.Run(dt=dt, window=case.window), optimizer=optimizer)
        files.include(report.tune_set(r, out / case.name, veh, br, label=f"tuned ({case.name})",
                                      reference=vj.paper_pid() if not isinstance(controller, vj.PID) else None), case.name)
        rows.append(_row(case.name, r, case.note))
        tuned[case.name] = r.controller

    limits = PARETO_LIMITS[1::3] if quick else PARETO_LIMITS
    front = tuning.pareto(veh, br, vj.paper_pid(), speeds=SPEED, force_limits=limits, run=vj.Run(dt=dt),
                          optimizer=optimizer)
    ref = {"paper PID (unlimited)": (paper_limit, paper_run["rms_body_acc"], plots.colour("passive")),
           "paper SMC, sign (unlimited)": (max(smc_run["max_force"]), smc_run["rms_body_acc"], plots.colour("smc"))}
    files.figure(report.pareto_figure(front, ref, "Tuned PID at 300 km/h: RMS body acceleration against peak "
                                                  "actuator force"), "pareto.png")
    plots.plt.close("all")
    summary = {"cases": rows, "pareto": front.to_json(), "paper_pid_max_force_N": paper_limit,
               "reference_points": {k: list(v[:2]) for k, v in ref.items()},
               "wall_time_s": time.perf_counter() - started,
               "provenance": io.provenance(dt=dt, speed=SPEED, quick=quick, pid_gains=PAPER_PID_GAINS)}
    files.json("summary.json", summary)
    files.text("README.md", _readme(rows, front, ref, dt, quick))
    return files.commit()


def _readme(rows, front, ref, dt, quick) -> str:
    lines = ["# Paper gains against tuned gains", "",
             "Generated by `vbi-jax reproduce` (`vbi_app.studies.tuning_cases`); do not edit."
             + (" **Quick mode: smoke-test numbers (dt = 4e-4 s, two iterations).**" if quick else ""), "",
             f"The paper's bogie and bridge at 300 km/h unless stated, dt = {dt:g} s (control at 1/dt), "
             "4 modes. Cost: RMS body acceleration r̈₁ over the whole record (crossing + 1 s), the paper's "
             "comfort metric; for the robust case the mean over its speeds of the RMS over each crossing. "
             "Gains are tuned by L-BFGS (optax, zoom line search) on the log-gains, through the "
             "differentiable rollout; the force limit is enforced in the plant by saturation. "
             "'Evaluations' counts cost-and-gradient evaluations (per speed, one forward-mode rollout "
             "carrying a tangent per gain, or a forward and a reverse rollout: `settings.gradient` in each "
             "case's tune.json; runs written before that field existed used reverse mode).", "",
             "| case | limit | start gains | tuned gains | cost start → tuned [m/s²] | peak force start → tuned | "
             "evaluations | time |", "|---|---|---|---|---|---|---|---|"]
    for r in rows:
        lim = "none" if r["force_limit_N"] is None else f"{r['force_limit_N']:.0f} N"
        if r["tau_s"]:
            lim += f", τ = {r['tau_s'] * 1e3:g} ms"
        lines.append(f"| {r['case']} ({r['note']}) | {lim} | {r['start']} | {r['tuned']} | "
                     f"{r['cost_start']:.4g} → {r['cost_tuned']:.4g} ({r['improvement_pct']:.1f} % lower) | "
                     f"{r['max_force_start_N']:.0f} → {r['max_force_tuned_N']:.0f} N | {r['evaluations']} | "
                     f"{r['wall_time_s']:.0f} s |")
    lines += ["", "## Comfort against force (`pareto.png`)", "",
              "| force limit [N] | " + " | ".join(front.gains) + " | RMS body acceleration [m/s²] | peak force [N] |",
              "|---" * (3 + len(front.gains)) + "|"]
    for i, lim in enumerate(front.force_limits):
        g = " | ".join(f"{float(np.asarray(front.gains[n][i]).ravel()[0]):.4g}" for n in front.gains)
        lines.append(f"| {lim:g} | {g} | {front.rms_body_acc[i]:.4g} | {front.max_force[i]:.0f} |")
    lines += ["", "Reference points: " + "; ".join(f"{k}: peak force {v[0]:.0f} N, RMS {v[1]:.4g} m/s²"
                                                  for k, v in ref.items()) + ".", "",
              "## Reading the numbers", "",
              "* With no lag and control at 1/dt, a limit above the passive suspension's dynamic force "
              "(~700 N here) lets the optimum hold the body almost rigidly (very large Kd); the 5 ms-lag case "
              "shows what a realistic actuator leaves. The tuned gains are only as physical as the actuator "
              "model they were tuned against.",
              "* SMC with MODEL.md's exact equivalent control cancels the suspension force; tuning then "
              "drives α and k towards zero and the residual acceleration is numerical: the number says "
              "the model is exact, not that such a controller exists. With a 20 % error in the controller's "
              "suspension model the switching gain and the surface slope matter, and the tuned values are "
              "meaningful.",
              "* Robust tuning starts from the single-speed gains, so its 'start' column is those gains "
              "evaluated over the speed set: the improvement is what robustness buys over the speed range.",
              "* Skyhook and lag-free PID with a 1 kN limit: near c_sky (or Kd) ≈ 1.3–1.5·10⁷ N·s/m the sampled loop "
              "approaches instability and the cost has a cliff, with a local minimum on either side of it "
              "(~4.3·10⁻⁴ m/s² below, ~1.4·10⁻² m/s² above). Which one L-BFGS ends in depends on the first line "
              "search, i.e. on rounding: these optima are artefacts of the ideal plant, not designs.", ""]
    return "\n".join(lines)
