"""``bench.json`` and ``bench.md``: the goal ratios and the report of one run."""

from __future__ import annotations

import os
from pathlib import Path

from vbi_jax import io

from .case import DT, GOALS, STEPS
from .compile import compile_lines
from .envelope import envelope_lines
from .modal import computed_modes_lines
from .train_floor import train_floor_lines


def ratios(res: dict) -> dict:
    """The goal ratios (same run, minima), each with its goal and whether it is met (None: not measured)."""
    fw = res["rollout"]["us_per_step"]["min"]
    floor = res["baselines"].get("numba_rk4", {}).get("us_per_step", {}).get("min")
    scipy_s = res["baselines"].get("scipy_rk45", {}).get("seconds", {}).get("min")
    mem = res["memory"].get("forward", {}).get("1000000", {}).get("total_gb")
    tuner_mem = {k: v.get("total_gb") for k, v in res["memory"].get("tuner", {}).items()}
    # Ratios use the measurements taken in alternation with their reference (the rollout beside the
    # floor, the gradients beside the loss); the floor is the fastest of all its runs in this run (the
    # baselines' and those between the sweep's repeats): the least disturbed, a conservative denominator.
    fw_paired = res["baselines"].get("rollout_interleaved", {}).get("us_per_step", {}).get("min")
    sweep_floor = (res["sweep"].get("floor_us_per_step") or {}).get("min")
    if floor and sweep_floor:
        floor = min(floor, sweep_floor)
    fw_ref = fw_paired or fw  # the rollout beside the floor where measured
    g = res["gradient"]
    values = {
        "rollout_over_floor": fw_paired / floor if floor and fw_paired else None,
        "grad_over_forward": g["forward"]["us_per_step"]["min"] / g["value"]["us_per_step"]["min"],
        "hardware_over_ideal": (res["hardware"]["hardware"]["us_per_step"]["min"]
                                / res["hardware"]["ideal"]["us_per_step"]["min"]) if "hardware" in res else None,
        "sweep_over_floor": res["sweep"]["us_per_speed_step"] / floor if floor else None,
        "scipy_over_rollout": scipy_s / (fw_ref * STEPS * 1e-6) if scipy_s else None,
        "modes_exponent": res["scaling"]["n_modes_exponent"],
        "grad_memory_1e6_gb": mem,
        "tuner_memory_growth": (tuner_mem["1000000"] / tuner_mem["100000"]
                                if tuner_mem.get("1000000") and tuner_mem.get("100000") else None),
        "compile_simulate_s": res.get("compile", {}).get("simulate, paper bogie", {}).get("compile_s"),
        "compile_train_sweep_s": res.get("compile", {}).get("sweep, 8-car train, 8 speeds", {}).get("compile_s"),
        "train_over_floor": res.get("train_floor", {}).get("ratio"),
        "computed_modes_train": res.get("computed_modes", {}).get("8-car train", {}).get("ratio"),
        "hslm_envelope_s": res.get("envelope", {}).get("jax", {}).get("min"),
    }
    out = {"floor_us_per_step": {"label": "compiled scalar floor used for the ratios [µs/step]", "value": floor}}
    for key, value in values.items():
        label, op, goal = GOALS[key]
        met = None if value is None else (value <= goal if op == "<=" else value >= goal)
        out[key] = {"label": label, "value": value, "goal": f"{op} {goal:g}", "met": met}
    out["numpy_over_rollout"] = {"label": "numpy RK4 loop / single rollout",
                                 "value": res["baselines"]["numpy_rk4"]["us_per_step"]["min"] / fw_ref}
    out["scipy_over_floor"] = {"label": "scipy RK45 (matched accuracy) / compiled scalar floor",
                               "value": scipy_s / (floor * STEPS * 1e-6) if scipy_s and floor else None}
    if "hardware" in res:
        hg = res["hardware"]["grad"]
        out["hardware_grad_over_forward"] = {
            "label": "value_and_grad (forward mode) / loss, with the sensors and actuator limits",
            "value": hg["forward"]["min"] / hg["value"]["min"]}
    out["reverse_grad_over_forward"] = {"label": "value_and_grad by reverse mode / forward",
                                        "value": g["reverse"]["us_per_step"]["min"] / g["value"]["us_per_step"]["min"]}
    out["sweep_over_rollout"] = {"label": "sweep per speed-step / single rollout per step",
                                 "value": res["sweep"]["us_per_speed_step"] / fw_ref}
    return out


def num(x, fmt="{:.3g}"):
    return "–" if x is None else fmt.format(x)


def row_table(label, values):
    """A one-row markdown table: ``label`` over the keys of ``values`` (µs/step below)."""
    return ["| " + label + " | " + " | ".join(values) + " |", "|---|" + "---|" * len(values),
            "| µs/step | " + " | ".join(f"{v:.3g}" for v in values.values()) + " |", ""]


def gb(cell):
    return num(cell["total_gb"]) if "total_gb" in cell else cell["error"]


def _header(res: dict) -> list[str]:
    m = res["machine"]
    r = res["ratios"]
    lines = ["# vbi-jax benchmark", "",
             f"Written by `vbi-jax bench{' --full' if res['full'] else ''}` ({res['wall_time_s']:.0f} s). Machine: "
             f"{m['processor']}, {m['cpus']} CPUs, {m['devices']} × {m['backend']}, jax {m['jax']}, {m['dtype']}. "
             f"Case: {res['case']}. Figures: median (min–max) of repeats after compilation; ratios from the minima, "
             "all measured in this run: the rollout in alternation with the numba floor, the gradients with the "
             "loss alone, and the floor taken as the fastest of all its runs here "
             f"({num(r['floor_us_per_step']['value'])} µs/step: a conservative denominator on a shared machine).", "",
             "## Goals", ""] + _probe_line(res) + ["", "| figure | measured | goal | met |", "|---|---|---|---|"]
    for key in GOALS:
        row = r[key]
        lines.append(f"| {row['label']} | {num(row['value'])} | {row['goal']} | "
                     f"{'–' if row['met'] is None else ('yes' if row['met'] else 'no')} |")
    return lines


def _probe_line(res: dict) -> list[str]:
    """Which kind of machine the ratios come from: its cost per kernel, and the kernels a step runs."""
    pr = res.get("profile")
    if not pr:
        return []
    cal = pr["calibration"]
    return [f"This machine's per-kernel probe: {cal['ns_per_kernel']:.0f} ns per kernel in XLA's concurrent "
            f"executor, {pr['sequential_ns_per_kernel']:.0f} ns in its sequential one. The time loop runs "
            f"{pr.get('flat_kernels_per_step', pr['kernels_per_step']):.1f} kernels per step as one flat loop (sweeps, "
            f"the tuner) and {pr['kernels_per_step']:.1f} in simulate's blocks: a ratio against the floor moves with "
            "the probe (issue 20 quotes 341 ns on a slower machine of the same kind)."]


def _baseline_lines(res: dict) -> list[str]:
    r = res["ratios"]
    lines: list[str] = []
    ro = res["rollout"]["us_per_step"]
    b = res["baselines"]
    lines += ["", "## Single rollout and baselines", "",
              f"- vbi-jax rollout: {ro['median']:.3g} ({ro['min']:.3g}–{ro['max']:.3g}) µs/step, compile "
              f"{res['rollout']['compile_s']:.1f} s.",
              f"- numpy RK4 loop: {b['numpy_rk4']['us_per_step']['min']:.3g} µs/step "
              f"({r['numpy_over_rollout']['value']:.0f}× the rollout; same trajectory to "
              f"{b['numpy_rk4']['max_rel_diff_vs_rollout']:.1e})."]
    nb = b.get("numba_rk4", {})
    ri = b.get("rollout_interleaved")
    if ri:
        lines.append(f"- the rollout and the numba floor below, measured in alternation ({nb['us_per_step']['repeats']} "
                     f"rounds; the ratio in the table): {ri['us_per_step']['min']:.3g} against "
                     f"{nb['us_per_step']['min']:.3g} µs/step.")
    lines.append(f"- numba scalar RK4 (the compiled floor): {nb['us_per_step']['min']:.3g} µs/step, same trajectory "
                 f"to {nb['max_rel_diff_vs_rollout']:.1e} until the front axle leaves the span (then "
                 f"{nb['max_rel_diff_after_exit']:.1e}: an RK4 stage at exactly ξ = L rounds to the other side)."
                 if "us_per_step" in nb else f"- numba: {nb.get('skipped')}")
    sp = b.get("scipy_rk45", {})
    if "seconds" in sp:
        tried = ", ".join("{:g} → {:.1e}".format(t["rtol"], t["rel_error"]) for t in sp["tried"])
        lines.append(f"- scipy solve_ivp RK45 at rtol {sp['rtol']:g} ({sp['matched']}; our RK4's error "
                     f"{sp['rk4_rel_error']:.1e}; tried rtol → error: {tried}): "
                     f"{sp['seconds']['min']:.3g} s for the record.")
    gr = res["gradient"]
    gf, grv = gr["forward"], gr["reverse"]
    lines += [f"- value_and_grad of the RMS body acceleration w.r.t. the {gr['parameters']} PID gains by forward "
              f"mode (`vbi_jax.derivatives`, the tuner's default up to 16 coordinates): "
              f"{gf['us_per_step']['min']:.3g} µs/step, {r['grad_over_forward']['value']:.2f}× forward, compile "
              f"{gf['compile_s']:.1f} s; by reverse mode (rematerialised scan): {grv['us_per_step']['min']:.3g} "
              f"µs/step, {r['reverse_grad_over_forward']['value']:.2f}× forward, compile {grv['compile_s']:.1f} s; "
              f"the two gradients agree to {gr['max_rel_diff']:.1e}. The loss alone, forward and reverse mode are "
              f"measured in alternation (the loss: {gr['value']['us_per_step']['min']:.3g} µs/step)."]
    hw = res.get("hardware")
    if hw:
        lines.append(f"- the sensor and actuator layer (default `vj.Sensors()`, a 5 kN actuator with a second-order "
                     f"lag, a rate limit and a bump stop) against the exact kinematics and the ideal actuator, as "
                     f"`simulate` runs them, in alternation: {hw['hardware']['us_per_step']['min']:.3g} against "
                     f"{hw['ideal']['us_per_step']['min']:.3g} µs/step ({r['hardware_over_ideal']['value']:.2f}×); "
                     f"forward-mode value_and_grad through it (3 PID gains, one flat loop): "
                     f"{hw['grad']['forward']['min']:.3g} against {hw['grad']['value']['min']:.3g} µs/step for the "
                     f"loss ({r['hardware_grad_over_forward']['value']:.2f}×).")
    lines += ["", "## Sweep", ""]
    return lines


def _sweep_lines(res: dict) -> list[str]:
    r = res["ratios"]
    lines: list[str] = []
    s = res["sweep"]
    lines.append(f"- {s['speeds']} speeds, PID, 4 length groups: {s['seconds']['min']:.3g} s "
                 f"({s['us_per_speed_step']:.3g} µs per speed-step = {r['sweep_over_rollout']['value']:.2f}× the "
                 f"single rollout's per step; first call with compilation {s['first_call_s']:.1f} s)"
                 + (f"; the numba floor measured between its repeats: {s['floor_us_per_step']['min']:.3g} µs/step."
                    if s.get("floor_us_per_step") else "."))
    if "two_devices" in s:
        d = s["two_devices"]
        lines.append(f"- two forced CPU devices ({d.get('case', '')}): "
                     + (f"{d['one_device_s']:.2f} s → {d['two_devices_s']:.2f} s, {d['speed_up']:.2f}× speed-up"
                        if "speed_up" in d else f"failed: {d.get('error')}"))
    return lines


def _scaling_memory_lines(res: dict) -> list[str]:
    lines: list[str] = []
    sc = res["scaling"]

    def scaling_rows(label, key, high=True):
        """A scaling table and its fitted exponent (and the high end's, with ``high``); none if not measured."""
        if not sc.get(key):
            return []
        fit = f"Fitted exponent {num(sc[key + '_exponent'], '{:.2f}')}"
        if high:
            fit += f" over the range, {num(sc[key + '_exponent_high'], '{:.2f}')} between the two largest"
        return [*row_table(label, sc[key]), fit + ".", ""]

    lines += ["", "## Scaling (µs/step, dt 4e-5 s, 2000 steps)", "", *scaling_rows("n_modes", "n_modes"),
              *scaling_rows("axles (moving forces)", "axles", high=False),
              *scaling_rows("axles (trains of full cars, 4 per car)", "train_axles"),
              "## Memory of value_and_grad (XLA memory analysis, GB)", "",
              "| steps | forward mode (the tuner's) | reverse, rematerialised scan body | reverse, stored "
              "intermediates |", "|---|---|---|---|"]
    mem = res["memory"]
    for steps in mem["rematerialised"]:
        lines.append(f"| {int(steps):,} | {gb(mem['forward'][steps])} | {gb(mem['rematerialised'][steps])} | "
                     f"{gb(mem['stored'][steps])} |")
    lines += ["", "The loss keeps the whole trajectory, so each column includes the forward pass's "
              "O(steps) records. The tuner reduces its metrics inside the loop instead (the Metrics reducer): "
              "its own cost's value_and_grad by forward mode (1 kN, 5 ms lag, 3 gains) needs "
              + ", ".join(f"{gb(cell)} GB at {int(steps):,}" for steps, cell in mem.get("tuner", {}).items())
              + " steps."]
    return lines


def _precision_tuning_lines(res: dict) -> list[str]:
    p = res["precision"]
    lines = ["", "## float32 against float64", "",
              f"float64 {p['float64_us_per_step']:.3g} µs/step, float32 {p['float32_us_per_step']:.3g} µs/step; "
              f"peak body acceleration differs by {p['peak_body_acc_rel_diff']:.1e} (relative).", "",
              "## Tuning", ""]
    t = res["tuning"]
    if "cold_process_s" in t:
        lines.append(f"{t['case']}: {t['cold_process_s']:.1f} s in a fresh process (imports, compilation, "
                     f"{t['evaluations']} evaluations), {t['warm_s']:.1f} s warm; cost {t['cost_start']:.4g} → "
                     f"{t['cost_tuned']:.4g} m/s².")
        if "nelder_mead" in t:
            nm = t["nelder_mead"]
            lines.append(f"Nelder–Mead on the same cost: {nm.get('rollouts_to_within_0.1pct')} rollouts to come "
                         f"within 0.1 % of it, {nm.get('rollouts_to_stop')} to stop.")
    else:
        lines.append(f"failed: {t.get('error')}")
    lines.append("")
    return lines


def markdown(res: dict) -> str:
    """``bench.md``."""
    compile_part = compile_lines(res["compile"]) + [""] if "compile" in res else []
    envelope_part = envelope_lines(res["envelope"]) + [""] if "envelope" in res else []
    if "train_floor" in res:
        envelope_part = ["## The 8-car train against its floor", ""] + train_floor_lines(res["train_floor"]) + [""] \
            + envelope_part
    if "computed_modes" in res:
        envelope_part = ["## Computed modes against closed-form ones", ""] + computed_modes_lines(res["computed_modes"]) \
            + [""] + envelope_part
    return "\n".join(_header(res) + _baseline_lines(res) + _sweep_lines(res) + compile_part + envelope_part
                      + profile_lines(res) + _scaling_memory_lines(res) + _precision_tuning_lines(res))


def _rollout_profile(res: dict) -> list[str]:
    """What bounds the single rollout and the gradient."""
    pr = res["profile"]
    r = res["ratios"]
    floor = r["floor_us_per_step"]["value"]
    cal = pr["calibration"]
    ns = cal["ns_per_kernel"]
    flat_loop = pr.get("flat_loop", pr["loop"])
    ops = ", ".join(f"{n} {k}" for k, n in sorted(flat_loop["opcodes"].items()))
    flat_k = pr.get("flat_kernels_per_step", pr["kernels_per_step"])
    times = pr.get("us_per_step", {})
    t_flat, t_blocked = (times.get(k, {}).get("min") for k in ("flat", "blocked"))
    lines = ["", "## What bounds the figures (profile, this run)", "",
             "- **Single rollout: the runtime's cost per kernel, and the loop shaped to avoid it.** XLA's CPU "
             "runtime runs a loop body through its concurrent executor when the body has more than 8 kernels "
             "and one of them touches a buffer over 512 bytes; otherwise through its sequential one. Measured "
             "here with a scan of K chained tiny kernels writing one output per step: "
             f"{cal['3']['kernels']} kernels per iteration {cal['3']['ns_per_iteration']:.0f} ns (sequential), "
             f"{cal['5']['kernels']} kernels {cal['5']['ns_per_iteration']:.0f} ns, {cal['33']['kernels']} kernels "
             f"{cal['33']['ns_per_iteration']:.0f} ns: {ns:.0f} ns per kernel in the concurrent executor against "
             f"{pr.get('sequential_ns_per_kernel', float('nan')):.0f} ns sequentially. As one flat loop (what "
             f"the sweeps and the tuner run) the paper rollout has {flat_k:.1f} kernels per step ({ops} per "
             f"{pr['unroll']}-step iteration, from the optimised HLO) on the concurrent executor: "
             f"{pr['dispatch_us_per_step']:.2f} µs per step at that rate"
             + (f", {t_flat:.2f} µs measured." if t_flat else ".")]
    inner = pr["loop"].get("inner")
    if inner:
        lines[-1] += (f" `simulate` runs it in blocks of {inner['trip_count']} steps: an outer loop of "
                      f"{pr['loop']['kernels']} kernels and an inner one of {inner['kernels']} whose every buffer is "
                      f"at most 512 bytes, so both bodies run sequentially: {pr['kernels_per_step']:.1f} kernels per "
                      "step" + (f", {t_blocked:.2f} µs measured beside the flat loop ({t_flat / t_blocked:.2f}× "
                                "faster)." if t_flat and t_blocked else "."))
    if floor:
        lines[-1] += (f" The numba floor ({floor:.2f} µs) runs the whole step as one function. Under `vmap` or "
                      "carrying tangents the blocks' buffers outgrow 512 bytes and the executor is the concurrent "
                      "one again; the flat loop is then the faster, which is why those paths keep it.")
    fmk = res["gradient"]["forward"].get("kernels_per_step")  # counted where the gradient was compiled
    if fmk:
        lines.append(f"- **Forward-mode gradient: kernels again.** Carrying the three tangents, the time loop runs "
                     f"{fmk:.1f} kernels per step on the concurrent executor, against the flat rollout's "
                     f"{flat_k:.1f} (measured {r['grad_over_forward']['value']:.2f}× the forward time); reverse "
                     f"mode adds a backward scan and the rematerialised forward "
                     f"({r['reverse_grad_over_forward']['value']:.2f}×).")
    return lines


def _sweep_scipy_profile(res: dict) -> list[str]:
    """What bounds the sweep and the scipy ratio."""
    pr = res["profile"]
    r = res["ratios"]
    floor = r["floor_us_per_step"]["value"]
    flat_k = pr.get("flat_kernels_per_step", pr["kernels_per_step"])
    lines: list[str] = []
    b = pr["batch_us_per_speed_step"]
    sizes = list(b)
    lines.append("- **Sweep: arithmetic as emitted.** The vmapped rollout (10 000 steps, no length groups) costs "
                 + ", ".join(f"{b[k]:.2f}" for k in sizes) + " µs per speed-step at "
                 + ", ".join(sizes) + f" speeds. The runtime's cost of the same ~{flat_k:.0f} "
                 f"kernels per step shared by {sizes[-1]} speeds is "
                 f"{pr['dispatch_us_per_step'] / float(sizes[-1]) * 1e3:.0f} ns per speed-step; the rest is the kernels' arithmetic on arrays whose minor dimension is a state of "
                 "2–12 entries (the batch is major), in fused loops over (speed, entry) elements that evaluate "
                 "shared sub-expressions inside them (the modal right-hand side's fusion computes both contact "
                 "loads within its loop over (speed, mode))."
                 + (f" The sweep goal ({GOALS['sweep_over_floor'][2] * floor:.2f} µs per speed-step) asks for "
                    f"{1 / GOALS['sweep_over_floor'][2]:.0f}× the compiled scalar floor's throughput: SIMD over "
                    "speeds, which this layout does not give." if floor else ""))
    sp = res["baselines"].get("scipy_rk45", {})
    if "seconds" in sp and floor:
        nfev = next((t["nfev"] for t in sp["tried"] if t["rtol"] == sp["rtol"]), None)
        need = sp["seconds"]["min"] / 50 / STEPS * 1e6
        lines.append(f"- **scipy at matched accuracy: adaptive steps.** RK45 at rtol {sp['rtol']:g} needs "
                     f"{nfev} right-hand-side evaluations for the record, against RK4's {4 * STEPS:,} at dt = {DT:g} "
                     f"s, and takes {r['scipy_over_floor']['value']:.1f}× the compiled floor. A ratio of 50 would "
                     f"need {need:.3f} µs per step, {floor / need:.1f}× below the compiled floor itself: out of "
                     "reach of any fixed-step RK4 at this dt on this CPU.")
    return lines




def profile_lines(res: dict) -> list[str]:
    """The markdown of the profile: what bounds the rollout, the gradient, the sweep and the scipy ratio."""
    if not res.get("profile"):
        return []
    return _rollout_profile(res) + _sweep_scipy_profile(res)


def write_bench(res: dict, out: str | os.PathLike = "results") -> list[Path]:
    """``out/bench.json`` (with provenance) and ``out/bench.md``."""
    out = io.ensure_dir(out)
    payload = dict(res, provenance=io.provenance(full=res["full"]))
    return [io.write_json(out / "bench.json", payload), io.write_text_atomic(out / "bench.md", markdown(res))]
