"""What each ``vbi-jax`` command does, from its parsed arguments (km/h here, SI in the libraries).

Every command validates all of its inputs (raising ``ValueError`` by name) before it creates an
output folder or writes a file; results are written atomically (:mod:`vbi_jax.io`).
"""

from __future__ import annotations

import dataclasses
import math
import sys
import time
from pathlib import Path

import numpy as np

import tuning
import vbi_jax as vj
from vbi_jax import io
from vbi_jax.controllers import PAPER_PID_GAINS
from vbi_jax.trajectory import describe_status
from vbi_jax.validate import check_int, check_positive

from . import config, plots, reproduce
from .bench import run_bench, write_bench
from .studies import hslm
from .studies.paper import PAPER_SWEEP_KMH
from .studies.tuning_report import gains_text, write_tune
from .tracks import track_from_spec

KMH = 1 / 3.6


def actuator_from_args(args) -> vj.Actuator:
    return vj.Actuator(force_limit=args.force_limit, tau=args.tau, period=args.period)


def controller_from_args(args):
    """The controller (with its actuator) named on the command line."""
    if args.controller == "passive":
        return vj.Passive()
    actuator = actuator_from_args(args)
    if args.controller == "pid":
        return vj.PID(args.kp, args.ki, args.kd, actuator=actuator)
    if args.controller == "skyhook":
        return vj.Skyhook(args.c_sky, actuator=actuator)
    smc = {key: value for key, value in (("alpha", args.alpha), ("k", args.k_switch), ("phi", args.phi))
           if value is not None}
    return vj.paper_smc(boundary=args.boundary or "sign", **smc, actuator=actuator)


def model_from_args(args):
    """(vehicle, bridge, bridge name) named on the command line."""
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


def run_from_args(args, **extra) -> vj.Run:
    """The :class:`vbi_jax.Run` of ``--dt``, ``--modes`` (and ``extra``), with the options' names in errors."""
    try:
        return vj.Run(dt=args.dt, n_modes=args.modes, **extra)
    except ValueError as exc:
        raise ValueError(str(exc).replace("Run.dt", "--dt").replace("Run.n_modes", "--modes")
                         .replace("Run.duration", "--duration").replace("Run.approach", "--approach")) from None


MAX_SWEEP_SPEEDS = 100_000
"""The most speeds ``vbi-jax sweep`` runs (a step of 0.005 km/h over 0–500 km/h)."""
SIMULATE_FILES = ("time_history.csv", "peaks.json", "response.png")
SWEEP_FILES = ("sweep.csv", "sweep.json", "sweep.png")
"""What ``simulate`` and ``sweep`` write: each a set, written whole or not at all (:func:`vbi_jax.io.write_set`)."""


def simulate(args) -> int:
    """``vbi-jax simulate``: one crossing into time_history.csv, peaks.json and response.png."""
    if args.config:
        sc = config.load(args.config)
        vehicle, bridge, controller, speed, run, track = sc.vehicle, sc.bridge, sc.controller, sc.speed, sc.run, sc.track
        args.vehicle, bridge_name, args.controller = sc.names["vehicle"], sc.names["bridge"], sc.names["controller"]
        source = dict(config=str(args.config), **sc.names)
    else:
        vehicle, bridge, bridge_name = model_from_args(args)
        controller = controller_from_args(args)
        check_positive("--speed-kmh", args.speed_kmh)
        check_int("--seed", args.seed, lower=0)
        track = track_from_spec(args.track, args.seed)
        run = run_from_args(args, duration=args.duration, approach=args.approach)
        speed = args.speed_kmh * KMH
        source = dict(vehicle=args.vehicle, bridge=bridge_name, controller=args.controller, track=args.track,
                      seed=args.seed)
    crossing = vj.plan(vehicle, bridge, controller, speed=speed, run=run, track=track)  # every check, no compile
    out = io.check_outputs(args.out, SIMULATE_FILES)
    traj = vj.simulate(vehicle, bridge, controller, speed=speed, run=run, track=crossing.track)
    window = None if run.window == "record" else vj.window_interval(run.window, vehicle, bridge, speed, run.approach)
    peaks = vj.summary(traj, window)
    peaks["status"] = describe_status(traj.status, traj.failed_step, run.dt)
    params = dict(source, speed_kmh=speed / KMH, speed=speed, n_modes=run.n_modes, dt=run.dt,
                  duration=float(traj.t[-1] + run.dt), approach_m=run.approach)
    m, nu = vehicle.n_axles, vehicle.n_actuators
    header = (["t_s", "body_disp_m", "body_pitch_rad", "body_acc_m_s2", "midspan_m"]
              + [f"wheel_disp_{j + 1}_m" for j in range(m)] + [f"contact_force_{j + 1}_N" for j in range(m)]
              + [f"force_{j + 1}_N" for j in range(nu)])
    cols = np.column_stack([np.asarray(a) for a in (traj.t, traj.body_disp, traj.body_pitch, traj.body_acc,
                                                     traj.midspan)]
                           + [np.asarray(traj.wheel_disp), np.asarray(traj.contact_force), np.asarray(traj.force)])
    fig = plots.time_figure({args.controller: traj},
                            title=f"{args.vehicle} on {bridge_name} bridge at {speed / KMH:g} km/h")
    io.write_set(out, dict(zip(SIMULATE_FILES, (
        io.csv_bytes(header, cols.tolist()), io.json_bytes({"peaks": peaks, "provenance": io.provenance(**params)}),
        io.figure_bytes(fig)))))
    print(f"max body displacement {peaks['max_body_disp'] * 1e3:.3f} mm at {peaks['t_max_body_disp']:.3f} s; "
          f"max body acceleration {peaks['max_body_acc']:.4f} m/s² at {peaks['t_max_body_acc']:.3f} s; "
          f"max midspan deflection {peaks['max_midspan'] * 1e3:.3f} mm at {peaks['t_max_midspan']:.3f} s")
    print(f"wrote {out / 'time_history.csv'}, {out / 'peaks.json'}, {out / 'response.png'}")
    if int(traj.status):
        print(f"vbi-jax: warning: the rollout diverged: {peaks['status']} (files written for inspection)",
              file=sys.stderr)
        return 1
    return 0


SWEEP_COLUMNS = (("max_body_disp", "m"), ("t_max_body_disp", "s"), ("max_body_acc", "m_s2"),
                 ("t_max_body_acc", "s"), ("max_midspan", "m"), ("t_max_midspan", "s"))


def sweep(args) -> int:
    """``vbi-jax sweep``: peaks and RMS values against speed into sweep.csv, sweep.json and sweep.png."""
    vehicle, bridge, bridge_name = model_from_args(args)
    controller = controller_from_args(args)
    for name in ("--from-kmh", "--to-kmh", "--step-kmh"):
        check_positive(name, getattr(args, name[2:].replace("-", "_")))
    if args.to_kmh < args.from_kmh:
        raise ValueError(f"--to-kmh must be >= --from-kmh = {args.from_kmh:g}, got {args.to_kmh:g}")
    count = math.floor((args.to_kmh - args.from_kmh) / args.step_kmh) + 1
    if count > MAX_SWEEP_SPEEDS:
        raise ValueError(f"--step-kmh {args.step_kmh:g} gives {count:.3g} speeds from {args.from_kmh:g} to "
                         f"{args.to_kmh:g} km/h, over {MAX_SWEEP_SPEEDS}: use a larger step")
    kmh = np.arange(args.from_kmh, args.to_kmh + 1e-9 * args.to_kmh, args.step_kmh)
    run = run_from_args(args)
    out = io.check_outputs(args.out, SWEEP_FILES)
    res = vj.sweep(vehicle, bridge, controller, kmh * KMH, run=run, groups=args.groups, batch_size=args.batch_size)
    m = vehicle.n_actuators
    header = (["speed_kmh", "speed_m_s", "n_steps"] + [f"{n}_{u}" for n, u in SWEEP_COLUMNS]
              + [f"max_force_{j + 1}_N" for j in range(m)]
              + ["rms_body_disp_m", "rms_body_acc_m_s2", "rms_body_acc_wk_m_s2", "rms_body_acc_wb_m_s2",
                 "sperling_wz", "rms_window_start_s", "rms_window_end_s", "max_deck_acc_m_s2",
                 "worst_car_max_acc_m_s2", "worst_car_rms_acc_wk_m_s2", "status"])
    rows = np.column_stack([kmh, res.speed, res.n_steps] + [getattr(res, n) for n, _ in SWEEP_COLUMNS]
                           + [res.max_force, res.rms_body_disp, res.rms_body_acc, res.rms_body_acc_wk,
                              res.rms_body_acc_wb, res.sperling_wz, res.rms_window, res.max_deck_acc,
                              np.max(res.max_car_acc, axis=1), np.max(res.rms_car_acc_wk, axis=1)])
    status = [vj.status_kind(c) for c in res.status]
    table = io.csv_bytes(header, [[*r[:2], int(r[2]), *r[3:], st] for r, st in zip(rows.tolist(), status)])
    i, j, k = (int(np.argmax(a)) for a in (res.max_body_disp, res.max_midspan, res.max_deck_acc))
    peaks = dict(max_body_disp=float(res.max_body_disp[i]), at_kmh=float(kmh[i]),
                 max_midspan=float(res.max_midspan[j]), midspan_at_kmh=float(kmh[j]),
                 max_deck_acc=float(res.max_deck_acc[k]), deck_acc_at_kmh=float(kmh[k]))
    failures = res.failures()
    record = io.json_bytes({"peaks": peaks, "failures": failures, "provenance": io.provenance(
        vehicle=args.vehicle, bridge=bridge_name, controller=args.controller, from_kmh=args.from_kmh,
        to_kmh=args.to_kmh, step_kmh=args.step_kmh, n_modes=run.n_modes, dt=run.dt)})
    # the axle pattern's period: a train's vehicle length, else the vehicle's axle spread
    period = (float(np.asarray(vehicle.positions)[1]) if isinstance(vehicle, vj.Train) and vehicle.n_vehicles > 1
              else float(vehicle.spread))
    cs = vj.critical_speeds(bridge, period or 1.0, n_modes=5)
    fig = plots.speed_figure({args.controller: res}, title=f"{args.vehicle} on {bridge_name} bridge",
                             paper_kmh=np.asarray(cs.paper) * 3.6)
    io.write_set(out, dict(zip(SWEEP_FILES, (table, record, io.figure_bytes(fig)))))
    print(f"{len(kmh)} speeds: max body displacement {peaks['max_body_disp'] * 1e3:.3f} mm at {peaks['at_kmh']:g} "
          f"km/h; max midspan {peaks['max_midspan'] * 1e3:.3f} mm at {peaks['midspan_at_kmh']:g} km/h")
    print(f"wrote {out / 'sweep.csv'}, {out / 'sweep.json'}, {out / 'sweep.png'}")
    for line in failures:
        print(f"vbi-jax: warning: diverged: {line}", file=sys.stderr)
    return 1 if failures else 0


def tune_start(name: str, actuator: vj.Actuator, boundary: str = "tanh"):
    """The controller ``vbi-jax tune`` starts from, behind ``actuator``."""
    if name == "pid":
        return vj.paper_pid(actuator)
    if name == "smc":
        return vj.paper_smc(boundary=boundary, actuator=actuator)
    return vj.Skyhook(c_sky=PAPER_PID_GAINS[2], actuator=actuator)


def _tune_speeds(args) -> tuple[np.ndarray, str]:
    """The speeds [km/h] ``vbi-jax tune`` tunes over, and the case's name."""
    if args.robust and args.speeds_kmh:
        raise ValueError("give --robust or --speeds-kmh, not both")
    if args.robust:
        lo, hi, step = PAPER_SWEEP_KMH
        return np.arange(lo, hi + 1e-9, step), "robust"
    if args.speeds_kmh:
        kmh, case = np.asarray(args.speeds_kmh, dtype=float), "speeds"
    else:
        check_positive("--speed-kmh", args.speed_kmh)
        kmh, case = np.asarray([args.speed_kmh]), f"{args.speed_kmh:g}kmh"
    for v in kmh:
        check_positive("--speeds-kmh", v)
    return kmh, case


def parse_constraints(items) -> dict:
    """``["max_force=900", ...]`` (``--constraint``) as ``{"max_force": 900.0}``; ``ValueError`` naming the item."""
    out = {}
    for item in items:
        name, sep, value = str(item).partition("=")
        try:
            limit = float(value)
        except ValueError:
            limit = None
        if not sep or not name.strip() or limit is None:
            raise ValueError(f"--constraint must be METRIC=LIMIT (e.g. max_force=900), got {item!r}")
        if name.strip() in out:
            raise ValueError(f"--constraint names {name.strip()!r} twice")
        out[name.strip()] = limit
    return out


def tune_actuator(args) -> vj.Actuator:
    """The actuator of ``vbi-jax tune``'s options, refused by option name."""
    if not math.isinf(args.force_limit):
        check_positive("--force-limit", args.force_limit)
    if args.stroke_limit is not None:
        check_positive("--stroke-limit", args.stroke_limit)
    if args.rate_limit is not None:
        check_positive("--rate-limit", args.rate_limit)
    stop = None if args.stroke_limit is None else vj.BumpStop(args.stroke_limit)
    return vj.Actuator(force_limit=args.force_limit, tau=args.actuator_tau, period=args.period,
                       rate_limit=args.rate_limit, bump_stop=stop, order=args.lag_order)


def tune_sets(args, vehicle, bridge) -> tuple[list | None, tuning.Holdout | None]:
    """The training profiles of ``--track``/``--track-seeds`` and the ``--holdout-*`` validation set."""
    for name in ("track_seeds", "noise_seeds", "holdout_track_seeds", "holdout_noise_seeds"):
        for seed in getattr(args, name) or ():
            if seed < 0:
                raise ValueError(f"--{name.replace('_', '-')} must be integers >= 0, got {seed}")
    tracks = None if args.track == "smooth" else [track_from_spec(args.track, s) for s in args.track_seeds]
    held = (args.holdout_speeds_kmh, args.holdout_track_seeds, args.holdout_noise_seeds, args.holdout_mass)
    if not any(held):
        return tracks, None
    for v in args.holdout_speeds_kmh or ():
        check_positive("--holdout-speeds-kmh", v)
    held_tracks = None
    if args.holdout_track_seeds:
        if tracks is None:
            raise ValueError("--holdout-track-seeds needs a rough --track")
        held_tracks = [track_from_spec(args.track, s) for s in args.holdout_track_seeds]
    scenarios = tuning.scenario_grid(vehicle, bridge, body_mass=args.holdout_mass) if args.holdout_mass else None
    speeds = None if args.holdout_speeds_kmh is None else [v * KMH for v in args.holdout_speeds_kmh]
    return tracks, tuning.Holdout(speeds=speeds, scenarios=scenarios, tracks=held_tracks,
                                  seeds=args.holdout_noise_seeds)


def tune(args) -> int:
    """``vbi-jax tune``: gains tuned by gradients into tune.json and figures."""
    check_int("--max-steps", args.max_steps, lower=1, upper=100_000)  # named as the flag, not as Optimizer's field
    vehicle, bridge = vj.paper_bogie(), vj.paper_bridge()
    constraints = parse_constraints(args.constraint) or None  # tune checks them by name before compiling
    kmh, case = _tune_speeds(args)
    actuator = tune_actuator(args)
    scenarios = tuning.scenario_grid(vehicle, bridge, body_mass=args.perturb_mass, stiffness=args.perturb_stiffness)
    if len(scenarios) > 1:
        case += "_samples"
    tracks, held = tune_sets(args, vehicle, bridge)
    start = tune_start(args.controller, actuator, args.boundary)
    if args.sensors:
        start = dataclasses.replace(start, sensors=vj.Sensors())
    out = args.out or f"results/tuning/{args.controller}_{case}"
    checkpoint = Path(out) / "checkpoint.npz"  # tune() creates its folder once every input is validated
    if args.resume and not checkpoint.exists():
        raise ValueError(f"--resume: no checkpoint at {str(checkpoint)!r}")
    objective = tuning.parse(args.objective, penalty=args.penalty, reduction=args.reduction)
    result = tuning.tune(vehicle, bridge, start, speeds=kmh * KMH,
                         run=run_from_args(args, window=args.window, approach=args.approach),
                         objective=objective, gains=tuning.Gains(per_actuator=args.per_actuator),
                         optimizer=tuning.Optimizer(args.optimizer, args.max_steps, args.rtol, gradient=args.gradient),
                         scenarios=scenarios, constraints=constraints, progress=not args.quiet, tracks=tracks,
                         seeds=args.noise_seeds, validation=held,
                         checkpoint=tuning.Checkpoint(checkpoint, args.checkpoint_every, args.resume))
    reference = vj.paper_pid() if args.controller != "pid" else None
    paths = write_tune(result, out, vehicle, bridge, reference=reference, label=f"tuned {args.controller}")
    b, a = result.metrics["before"], result.metrics["after"]
    units = result.settings.objective.units
    print(f"{result.status} after {result.evaluations} evaluations ({result.rollouts} rollouts) in "
          f"{result.wall_time:.1f} s; cost {b['cost']:.5g} -> {a['cost']:.5g} {units} "
          f"({100 * (1 - a['cost'] / b['cost']):.1f} % lower)" if b["cost"] and math.isfinite(b["cost"])
          else f"{result.status}: cost -> {a['cost']:.5g}")
    print("tuned: " + gains_text(result.controller, result.settings.space.names)
          + f"; peak force {a['mean']['max_force']:.1f} N (limit {args.force_limit:g} N)")
    for name, row in a.get("constraints", {}).items():
        state = "binds" if row["binding"] else ("met" if row["satisfied"] else "VIOLATED")
        print(f"constraint {name} <= {row['limit']:g} {row['units']}: {row['value']:.4g} ({state}, "
              f"multiplier {row['multiplier']:.3g})")
    g = result.generalisation()
    if g is not None:
        print(f"training cost {g['training_before']:.5g} -> {g['training']:.5g} {units}; validation (held out) "
              f"{g['validation_before']:.5g} -> {g['validation']:.5g} {units}; generalisation gap "
              f"{100 * g['gap']:+.1f} %")
    print("wrote " + ", ".join(str(p) for p in paths))
    return 0


def bench(args) -> int:
    """``vbi-jax bench``: the performance table into bench.json and bench.md."""
    if args.repeats is not None:
        check_int("--repeats", args.repeats, lower=1, upper=100)
    io.ensure_dir(args.out)
    res = run_bench(full=args.full, repeats=args.repeats, log=lambda line: print(line, file=sys.stderr))
    paths = write_bench(res, args.out)
    for row in res["ratios"].values():
        if "goal" in row:
            value = "not measured" if row["value"] is None else f"{row['value']:.3g}"
            print(f"{row['label']}: {value} (goal {row['goal']})")
    print("wrote " + ", ".join(str(p) for p in paths))
    return 0


def reproduce_all(args) -> int:
    """``vbi-jax reproduce``: the paper's figures and the studies into results/."""
    if args.lane_timings:  # one lane of a parallel run: it stops when the parent dies, also by kill -9
        reproduce.stop_with_parent()
    outs = {stage: getattr(args, dest) for stage, dest in OUT_OPTIONS.items()}
    stages = reproduce.select(args.only, args.skip)
    jobs = reproduce.available_cores() if args.jobs is None else check_int("--jobs", args.jobs, lower=1, upper=64)
    timings_file = Path(args.out).parent / "timings.json"  # results/timings.json by default
    expected = reproduce.previous_timings(timings_file)
    groups = reproduce.lanes(stages, jobs, expected)
    started = time.perf_counter()
    if len(groups) > 1:
        timings, failed = reproduce.run_lanes(groups, lambda lane, path: lane_command(args, lane, path),
                                              log=lambda line: print(line, flush=True))
        if failed:
            print("vbi-jax reproduce: " + "; ".join(failed) + " (the other lanes' folders are whole)", file=sys.stderr)
            return 1
    else:
        timings = []
        for stage, paths, timing in reproduce.run(stages, outs, quick=args.quick, expected=expected,
                                                  log=lambda line: print(line, file=sys.stderr, flush=True)):
            print(f"{stage}: wrote " + ", ".join(str(p) for p in paths), flush=True)
            timings.append(timing)
    if args.lane_timings:  # one lane of a parallel run: the parent prints the table and keeps the times
        reproduce.write_timings(args.lane_timings, timings)
        return 0
    print(reproduce.table(timings, time.perf_counter() - started, len(groups)))
    if not args.quick:  # a smoke run's times would make poor ETAs
        print(f"wrote {reproduce.write_timings(timings_file, timings)}")
    return 0


OUT_OPTIONS = {"paper": "out", "tuning": "tuning_out", "rough_track": "rough_out", "control": "control_out",
               "train": "train_out", "hslm": "hslm_out"}
"""Each reproduce stage's output folder option (its ``args`` attribute; the flag is ``--`` + it with dashes)."""


def lane_command(args, lane: tuple[str, ...], timings_path: Path) -> list[str]:
    """The command line that runs ``lane``'s stages of ``args``'s reproduce in a process of its own."""
    argv = [sys.executable, "-m", "vbi_app"] + (["--float32"] if args.float32 else []) + ["reproduce"]
    for dest in OUT_OPTIONS.values():
        argv += ["--" + dest.replace("_", "-"), str(getattr(args, dest))]
    return argv + ["--only", ",".join(lane), "--jobs", "1", "--lane-timings", str(timings_path)] + \
        (["--quick"] if args.quick else [])


def hslm_check(args) -> int:
    """``vbi-jax hslm``: the EN 1991-2 check (:mod:`vbi_app.studies.hslm`) into ``--out``."""
    trains = tuple(t.strip() for t in args.trains.split(",") if t.strip())
    check = hslm.Check(span=args.span, line_speed_kmh=args.line_speed, f1=args.f1, mass=args.mass, deck=args.deck,
                       damping=args.damping, track=args.track, trains=trains, vehicle_model=args.vehicle_model,
                       from_kmh=args.from_kmh, to_kmh=args.to_kmh, step_kmh=args.step_kmh, modes=args.modes,
                       allow_overspeed=args.allow)
    io.check_outputs(args.out, hslm.FILES)
    env = hslm.run(check)
    paths = hslm.stage(env, check, args.out).commit()
    print("\n".join(hslm.verdict(env, check)))
    print("wrote " + ", ".join(str(p) for p in paths))
    return 0


COMMANDS = {"simulate": simulate, "sweep": sweep, "tune": tune, "bench": bench, "hslm": hslm_check,
            "reproduce": reproduce_all}
"""The command functions by name."""
