"""The ``vbi-jax`` command line (km/h at this boundary only; SI inside).

Commands:
  simulate   one crossing: time histories (CSV), peaks (JSON), figure (PNG)
  sweep      peaks and RMS values against speed (CSV, JSON, PNG)
  tune       automatic gain tuning (PID, SMC, skyhook) under an actuator limit
  bench      performance figures and ratios into results/bench.json and results/bench.md
  reproduce  the paper's figures and tables into results/paper/ (and results/tuning/, results/rough_track/,
             results/train/)
"""

from __future__ import annotations

import argparse
import os
import sys
from typing import Sequence

KMH = 1 / 3.6

VEHICLE_CHOICES = ("bogie", "biggs", "force", "car", "train")
BRIDGE_CHOICES = ("paper", "biggs", "zeng2014")
VEHICLE_HELP = ("bogie: the paper's half car; biggs: Section 2.3 sprung mass; force: the bogie's static axle loads "
                "as moving forces; car: the Zeng et al. (2014) trailer car (10-DOF: car body, two bogies, four "
                "wheelsets); train: eight such cars, 4M4T (vbi_jax.zeng2014_train)")
BRIDGE_HELP = ("paper: Table 1; biggs: Section 2.3; zeng2014: the 32.5 m girder of Zeng et al. (2014), f1 = 5.72 Hz "
               "(default: matches the vehicle)")


class CliError(Exception):
    """A user error: printed as one line, exit status 2."""


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # one line and exit 2, like every other bad input
        self.print_usage(sys.stderr)
        print(f"vbi-jax: error: {message}", file=sys.stderr)
        raise SystemExit(2)


def _add_controller_args(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("controller")
    g.add_argument("--controller", choices=("passive", "pid", "smc", "skyhook"), default="passive")
    g.add_argument("--kp", type=float, default=11989.0, help="PID proportional gain [N/m] (paper: 11989)")
    g.add_argument("--ki", type=float, default=42264.0, help="PID integral gain [N/(m·s)] (paper: 42264)")
    g.add_argument("--kd", type=float, default=20765.0, help="PID derivative gain [N·s/m] (paper: 20765)")
    g.add_argument("--alpha", type=float, default=None, help="SMC sliding-surface slope [1/s] (default: the reproduction's 40)")
    g.add_argument("--k-switch", type=float, default=None, help="SMC switching gain [N] (default: the reproduction's 80)")
    g.add_argument("--boundary", default=None, help="SMC switching: sign (default), sat or tanh")
    g.add_argument("--phi", type=float, default=None, help="SMC boundary-layer width [m/s] (default 1e-3)")
    g.add_argument("--c-sky", type=float, default=5000.0, help="skyhook damping [N·s/m]")
    g.add_argument("--force-limit", type=float, default=None, help="actuator saturation |U| <= U_max [N]")
    g.add_argument("--tau", type=float, default=0.0, help="actuator first-order lag [s]")
    g.add_argument("--period", type=float, default=None, help="control period [s], a multiple of dt")


CONFIG_REPLACES = ("vehicle", "bridge", "speed_kmh", "modes", "dt", "duration", "track", "seed", "approach",
                   "controller", "kp", "ki", "kd", "alpha", "k_switch", "boundary", "phi", "c_sky", "force_limit",
                   "tau", "period")
"""``vbi-jax simulate`` options that ``--config`` replaces (giving one of them too is refused)."""


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="vbi-jax", description="Differentiable vehicle–bridge interaction simulator.")
    parser.add_argument("--float32", action="store_true", help="compute in float32 (default float64)")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)

    s = sub.add_parser("simulate", help="one crossing: time histories (CSV), peaks (JSON), figure (PNG)")
    s.add_argument("--vehicle", choices=VEHICLE_CHOICES, default="bogie", help=VEHICLE_HELP)
    s.add_argument("--bridge", choices=BRIDGE_CHOICES, default=None, help=BRIDGE_HELP)
    s.add_argument("--actuation", choices=("primary", "secondary"), default=None,
                   help="car/train: actuators in the primary (one per wheelset) or secondary (one per bogie) "
                        "suspension")
    s.add_argument("--speed-kmh", type=float, default=300.0, help="speed [km/h]")
    s.add_argument("--modes", type=int, default=4, help="number of beam modes")
    s.add_argument("--dt", type=float, default=1e-4, help="RK4 time step [s]")
    s.add_argument("--duration", type=float, default=None, help="[s]; default: 1 s after the last axle leaves")
    s.add_argument("--track", default="smooth",
                   help="rail profile: smooth, german-low, german-high, fra-1 … fra-6, iso8608-A … iso8608-H "
                        "(seeded samples), sine:AMPLITUDE_M:WAVELENGTH_M, or csv:PATH (x [m], r [m])")
    s.add_argument("--seed", type=int, default=0, help="seed of a sampled --track profile")
    s.add_argument("--approach", type=float, default=0.0,
                   help="rigid track before the span [m]; a rough profile fades in over its first half")
    s.add_argument("--config", default=None,
                   help="a scenario TOML file (see vbi_jax.config and configs/): replaces the vehicle, bridge, "
                        "controller and run options above")
    s.add_argument("--out", default="results/simulate", help="output directory")
    _add_controller_args(s)

    w = sub.add_parser("sweep", help="peaks and RMS values against speed: CSV, JSON and a figure")
    w.add_argument("--vehicle", choices=VEHICLE_CHOICES, default="bogie", help=VEHICLE_HELP)
    w.add_argument("--bridge", choices=BRIDGE_CHOICES, default=None, help=BRIDGE_HELP)
    w.add_argument("--actuation", choices=("primary", "secondary"), default=None,
                   help="car/train: actuators in the primary or the secondary suspension")
    w.add_argument("--from-kmh", type=float, default=28.8, help="first speed [km/h]")
    w.add_argument("--to-kmh", type=float, default=540.0, help="last speed [km/h] (included)")
    w.add_argument("--step-kmh", type=float, default=3.6, help="speed step [km/h]")
    w.add_argument("--modes", type=int, default=4, help="number of beam modes")
    w.add_argument("--dt", type=float, default=1e-4, help="RK4 time step [s], shared by every speed")
    w.add_argument("--groups", type=int, default=4, help="step-count groups (one compilation each)")
    w.add_argument("--batch-size", type=int, default=None, help="speeds per compiled chunk")
    w.add_argument("--out", default="results/sweep", help="output directory")
    _add_controller_args(w)

    t = sub.add_parser("tune", help="tune PID / SMC / skyhook gains by gradients through the rollout")
    t.add_argument("--controller", choices=("pid", "smc", "skyhook"), default="pid",
                   help="pid starts from the paper's gains; smc from α = 40 1/s, k = 80 N (tanh boundary, "
                        "φ = 1e-3 m/s); skyhook from c_sky = 20765 N·s/m (the paper's Kd)")
    t.add_argument("--speed-kmh", type=float, default=300.0, help="design speed [km/h]")
    t.add_argument("--robust", action="store_true",
                   help="tune over the paper's speed sweep (28.8-540 km/h every 3.6 km/h) instead of one speed")
    t.add_argument("--speeds-kmh", type=float, nargs="+", default=None, help="tune over these speeds [km/h]")
    t.add_argument("--force-limit", type=float, default=1000.0, help="actuator saturation |U| <= U_max [N] "
                   "(default 1000; 'inf' for none)")
    t.add_argument("--actuator-tau", type=float, default=0.0, help="actuator first-order lag [s]")
    t.add_argument("--period", type=float, default=None, help="control period [s], a multiple of dt")
    t.add_argument("--boundary", choices=("tanh", "sat", "sign"), default="tanh", help="SMC switching function")
    t.add_argument("--objective", default="rms_body_acc",
                   help="term or weighted sum, e.g. 'rms_body_acc+1e-5*rms_force' (terms: rms_body_acc, "
                        "peak_body_acc, rms_body_disp, peak_body_disp, rms_force, peak_force, stroke, rms_body_acc_wk (ISO 2631-1 "
                        "Wk-weighted), rms_body_acc_wb (EN 12299 Wb-weighted))")
    t.add_argument("--window", choices=("record", "crossing"), default="record",
                   help="samples the objective is taken over: the whole record (crossing + 1 s) or the crossing")
    t.add_argument("--optimizer", choices=("lbfgs", "adam"), default="lbfgs")
    t.add_argument("--gradient", choices=("auto", "forward", "reverse"), default="auto",
                   help="how the cost's gradient is computed: forward mode (one rollout carrying a tangent per "
                        "gain), reverse mode, or auto: forward up to 16 tuned gains")
    t.add_argument("--max-steps", type=int, default=50, help="optimiser iterations")
    t.add_argument("--rtol", type=float, default=1e-4, help="stop when a step improves the cost by less")
    t.add_argument("--perturb-mass", type=float, default=0.0,
                   help="also tune over body mass (and pitch inertia) lowered and raised by this fraction, e.g. 0.1")
    t.add_argument("--perturb-stiffness", type=float, default=0.0,
                   help="also tune over the bridge's EI lowered and raised by this fraction, e.g. 0.1")
    t.add_argument("--reduction", choices=("mean", "softmax"), default="mean",
                   help="how the cost is reduced over speeds and samples")
    t.add_argument("--per-actuator", action="store_true", help="one gain per actuator instead of shared")
    t.add_argument("--penalty", type=float, default=0.0, help="weight of the smooth force-excess penalty")
    t.add_argument("--dt", type=float, default=1e-4, help="RK4 time step [s]")
    t.add_argument("--modes", type=int, default=4, help="number of beam modes")
    t.add_argument("--quiet", action="store_true", help="no progress line")
    t.add_argument("--checkpoint-every", type=int, default=5,
                   help="save the optimiser state to OUT/checkpoint.npz every N iterations (and at the end)")
    t.add_argument("--resume", action="store_true",
                   help="continue from OUT/checkpoint.npz (same settings) instead of starting afresh")
    t.add_argument("--out", default=None, help="output directory (default results/tuning/<controller>_<case>)")

    bn = sub.add_parser("bench", help="performance against a compiled floor and the usual alternatives: "
                                      "results/bench.json and results/bench.md")
    bn.add_argument("--full", action="store_true",
                    help="the complete table (n_modes to 128, 32 axles, 10⁶-step memory, two devices, Nelder–Mead)")
    bn.add_argument("--repeats", type=int, default=None, help="runs per figure (default 3, or 5 with --full)")
    bn.add_argument("--out", default="results", help="output directory")

    r = sub.add_parser("reproduce", help="the paper's figures and tables into results/paper/, paper gains "
                                         "against tuned gains into results/tuning/")
    r.add_argument("--out", default="results/paper", help="output directory")
    r.add_argument("--tuning-out", default="results/tuning", help="output directory of the tuning cases")
    r.add_argument("--rough-out", default="results/rough_track",
                   help="output directory of the rough-track comparison")
    r.add_argument("--train-out", default="results/train",
                   help="output directory of the 8-car train study (deck acceleration, passenger comfort)")
    r.add_argument("--no-tuning", action="store_true",
                   help="only the paper's figures and tables (no tuning, no rough-track or train study)")
    r.add_argument("--quick", action="store_true",
                   help="smoke test: dt = 4e-4 s, 15 sweep speeds, no SMC gain search, two tuning iterations")
    return parser


def controller_from_args(args):
    import vbi_jax as vj

    act = dict(force_limit=args.force_limit, tau=args.tau, period=args.period)
    if args.controller == "passive":
        return vj.Passive()
    if args.controller == "pid":
        return vj.PID(args.kp, args.ki, args.kd, **act)
    if args.controller == "skyhook":
        return vj.Skyhook(args.c_sky, **act)
    smc = {key: value for key, value in (("alpha", args.alpha), ("k", args.k_switch), ("phi", args.phi))
           if value is not None}
    return vj.paper_smc(boundary=args.boundary or "sign", **smc, **act)


def model_from_args(args):
    """(vehicle, bridge, bridge name) named on the command line."""
    import vbi_jax as vj

    actuation = getattr(args, "actuation", None)
    if actuation is not None and args.vehicle not in ("car", "train"):
        raise ValueError(f"--actuation applies to --vehicle car or train (the {args.vehicle}'s actuators are in its "
                         "primary suspension)")
    actuation = actuation or "primary"
    vehicle = {"bogie": vj.paper_bogie, "biggs": vj.biggs_vehicle,
               "force": lambda: vj.moving_force(vj.paper_bogie().static_axle_loads(), (1.25, -1.25)),
               "car": lambda: vj.zeng2014_trailer_car(actuation),
               "train": lambda: vj.zeng2014_train(actuation=actuation)}[args.vehicle]()
    default = {"biggs": "biggs", "car": "zeng2014", "train": "zeng2014"}.get(args.vehicle, "paper")
    bridge_name = args.bridge or default
    bridge = {"paper": vj.paper_bridge, "biggs": vj.biggs_bridge, "zeng2014": vj.zeng2014_bridge}[bridge_name]()
    return vehicle, bridge, bridge_name


def cmd_sweep(args) -> int:
    import numpy as np

    import vbi_jax as vj
    from vbi_jax import io, plots
    from vbi_jax._validate import check_positive

    vehicle, bridge, bridge_name = model_from_args(args)
    controller = controller_from_args(args)
    for name in ("--from-kmh", "--to-kmh", "--step-kmh"):
        check_positive(name, getattr(args, name[2:].replace("-", "_")))
    if args.to_kmh < args.from_kmh:
        raise ValueError(f"--to-kmh must be >= --from-kmh = {args.from_kmh:g}, got {args.to_kmh:g}")
    kmh = np.arange(args.from_kmh, args.to_kmh + 1e-9 * args.to_kmh, args.step_kmh)
    out = io.ensure_dir(args.out)
    res = vj.sweep(vehicle, bridge, controller, kmh * KMH, dt=args.dt, n_modes=args.modes, groups=args.groups,
                   batch_size=args.batch_size)
    m = vehicle.n_actuators
    header = (["speed_kmh", "speed_m_s", "n_steps", "max_body_disp_m", "t_max_body_disp_s", "max_body_acc_m_s2",
               "t_max_body_acc_s", "max_midspan_m", "t_max_midspan_s"]
              + [f"max_force_{j + 1}_N" for j in range(m)] + ["rms_body_disp_m", "rms_body_acc_m_s2",
                                                               "rms_body_acc_wk_m_s2", "rms_body_acc_wb_m_s2",
                                                               "sperling_wz", "rms_window_start_s", "rms_window_end_s",
                                                               "max_deck_acc_m_s2", "worst_car_max_acc_m_s2",
                                                               "worst_car_rms_acc_wk_m_s2", "status"])
    rows = np.column_stack([kmh, res.speed, res.n_steps, res.max_body_disp, res.t_max_body_disp, res.max_body_acc,
                            res.t_max_body_acc, res.max_midspan, res.t_max_midspan, res.max_force,
                            res.rms_body_disp, res.rms_body_acc, res.rms_body_acc_wk, res.rms_body_acc_wb,
                            res.sperling_wz, res.rms_window, res.max_deck_acc, np.max(res.max_car_acc, axis=1),
                            np.max(res.rms_car_acc_wk, axis=1)])
    status = [vj.STATUS[int(c)] for c in res.status]
    io.write_csv(out / "sweep.csv", header, [[*r[:2], int(r[2]), *r[3:], st] for r, st in zip(rows.tolist(), status)])
    i = int(np.argmax(res.max_body_disp))
    j = int(np.argmax(res.max_midspan))
    k = int(np.argmax(res.max_deck_acc))
    peaks = dict(max_body_disp=float(res.max_body_disp[i]), at_kmh=float(kmh[i]),
                 max_midspan=float(res.max_midspan[j]), midspan_at_kmh=float(kmh[j]),
                 max_deck_acc=float(res.max_deck_acc[k]), deck_acc_at_kmh=float(kmh[k]))
    failures = res.failures()
    io.write_json(out / "sweep.json", {"peaks": peaks, "failures": failures, "provenance": io.provenance(
        vehicle=args.vehicle, bridge=bridge_name, controller=args.controller, from_kmh=args.from_kmh,
        to_kmh=args.to_kmh, step_kmh=args.step_kmh, n_modes=args.modes, dt=args.dt)})
    # the axle pattern's period: a train's vehicle length, else the vehicle's axle spread
    period = (float(np.asarray(vehicle.positions)[1]) if isinstance(vehicle, vj.Train) and vehicle.n_vehicles > 1
              else float(vehicle.spread))
    cs = vj.critical_speeds(bridge, period or 1.0, n_modes=5)
    fig = plots.speed_figure({args.controller: res}, title=f"{args.vehicle} on {bridge_name} bridge",
                             paper_kmh=np.asarray(cs.paper) * 3.6)
    io.save_figure(fig, out / "sweep.png")
    print(f"{len(kmh)} speeds: max body displacement {peaks['max_body_disp'] * 1e3:.3f} mm at {peaks['at_kmh']:g} "
          f"km/h; max midspan {peaks['max_midspan'] * 1e3:.3f} mm at {peaks['midspan_at_kmh']:g} km/h")
    print(f"wrote {out / 'sweep.csv'}, {out / 'sweep.json'}, {out / 'sweep.png'}")
    for line in failures:
        print(f"vbi-jax: warning: diverged: {line}", file=sys.stderr)
    return 1 if failures else 0


TRACK_SAMPLES = {"german-low": ("german", {"level": "low"}), "german-high": ("german", {"level": "high"}),
                 **{f"fra-{c}": ("fra", {"track_class": c}) for c in range(1, 7)},
                 **{f"iso8608-{c}": ("iso8608", {"road_class": c}) for c in "ABCDEFGH"}}
"""``--track`` names of seeded spectral samples → (spectrum, options)."""


def track_from_spec(spec: str, seed: int = 0, name: str = "--track"):
    """The rail profile a ``--track`` value names (None for ``smooth``); ValueError naming ``name``."""
    from vbi_jax import irregularity as ir

    if spec == "smooth":
        return None
    if spec in TRACK_SAMPLES:
        spectrum, options = TRACK_SAMPLES[spec]
        return ir.sample(spectrum, seed=seed, **options)
    if spec.startswith("sine:"):
        try:
            amplitude, wavelength = (float(v) for v in spec.split(":")[1:])
        except ValueError:
            raise ValueError(f"{name} sine:AMPLITUDE_M:WAVELENGTH_M needs two numbers, got {spec!r}") from None
        return ir.sine(amplitude, wavelength)
    if spec.startswith("csv:"):
        path = spec[4:]
        if not os.path.isfile(path):
            raise ValueError(f"{name} csv:PATH: no such file {path!r}")
        return ir.read_csv(path)
    raise ValueError(f"{name} must be smooth, {', '.join(TRACK_SAMPLES)}, sine:A:L or csv:PATH; got {spec!r}")


def cmd_simulate(args) -> int:
    import numpy as np

    import vbi_jax as vj
    from vbi_jax import io, plots

    from vbi_jax._validate import check_int, check_positive
    from vbi_jax.simulate import check_approach, describe_status

    if args.config:
        from vbi_jax import config

        defaults = build_parser().parse_args(["simulate"])
        given = [f"--{k.replace('_', '-')}" for k in CONFIG_REPLACES if getattr(args, k) != getattr(defaults, k)]
        if given:
            raise ValueError(f"--config sets the vehicle, bridge, controller and run options; also given: "
                             f"{', '.join(given)} (put them in the file)")
        sc = config.load(args.config)
        vehicle, bridge, controller = sc.vehicle, sc.bridge, sc.controller
        run = sc.run
        args.vehicle, bridge_name, args.controller = sc.names["vehicle"], sc.names["bridge"], sc.names["controller"]
        args.speed_kmh, args.dt = run["speed"] / KMH, run["dt"]
        source = dict(config=str(args.config), **sc.names)
    else:
        vehicle, bridge, bridge_name = model_from_args(args)
        controller = controller_from_args(args)
        check_positive("--speed-kmh", args.speed_kmh)
        check_int("--seed", args.seed, lower=0)
        track = track_from_spec(args.track, args.seed)
        check_approach(args.approach, "--approach")
        run = dict(speed=args.speed_kmh * KMH, dt=args.dt, duration=args.duration, n_modes=args.modes,
                   track=track, approach=args.approach)
        source = dict(vehicle=args.vehicle, bridge=bridge_name, controller=args.controller, track=args.track,
                      seed=args.seed)
    speed = run["speed"]
    # Validate everything (simulate raises before compiling) before touching the output directory.
    out = io.ensure_dir(args.out)
    traj = vj.simulate(vehicle, bridge, controller, **run)
    peaks = vj.summary(traj)
    peaks["status"] = describe_status(traj.status, traj.failed_step, run["dt"])
    params = dict(source, speed_kmh=speed / KMH, speed=speed, n_modes=run["n_modes"], dt=run["dt"],
                  duration=float(traj.t[-1] + run["dt"]), approach_m=run["approach"])
    m, nu = vehicle.n_axles, vehicle.n_actuators
    header = (["t_s", "body_disp_m", "body_pitch_rad", "body_acc_m_s2", "midspan_m"]
              + [f"wheel_disp_{j + 1}_m" for j in range(m)] + [f"contact_force_{j + 1}_N" for j in range(m)]
              + [f"force_{j + 1}_N" for j in range(nu)])
    cols = np.column_stack([np.asarray(a) for a in (traj.t, traj.body_disp, traj.body_pitch, traj.body_acc,
                                                     traj.midspan)]
                           + [np.asarray(traj.wheel_disp), np.asarray(traj.contact_force), np.asarray(traj.force)])
    io.write_csv(out / "time_history.csv", header, cols.tolist())
    io.write_json(out / "peaks.json", {"peaks": peaks, "provenance": io.provenance(**params)})
    fig = plots.time_figure({args.controller: traj},
                            title=f"{args.vehicle} on {bridge_name} bridge at {args.speed_kmh:g} km/h")
    io.save_figure(fig, out / "response.png")
    print(f"max body displacement {peaks['max_body_disp'] * 1e3:.3f} mm at {peaks['t_max_body_disp']:.3f} s; "
          f"max body acceleration {peaks['max_body_acc']:.4f} m/s² at {peaks['t_max_body_acc']:.3f} s; "
          f"max midspan deflection {peaks['max_midspan'] * 1e3:.3f} mm at {peaks['t_max_midspan']:.3f} s")
    print(f"wrote {out / 'time_history.csv'}, {out / 'peaks.json'}, {out / 'response.png'}")
    if int(traj.status):
        print(f"vbi-jax: warning: the rollout diverged: {peaks['status']} (files written for inspection)",
              file=sys.stderr)
        return 1
    return 0


def tune_start(name: str, boundary: str = "tanh"):
    """The controller ``vbi-jax tune`` starts from."""
    import vbi_jax as vj
    from vbi_jax.controllers import PAPER_PID_GAINS

    if name == "pid":
        return vj.paper_pid()
    if name == "smc":
        return vj.paper_smc(boundary=boundary)
    return vj.Skyhook(c_sky=PAPER_PID_GAINS[2])


def cmd_tune(args) -> int:
    import math

    import numpy as np

    import tuning
    import vbi_jax as vj
    from tuning import report
    from vbi_jax._validate import check_positive

    vehicle, bridge = vj.paper_bogie(), vj.paper_bridge()
    if args.robust and args.speeds_kmh:
        raise ValueError("give --robust or --speeds-kmh, not both")
    if args.robust:
        from vbi_jax.reproduce import PAPER_SWEEP_KMH
        lo, hi, step = PAPER_SWEEP_KMH
        kmh = np.arange(lo, hi + 1e-9, step)
        case = "robust"
    elif args.speeds_kmh:
        kmh = np.asarray(args.speeds_kmh, dtype=float)
        case = "speeds"
    else:
        check_positive("--speed-kmh", args.speed_kmh)
        kmh = np.asarray([args.speed_kmh])
        case = f"{args.speed_kmh:g}kmh"
    for v in kmh:
        check_positive("--speeds-kmh", v)
    limit = args.force_limit
    if not math.isinf(limit):
        check_positive("--force-limit", limit)
    scenarios = tuning.scenario_grid(vehicle, bridge, body_mass=args.perturb_mass,
                                     stiffness=args.perturb_stiffness)
    if len(scenarios) > 1:
        case += "_samples"
    start = tune_start(args.controller, args.boundary)
    out = args.out or f"results/tuning/{args.controller}_{case}"
    from pathlib import Path

    checkpoint = Path(out) / "checkpoint.npz"  # tune() creates its folder once every input is validated
    if args.resume and not checkpoint.exists():
        raise ValueError(f"--resume: no checkpoint at {str(checkpoint)!r}")
    result = tuning.tune(vehicle, bridge, start, speeds=kmh * KMH, objective=args.objective, window=args.window,
                         force_limit=limit, tau=args.actuator_tau, period=args.period, optimizer=args.optimizer,
                         max_steps=args.max_steps, rtol=args.rtol, per_actuator=args.per_actuator,
                         penalty=args.penalty, dt=args.dt, n_modes=args.modes, progress=not args.quiet,
                         scenarios=scenarios, reduction=args.reduction, checkpoint=checkpoint,
                         checkpoint_every=args.checkpoint_every, resume=args.resume, gradient=args.gradient)
    reference = vj.paper_pid() if args.controller != "pid" else None
    paths = report.write_tune(result, out, vehicle, bridge, reference=reference,
                              label=f"tuned {args.controller}")
    b, a = result.metrics["before"], result.metrics["after"]
    print(f"{result.status} after {result.evaluations} evaluations ({result.rollouts} rollouts) in "
          f"{result.wall_time:.1f} s; cost {b['cost']:.5g} -> {a['cost']:.5g} {result.settings['objective_units']} "
          f"({100 * (1 - a['cost'] / b['cost']):.1f} % lower)" if b["cost"] and math.isfinite(b["cost"])
          else f"{result.status}: cost -> {a['cost']:.5g}")
    print("tuned: " + report.gains_text(result.controller, result.settings["gains"])
          + f"; peak force {a['mean']['peak_force']:.1f} N (limit {limit:g} N)")
    print("wrote " + ", ".join(str(p) for p in paths))
    return 0


def cmd_bench(args) -> int:
    from vbi_jax import bench, io
    from vbi_jax._validate import check_int

    if args.repeats is not None:
        check_int("--repeats", args.repeats, lower=1, upper=100)
    io.ensure_dir(args.out)
    res = bench.run(full=args.full, repeats=args.repeats, log=lambda line: print(line, file=sys.stderr))
    paths = bench.write(res, args.out)
    for key, row in res["ratios"].items():
        if "goal" in row:
            value = "not measured" if row["value"] is None else f"{row['value']:.3g}"
            print(f"{row['label']}: {value} (goal {row['goal']})")
    print("wrote " + ", ".join(str(p) for p in paths))
    return 0


def cmd_reproduce(args) -> int:
    from vbi_jax.reproduce import reproduce, search_smc_gains

    search = None if args.quick else search_smc_gains()
    paths = reproduce(args.out, quick=args.quick, search=search)
    print("wrote " + ", ".join(str(p) for p in paths))
    if not args.no_tuning:
        from tuning.reproduce import reproduce_tuning

        paths = reproduce_tuning(args.tuning_out, quick=args.quick)
        print("wrote " + ", ".join(str(p) for p in paths))
        from tuning.rough_track import reproduce_rough

        paths = reproduce_rough(args.rough_out, quick=args.quick)
        print("wrote " + ", ".join(str(p) for p in paths))
        from tuning.train_study import reproduce_train

        paths = reproduce_train(args.train_out, quick=args.quick)
        print("wrote " + ", ".join(str(p) for p in paths))
    return 0


CACHE_ENV = "VBI_JAX_CACHE"


def compilation_cache_dir(environ=None) -> str | None:
    """Where the command line keeps XLA's compiled programs between runs: ``$VBI_JAX_CACHE``, else
    ``$XDG_CACHE_HOME/vbi-jax/xla`` (``~/.cache/vbi-jax/xla``); None if ``VBI_JAX_CACHE`` is ``off``."""
    environ = os.environ if environ is None else environ
    value = environ.get(CACHE_ENV)
    if value is not None:
        return None if value.strip().lower() in ("", "off", "0", "no", "false") else value
    base = environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return os.path.join(base, "vbi-jax", "xla")


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    import jax

    jax.config.update("jax_enable_x64", not args.float32)
    cache = compilation_cache_dir()
    if cache is not None and args.command != "bench":  # bench measures compilation: never from a cache
        # A second run of the same problem loads its compiled programs instead of compiling them
        # (a cold `vbi-jax tune` at 300 km/h: 13 s, then 6 s here).
        jax.config.update("jax_compilation_cache_dir", cache)
        jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)
    try:
        return {"simulate": cmd_simulate, "sweep": cmd_sweep, "tune": cmd_tune, "bench": cmd_bench,
                "reproduce": cmd_reproduce}[args.command](args)
    except ValueError as exc:
        print(f"vbi-jax: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    raise SystemExit(main())
