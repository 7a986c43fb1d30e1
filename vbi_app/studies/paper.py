"""The paper's Section 3 (v = 300 km/h, Table 1, 4 modes) into ``results/paper/`` (``vbi-jax reproduce``).

Writes ``fig03_mode_shapes.png``, ``fig07_body_response.png``, ``fig08_midspan.png``,
``fig09_control_forces.png``, ``fig10_speed_body.png``, ``fig11_speed_midspan.png`` (the
28.8–540 km/h sweep), ``table2.csv``, ``table3.csv``, ``sweep.csv``, ``summary.json`` and a
``README.md`` comparing every number the paper states with ours.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from vbi_jax import Run, crossing_window, io
from vbi_jax.bridge import critical_speeds, mode_shapes, natural_frequencies
from vbi_jax.controllers import PAPER_PID_GAINS, SMC, Passive, paper_pid, paper_smc
from vbi_jax.metrics import peak, rms, summary
from vbi_jax.params import paper_bogie, paper_bridge
from vbi_jax.simulate import simulate
from vbi_jax.sweep import sweep

from .. import plots

SPEED = 300 / 3.6
"""The paper's speed [m/s]."""

PAPER = {
    "passive": dict(max_body_disp=8.75e-3, t_max_body_disp=0.69, max_body_acc=0.466, t_max_body_acc=0.72,
                    max_midspan=11.15e-3, t_max_midspan=0.80, rms_body_disp=4.79e-3, rms_body_acc=0.14231),
    "pid": dict(max_body_disp=4.35e-3, t_max_body_disp=0.68, max_body_acc=0.193, t_max_body_acc=0.72,
                max_midspan=11.11e-3, max_force=332.0, t_max_force=0.53, rms_body_disp=2.84e-3,
                rms_body_acc=0.03858),
    "smc": dict(max_body_disp=0.625e-3, t_max_body_disp=0.66, max_body_acc=0.056, t_max_body_acc=0.72,
                max_midspan=11.05e-3, max_force=616.0, t_max_force=0.51, rms_body_disp=0.23e-3,
                rms_body_acc=0.00447),
}
"""Every number of the paper's Section 3 and Table 3 (SI units)."""

PAPER_SWEEP = dict(passive_disp=(0.015, 133.2), pid_disp=(0.0102, 111.4), passive_acc=(0.466, 295.2),
                   midspan_kmh=(40.0, 149.0), low_speed_kmh=40.0)
"""The paper's Figs. 10–11 as stated in its text: (peak [SI], speed [km/h])."""

PAPER_SWEEP_KMH = (28.8, 540.0, 3.6)

PAPER_TABLE2 = dict(omega=[3.68, 14.72, 33.11, 58.87, 91.98], hz=[0.59, 2.34, 5.27, 9.37, 14.64],
                    critical_kmh=[33.12, 132.48, 297.99, 529.83, 827.82])

CASES = ("passive", "pid", "smc")


def controllers() -> dict[str, Any]:
    """The three cases of the paper with the reproduction's gains."""
    return {"passive": Passive(), "pid": paper_pid(), "smc": paper_smc()}


def run_cases(dt: float = 1e-4, n_modes: int = 4) -> dict[str, Any]:
    """Trajectories of the three cases at 300 km/h."""
    veh, br = paper_bogie(), paper_bridge()
    run = Run(dt=dt, n_modes=n_modes)
    return {name: simulate(veh, br, c, speed=SPEED, run=run) for name, c in controllers().items()}


def search_smc_gains(alphas=(5.0, 10.0, 20.0, 40.0), ks=tuple(np.linspace(10.0, 150.0, 15)), dt: float = 1e-4,
                     boundary: str = "sign") -> dict[str, Any]:
    """Grid search for SMC (α, k) landing near the paper's SMC response.

    The score is the sum of squared log-ratios of our peak body acceleration and
    peak |U1| to the paper's (0.056 m/s², 616 N).  The body displacement is not
    in the score: with MODEL.md's equivalent control, which cancels the
    suspension force exactly, it stays at micrometres for every (α, k), far from
    the paper's 0.625 mm (see ``results/paper/README.md``).  One vmapped batch.
    """
    veh, br = paper_bogie(), paper_bridge()
    duration = float((br.L + float(veh.spread)) / SPEED + 1.0)
    A, K = np.meshgrid(np.asarray(alphas, float), np.asarray(ks, float), indexing="ij")

    def peaks(alpha, k):
        tr = simulate(veh, br, SMC(alpha=alpha, k=k, boundary=boundary), speed=SPEED,
                      run=Run(dt=dt, duration=duration))
        return peak(tr.body_acc, tr.t)[0], peak(tr.force, tr.t)[0][0], peak(tr.body_disp, tr.t)[0]

    acc, force, disp = jax.jit(jax.vmap(peaks))(jnp.asarray(A.ravel()), jnp.asarray(K.ravel()))
    acc, force, disp = (np.asarray(a).reshape(A.shape) for a in (acc, force, disp))
    score = np.log(acc / PAPER["smc"]["max_body_acc"]) ** 2 + np.log(force / PAPER["smc"]["max_force"]) ** 2
    i = np.unravel_index(np.argmin(score), score.shape)
    return dict(alpha=float(A[i]), k=float(K[i]), score=float(score[i]), max_body_acc=float(acc[i]),
                max_force=float(force[i]), max_body_disp=float(disp[i]), grid_alpha=A.tolist(), grid_k=K.tolist(),
                grid_score=score.tolist(), boundary=boundary)


def run_speed_sweeps(dt: float = 1e-4, step_kmh: float = 3.6, groups: int = 4) -> dict[str, Any]:
    """The paper's speed sweep (28.8–540 km/h) for the three cases."""
    lo, hi, _ = PAPER_SWEEP_KMH
    kmh = np.arange(lo, hi + 1e-9, step_kmh)
    veh, br = paper_bogie(), paper_bridge()
    return {name: sweep(veh, br, c, kmh / 3.6, run=Run(dt=dt), groups=groups) for name, c in controllers().items()}


def local_maxima(kmh, values, lo, hi):
    """(value, speed) of the largest local maximum of ``values`` with ``lo <= speed <= hi``, or None."""
    i = np.arange(1, len(values) - 1)
    ok = (values[i] > values[i - 1]) & (values[i] >= values[i + 1]) & (kmh[i] >= lo) & (kmh[i] <= hi)
    if not ok.any():
        return None
    j = i[ok][np.argmax(values[i][ok])]
    return float(values[j]), float(kmh[j])


def sweep_comparison(sweeps) -> list[dict]:
    """Rows (quantity, paper value and speed, ours) for Figs. 10–11."""
    kmh = np.asarray(sweeps["passive"].speed) * 3.6
    rows = []

    def add(q, paper, r):
        rows.append(dict(quantity=q, paper_value=paper[0], paper_kmh=paper[1], ours_value=r[0], ours_kmh=r[1]))

    p, pid = sweeps["passive"], sweeps["pid"]
    i, j, a = int(np.argmax(p.max_body_disp)), int(np.argmax(pid.max_body_disp)), int(np.argmax(p.max_body_acc))
    add("max body displacement, passive [m]", PAPER_SWEEP["passive_disp"], (float(p.max_body_disp[i]), kmh[i]))
    add("max body displacement, PID [m]", PAPER_SWEEP["pid_disp"], (float(pid.max_body_disp[j]), kmh[j]))
    add("max body acceleration, passive [m/s²]", PAPER_SWEEP["passive_acc"], (float(p.max_body_acc[a]), kmh[a]))
    for name, res in (("passive", p), ("PID", pid)):
        low = local_maxima(kmh, np.asarray(res.max_body_disp), 28.8, 80.0)
        if low:
            add(f"low-speed local peak of body displacement, {name} [m]", (float("nan"), 40.0), low)
    for target, (lo, hi) in zip(PAPER_SWEEP["midspan_kmh"], ((28.8, 80.0), (100.0, 200.0))):
        m = local_maxima(kmh, np.asarray(p.max_midspan), lo, hi)
        if m:
            add("local peak of midspan deflection, passive [m]", (float("nan"), target), m)
    return rows


def _fig_speed(sweeps, quantities, title, bridge, spread):
    cs = critical_speeds(bridge, spread, n_modes=5, n_harmonics=2)
    res = np.asarray(cs.resonance).ravel() * 3.6
    return plots.speed_figure(sweeps, quantities=quantities, title=title, paper_kmh=np.asarray(cs.paper) * 3.6,
                              resonance_kmh=res[res >= 28.8])


def _rel(ours: float, paper: float) -> str:
    return f"{100 * (ours - paper) / paper:+.1f} %"


def _fig_mode_shapes(bridge, n: int = 5):
    x = np.linspace(0.0, bridge.L, 601)
    phi = np.asarray(mode_shapes(bridge, n, x).phi)
    omega = np.asarray(natural_frequencies(bridge, n))
    with plots.style():
        fig, ax = plots.plt.subplots(figsize=(7.0, 3.4))
        for i in range(n):
            ax.plot(x, phi[:, i], label=f"mode {i + 1}: ω = {omega[i]:.2f} rad/s")
        ax.set_xlabel("position along the span x [m]")
        ax.set_ylabel("mode shape φᵢ(x) [–]")
        ax.set_title("Mode shapes of the simply supported beam (paper Fig. 3)")
        ax.legend(loc="upper right", ncols=2)
        fig.tight_layout()
    return fig


def _fig_body(trajs):
    return plots.time_figure(trajs, ("body_disp", "body_acc"), "Bogie body response at 300 km/h (paper Fig. 7)",
                             legend_loc="lower left")


def _fig_midspan(trajs):
    return plots.time_figure(trajs, ("midspan",), "Bridge midspan deflection at 300 km/h (paper Fig. 8)",
                             legend_loc="lower left")


def _fig_forces(trajs):
    return plots.time_figure({name: trajs[name] for name in ("pid", "smc")}, ("force_1", "force_2"),
                             "Control forces at 300 km/h (paper Fig. 9)", legend_loc="lower left")


def _readme(ours: dict, table3_rows: list, smc_note: str, dt: float, sweep_rows: list | None = None,
            sweep_dt: float | None = None) -> str:
    P = PAPER
    mid_err = max(abs(ours[c]["max_midspan"] / P[c]["max_midspan"] - 1) for c in CASES) * 100
    body_err = max([abs(ours[c][q] / P[c][q] - 1) for c in ("passive", "pid") for q in ("max_body_disp", "max_body_acc")]
                   + [abs(ours["pid"]["max_force"][0] / P["pid"]["max_force"] - 1)]) * 100
    time_err = max(abs(ours[c]["t_" + q] - P[c]["t_" + q]) for c in ("passive", "pid")
                   for q in ("max_body_disp", "max_body_acc"))
    lines = [
        "# The paper reproduced (v = 300 km/h, Table 1, 4 modes)",
        "",
        f"Generated by `vbi-jax reproduce` (RK4, dt = {dt:g} s, zero-order-hold control, the MODEL.md "
        "formulation). Every number the paper states in Section 3 beside ours; relative difference "
        "= (ours − paper)/paper.",
        "",
        "| quantity | case | paper | vbi-jax | difference |",
        "|---|---|---|---|---|",
    ]

    def row(q, case, p, o, unit, scale=1.0, fmt="{:.4g}"):
        lines.append(f"| {q} | {case} | {fmt.format(p * scale)} {unit} | {fmt.format(o * scale)} {unit} | "
                     f"{_rel(o, p)} |")

    def trow(q, case, p, o):
        lines.append(f"| {q} | {case} | {p:.2f} s | {o:.3f} s | {o - p:+.3f} s |")

    for case in CASES:
        s, p = ours[case], P[case]
        lab = plots.label(case)
        row("max body displacement", lab, p["max_body_disp"], s["max_body_disp"], "mm", 1e3)
        trow("  at time", lab, p["t_max_body_disp"], s["t_max_body_disp"])
        row("max body acceleration", lab, p["max_body_acc"], s["max_body_acc"], "m/s²")
        trow("  at time", lab, p["t_max_body_acc"], s["t_max_body_acc"])
        row("max midspan deflection", lab, p["max_midspan"], s["max_midspan"], "mm", 1e3)
        if "t_max_midspan" in p:
            trow("  at time", lab, p["t_max_midspan"], s["t_max_midspan"])
        if "max_force" in p:
            row("max control force U₁", lab, p["max_force"], s["max_force"][0], "N")
            trow("  at time", lab, p["t_max_force"], s["t_max_force"][0])
    lines += ["", "## Table 3 (RMS values)", "",
              "The paper does not say over which window its RMS values are taken; ours are given over two "
              "windows. Relative improvements follow the paper: PID against passive, SMC against PID.", "",
              "| case | window | RMS body displacement (paper) | ours | RMS body acceleration (paper) | ours |",
              "|---|---|---|---|---|---|"]
    for r in table3_rows:
        p = P[r["case"]]
        lines.append(f"| {plots.label(r['case'])} | {r['window']} | {p['rms_body_disp'] * 1e3:.3g} mm | "
                     f"{r['rms_body_disp'] * 1e3:.3g} mm ({_rel(r['rms_body_disp'], p['rms_body_disp'])}) | "
                     f"{p['rms_body_acc']:.4g} m/s² | {r['rms_body_acc']:.4g} m/s² "
                     f"({_rel(r['rms_body_acc'], p['rms_body_acc'])}) |")
    if sweep_rows:
        lines += ["", "## Speed sweep (Figs. 10–11)", "",
                  f"28.8–540 km/h in 3.6 km/h steps (`fig10_speed_body.png`, `fig11_speed_midspan.png`; dt = "
                  f"{sweep_dt:g} s). The paper states peaks and speeds in its text; where it names only a speed, "
                  "the value column is blank.", "",
                  "| quantity | paper | at (km/h) | vbi-jax | at (km/h) | difference |", "|---|---|---|---|---|---|"]
        for r in sweep_rows:
            pv = "" if np.isnan(r["paper_value"]) else f"{r['paper_value']:.4g}"
            diff = "" if np.isnan(r["paper_value"]) else _rel(r["ours_value"], r["paper_value"]) + ", "
            lines.append(f"| {r['quantity']} | {pv} | {r['paper_kmh']:g} | {r['ours_value']:.4g} | "
                         f"{r['ours_kmh']:.1f} | {diff}{r['ours_kmh'] - r['paper_kmh']:+.1f} km/h |")
    lines += [
        "", "## Where we differ and why", "",
        f"The bridge is reproduced to {mid_err:.1f} %: midspan peaks and their times match for all three cases, "
        "and the actuators barely change them (the paper's own conclusion). The passive and PID body peaks "
        f"(displacement, acceleration, force) land within {body_err:.1f} % of the printed values, ours on the low "
        f"side for displacement, within {time_err:.3f} s of the printed instants (the passive acceleration peak sits "
        "at the kink where the front axle leaves the deflected span, 0.72 s). MODEL.md explains the remaining gap: "
        "the paper prints its equations with typos (a wheel damper force divided by I_c, d1 used for both axles, "
        "Eq. 23 garbled), so its code cannot be "
        "recovered exactly; we integrate the consistent formulation. "
        "The RMS values are not reproducible to the digit because the paper does not state their window; "
        "both of ours are given.", "",
        smc_note, "",
        "Files: `fig03_mode_shapes.png`, `fig07_body_response.png`, `fig08_midspan.png`, "
        "`fig09_control_forces.png`, `fig10_speed_body.png`, `fig11_speed_midspan.png`, `table2.csv`, "
        "`table3.csv`, `sweep.csv`, `summary.json` (all numbers with provenance).",
    ]
    return "\n".join(lines) + "\n"


def write(out: str | Path = "results/paper", quick: bool = False, search: dict | None = None) -> list[Path]:
    """Write the paper's figures and tables to ``out``; returns the paths written.

    ``quick`` uses dt = 4e-4 s (a smoke test of the pipeline, not the published numbers).
    ``search``: the result of :func:`search_smc_gains` to describe in the README (optional).
    """
    files = io.Staged(out)
    dt = 4e-4 if quick else 1e-4
    veh, br = paper_bogie(), paper_bridge()
    trajs = run_cases(dt=dt)
    window = crossing_window(veh, br, SPEED)
    ours = {name: summary(tr) for name, tr in trajs.items()}
    files.figure(_fig_mode_shapes(br), "fig03_mode_shapes.png")
    files.figure(_fig_body(trajs), "fig07_body_response.png")
    files.figure(_fig_midspan(trajs), "fig08_midspan.png")
    files.figure(_fig_forces(trajs), "fig09_control_forces.png")
    sweep_dt = 4e-4 if quick else 1e-4
    sweeps = run_speed_sweeps(dt=sweep_dt, step_kmh=36.0 if quick else 3.6, groups=1 if quick else 4)
    spread = float(veh.spread)
    files.figure(_fig_speed(sweeps, ("max_body_disp", "max_body_acc"), "Effect of speed on the bogie body (paper Fig. 10)",
                            br, spread), "fig10_speed_body.png")
    files.figure(_fig_speed(sweeps, ("max_midspan",), "Effect of speed on the midspan deflection (paper Fig. 11)", br,
                            spread), "fig11_speed_midspan.png")
    plots.plt.close("all")
    kmh = np.asarray(sweeps["passive"].speed) * 3.6
    sweep_header = ["speed_kmh"] + [f"{case}_{q}" for case in CASES for q in
                                    ("max_body_disp_m", "max_body_acc_m_s2", "max_midspan_m", "max_force_1_N")]
    sweep_cols = [kmh] + [np.asarray(a) for case in CASES for a in
                          (sweeps[case].max_body_disp, sweeps[case].max_body_acc, sweeps[case].max_midspan,
                           sweeps[case].max_force[:, 0])]
    files.csv("sweep.csv", sweep_header, np.column_stack(sweep_cols).tolist())
    sweep_rows = sweep_comparison(sweeps)
    files.csv("table2.csv", *_table2(veh, br))
    table3 = table3_rows(trajs, window)
    files.csv("table3.csv", list(table3[0].keys()), [[("" if v is None else v) for v in r.values()] for r in table3])
    alpha, k = float(controllers()["smc"].alpha), float(controllers()["smc"].k)
    smc_note = _smc_note(ours["smc"], alpha, k, search)
    files.json("summary.json", {"summary": ours, "paper": PAPER, "table3": table3,
                                "smc_gains": {"alpha": alpha, "k": k, "boundary": "sign"},
                                "smc_search": search, "sweep_comparison": sweep_rows,
                                "provenance": io.provenance(dt=dt, speed=SPEED, n_modes=4, pid_gains=PAPER_PID_GAINS)})
    files.text("README.md", _readme(ours, table3, smc_note, dt, sweep_rows, sweep_dt))
    return files.commit()


def _table2(veh, br) -> tuple[list, list]:
    """Table 2 (header, rows): the modes' frequencies, the paper's d·ω column and the f·d/i resonance speeds."""
    omega = np.asarray(natural_frequencies(br, 5))
    cs = critical_speeds(br, float(veh.spread), n_modes=5, n_harmonics=3)
    header = ["mode", "omega_rad_s", "f_hz", "paper_omega_rad_s", "paper_critical_kmh", "d_omega_kmh",
              "resonance_i1_kmh", "resonance_i2_kmh", "resonance_i3_kmh"]
    rows = [[i + 1, omega[i], omega[i] / (2 * np.pi), PAPER_TABLE2["omega"][i], PAPER_TABLE2["critical_kmh"][i],
             float(cs.paper[i]) * 3.6, *(float(v) * 3.6 for v in np.asarray(cs.resonance)[i])] for i in range(5)]
    return header, rows


def table3_rows(trajs: dict, window) -> list[dict]:
    """Table 3: the RMS values over the record and over the crossing, with the paper's relative improvements
    (PID against passive, SMC against PID)."""
    table3 = []
    for wname, w in (("record 0-%.2f s" % float(trajs["passive"].t[-1]), None),
                     ("crossing 0-%.2f s" % window[1], window)):
        base = {}
        for case in CASES:
            tr = trajs[case]
            d, a = float(rms(tr.body_disp, tr.t, w)), float(rms(tr.body_acc, tr.t, w))
            base[case] = (d, a)
            ref = {"passive": None, "pid": "passive", "smc": "pid"}[case]
            imp_d = None if ref is None else 100 * (1 - d / base[ref][0])
            imp_a = None if ref is None else 100 * (1 - a / base[ref][1])
            table3.append(dict(case=case, window=wname, rms_body_disp=d, improvement_disp_pct=imp_d,
                               rms_body_acc=a, improvement_acc_pct=imp_a,
                               improvement_relative_to=ref or ""))
    return table3


def _smc_note(s: dict, alpha: float, k: float, search: dict | None) -> str:
    """The README's paragraph on the SMC gains and why its body displacement is not the paper's."""
    return (
        f"**SMC.** The paper does not print α and k. The reproduction uses α = {alpha:g} 1/s, k = {k:g} N with "
        "`sign` switching, found by a grid search (`vbi_app.studies.paper.search_smc_gains`) minimising the squared "
        "log-ratios of the peak body acceleration and the peak U₁ to the paper's 0.056 m/s² and 616 N"
        + (f" (best score {search['score']:.3g} at α = {search['alpha']:g}, k = {search['k']:g} on a "
           f"{np.shape(search['grid_score'])[0]}×{np.shape(search['grid_score'])[1]} grid)" if search else "")
        + ". With MODEL.md's equivalent control u_eq = B⁻¹(−αẏ − f_y), computed from the exact vehicle model, the "
        "actuators cancel the suspension force at every step, so the body stays on the sliding surface: the "
        f"force follows that cancellation (peak {s['max_force'][0]:.0f} N at {s['t_max_force'][0]:.2f} s beside "
        "the paper's 616 N at 0.51 s), the acceleration is the step-rate chattering of k·sgn(s) (k sets it), and "
        f"the body displacement stays at {s['max_body_disp'] * 1e6:.2f} µm, not the paper's 0.625 mm. No (α, k) "
        "reaches 0.625 mm with an exact model; the paper's SMC evidently did not cancel the suspension exactly "
        "(its Eq. 23 is garbled). Giving `SMC(model=...)` an imperfect vehicle model, or its `Actuator` a lag "
        "`tau` or a longer control `period`, all move the response toward the paper's; they are studies, not the "
        "default.")
