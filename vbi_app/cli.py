"""The ``vbi-jax`` command line: the parser and the entry point (km/h at this boundary only; SI inside).

Commands (what each does: :mod:`vbi_app.commands`):
  simulate   one crossing: time histories (CSV), peaks (JSON), figure (PNG)
  sweep      peaks and RMS values against speed (CSV, JSON, PNG)
  tune       automatic gain tuning (PID, SMC, skyhook) under an actuator limit
  bench      performance figures and ratios into results/bench.json and results/bench.md
  hslm       the EN 1991-2 high-speed check of a span: HSLM-A envelopes into results/hslm/
  reproduce  the paper's figures and tables into results/paper/ (and results/tuning/, results/rough_track/,
             results/train/)
"""

from __future__ import annotations

import argparse
import contextlib
import gc
import os
import signal
import sys
import threading
from typing import Sequence

import jax

from . import commands

HSLM_TRAINS = tuple(f"A{i}" for i in range(1, 11))
VEHICLE_CHOICES = ("bogie", "biggs", "force", "car", "train")
BRIDGE_CHOICES = ("paper", "biggs", "zeng2014")
VEHICLE_HELP = ("bogie: the paper's half car; biggs: Section 2.3 sprung mass; force: the bogie's static axle loads "
                "as moving forces; car: the Zeng et al. (2014) trailer car (10-DOF: car body, two bogies, four "
                "wheelsets); train: eight such cars, 4M4T (vbi_jax.zeng2014_train)")
BRIDGE_HELP = ("paper: Table 1; biggs: Section 2.3; zeng2014: the 32.5 m girder of Zeng et al. (2014), f1 = 5.72 Hz "
               "(default: matches the vehicle)")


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


def _add_model_args(p: argparse.ArgumentParser, actuation_help: str) -> None:
    p.add_argument("--vehicle", choices=VEHICLE_CHOICES, default="bogie", help=VEHICLE_HELP)
    p.add_argument("--bridge", choices=BRIDGE_CHOICES, default=None, help=BRIDGE_HELP)
    p.add_argument("--actuation", choices=("primary", "secondary"), default=None, help=actuation_help)


def _add_run_args(p: argparse.ArgumentParser, dt_help: str = "RK4 time step [s]") -> None:
    p.add_argument("--modes", type=int, default=4, help="number of beam modes")
    p.add_argument("--dt", type=float, default=1e-4, help=dt_help)


def _simulate_parser(sub) -> None:
    s = sub.add_parser("simulate", help="one crossing: time histories (CSV), peaks (JSON), figure (PNG)")
    _add_model_args(s, "car/train: actuators in the primary (one per wheelset) or secondary (one per bogie) "
                       "suspension")
    s.add_argument("--speed-kmh", type=float, default=300.0, help="speed [km/h]")
    _add_run_args(s)
    s.add_argument("--duration", type=float, default=None, help="[s]; default: 1 s after the last axle leaves")
    s.add_argument("--track", default="smooth",
                   help="rail profile: smooth, german-low, german-high, fra-1 … fra-6, iso8608-A … iso8608-H "
                        "(seeded samples), sine:AMPLITUDE_M:WAVELENGTH_M, csv:PATH (a measured record: x [m], r [m]) "
                        "or csv:PATH:SHORTEST_M (the record low-passed to wavelengths >= SHORTEST_M)")
    s.add_argument("--seed", type=int, default=0, help="seed of a sampled --track profile")
    s.add_argument("--approach", type=float, default=0.0,
                   help="rigid track before the span [m]; a rough profile fades in over its first half")
    s.add_argument("--config", default=None,
                   help="a scenario TOML file (see vbi_app.config and configs/): replaces the vehicle, bridge, "
                        "controller and run options above")
    s.add_argument("--out", default="results/simulate", help="output directory")
    _add_controller_args(s)


def _sweep_parser(sub) -> None:
    w = sub.add_parser("sweep", help="peaks and RMS values against speed: CSV, JSON and a figure")
    _add_model_args(w, "car/train: actuators in the primary or the secondary suspension")
    w.add_argument("--from-kmh", type=float, default=28.8, help="first speed [km/h]")
    w.add_argument("--to-kmh", type=float, default=540.0, help="last speed [km/h] (included)")
    w.add_argument("--step-kmh", type=float, default=3.6, help="speed step [km/h]")
    _add_run_args(w, "RK4 time step [s], shared by every speed")
    w.add_argument("--groups", type=int, default=None,
                   help="step-count groups of equal size, each run to its own longest crossing (one compilation for "
                        "all; default one per 16 speeds, at most 8)")
    w.add_argument("--batch-size", type=int, default=None, help="speeds per compiled chunk")
    w.add_argument("--out", default="results/sweep", help="output directory")
    _add_controller_args(w)


def _tune_parser(sub) -> None:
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
                   help="a metric or a weighted sum of metrics, e.g. 'rms_body_acc+1e-5*rms_force' (any of "
                        "vbi_jax.METRICS but force_excess: rms_body_acc, max_body_acc, rms_body_disp, max_body_disp, "
                        "rms_force, max_force, max_stroke, rms_body_acc_wk (ISO 2631-1 Wk), rms_body_acc_wb "
                        "(EN 12299 Wb), sperling_wz, …)")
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
    t.add_argument("--rate-limit", type=float, default=None, help="actuator rate limit [N/s]")
    t.add_argument("--lag-order", type=int, default=1, choices=(1, 2), help="actuator lag order (2: two lags in series)")
    t.add_argument("--stroke-limit", type=float, default=None, help="bump stop beyond this stroke [m]")
    t.add_argument("--sensors", action="store_true",
                   help="the controller reads the default vbi_jax.Sensors (noise, bias, sampling, delay) instead of "
                        "the exact kinematics")
    t.add_argument("--track", default="smooth", help="rail profile to tune on (as `simulate --track`)")
    t.add_argument("--track-seeds", type=int, nargs="+", default=[0], help="seeds of the sampled --track profiles")
    t.add_argument("--approach", type=float, default=0.0, help="rigid track before the span [m]")
    t.add_argument("--noise-seeds", type=int, nargs="+", default=None, help="sensor-noise seeds to tune over")
    t.add_argument("--holdout-speeds-kmh", type=float, nargs="+", default=None,
                   help="a validation set: speeds [km/h] (the tuned gains are measured on it, not tuned on it)")
    t.add_argument("--holdout-track-seeds", type=int, nargs="+", default=None, help="validation: --track seeds")
    t.add_argument("--holdout-noise-seeds", type=int, nargs="+", default=None, help="validation: noise seeds")
    t.add_argument("--holdout-mass", type=float, default=0.0,
                   help="validation: also the body mass lowered and raised by this fraction")
    t.add_argument("--constraint", action="append", default=[], metavar="METRIC=LIMIT",
                   help="an upper limit on a metric on every entry, SI units (repeatable), e.g. "
                        "max_force=900, max_stroke=0.02, max_wheel_unloading=0.6; enforced by an augmented "
                        "Lagrangian, the result says which bind")
    _add_run_args(t)
    t.add_argument("--quiet", action="store_true", help="no progress line")
    t.add_argument("--checkpoint-every", type=int, default=5,
                   help="save the optimiser state to OUT/checkpoint.npz every N iterations (and at the end)")
    t.add_argument("--resume", action="store_true",
                   help="continue from OUT/checkpoint.npz (same settings) instead of starting afresh")
    t.add_argument("--out", default=None, help="output directory (default results/tuning/<controller>_<case>)")


def _bench_parser(sub) -> None:
    bn = sub.add_parser("bench", help="performance against a compiled floor and the usual alternatives: "
                                      "results/bench.json and results/bench.md")
    bn.add_argument("--full", action="store_true",
                    help="the complete table (n_modes to 128, 32 axles, 10⁶-step memory, two devices, Nelder–Mead)")
    bn.add_argument("--repeats", type=int, default=None, help="runs per figure (default 3, or 5 with --full)")
    bn.add_argument("--out", default="results", help="output directory")


def _hslm_parser(sub) -> None:
    h = sub.add_parser("hslm", help="the EN 1991-2 high-speed check of a simply supported span: HSLM-A1…A10 "
                                    "(and real trains) over a speed series, envelopes (CSV, PNG, README)")
    h.add_argument("--span", type=float, default=20.0, help="span L [m]")
    h.add_argument("--line-speed", type=float, default=350.0, help="maximum line speed [km/h]; speeds run to 1.2 × it")
    h.add_argument("--f1", type=float, default=None,
                   help="first bending frequency [Hz] (default: EN 1991-2 Fig. 6.10's lower limit for the span)")
    h.add_argument("--mass", type=float, default=15e3, help="mass per length μ [kg/m] (deck, ballast, track)")
    h.add_argument("--deck", choices=("steel", "prestressed", "reinforced"), default="prestressed",
                   help="EN 1991-2 Table 6.6 row for the damping")
    h.add_argument("--damping", type=float, default=None,
                   help="damping ratio ζ [-] (default: Table 6.6, plus Δζ of Eq. 6.13 for moving forces)")
    h.add_argument("--track", choices=("ballasted", "direct"), default="ballasted",
                   help="deck acceleration limit 3.5 m/s² (ballasted) or 5 m/s² (direct fastening)")
    h.add_argument("--trains", default=",".join(HSLM_TRAINS),
                   help="comma-separated: A1 … A10 (HSLM-A), ICE3, S300 (default: A1 … A10)")
    h.add_argument("--vehicle-model", choices=("force", "sprung"), default="force",
                   help="force: moving axle loads (exact recurrence); sprung: the real trains' cars on RK4")
    h.add_argument("--from-kmh", type=float, default=100.0, help="first speed [km/h]")
    h.add_argument("--to-kmh", type=float, default=None, help="last speed [km/h] (default 1.2 × line speed)")
    h.add_argument("--step-kmh", type=float, default=5.0, help="speed step [km/h]")
    h.add_argument("--modes", type=int, default=None, help="beam modes (default: EN 1991-2's cut-off)")
    h.add_argument("--allow", action="store_true", help="run speeds past 1.2 × the line speed")
    h.add_argument("--out", default="results/hslm", help="output directory")


def _reproduce_parser(sub) -> None:
    r = sub.add_parser("reproduce", help="the paper's figures and tables into results/paper/, then the tuning, "
                                         "rough-track, realistic-control and train studies")
    r.add_argument("--out", default="results/paper", help="output directory")
    r.add_argument("--tuning-out", default="results/tuning", help="output directory of the tuning cases")
    r.add_argument("--rough-out", default="results/rough_track",
                   help="output directory of the rough-track comparison")
    r.add_argument("--control-out", default="results/control",
                   help="output directory of the realistic control problem (sensors, actuator limits, LQG, validation)")
    r.add_argument("--train-out", default="results/train",
                   help="output directory of the 8-car train study (deck acceleration, passenger comfort)")
    r.add_argument("--hslm-out", default="results/hslm",
                   help="output directory of the EN 1991-2 check (vbi-jax hslm's defaults: HSLM-A1…A10, 20 m span)")
    r.add_argument("--only", default=None, metavar="STAGES",
                   help="run only these stages, comma-separated, of: paper, tuning, rough_track, control, train, hslm")
    r.add_argument("--skip", default=None, metavar="STAGES", help="run every stage but these (comma-separated)")
    r.add_argument("--quick", action="store_true",
                   help="smoke test: dt = 4e-4 s, 15 sweep speeds, no SMC gain search, two tuning iterations")
    r.add_argument("--jobs", type=int, default=None,
                   help="stages run in parallel, each lane in a process of its own (default: the cores available; "
                        "1 runs them one after another in this process)")
    r.add_argument("--lane-timings", default=None, help=argparse.SUPPRESS)  # a lane's process: its stages' times


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="vbi-jax", description="Differentiable vehicle–bridge interaction simulator.")
    parser.add_argument("--float32", action="store_true", help="compute in float32 (default float64)")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)
    for add in (_simulate_parser, _sweep_parser, _tune_parser, _bench_parser, _hslm_parser, _reproduce_parser):
        add(sub)
    parser.commands = sub.choices  # each command's parser, by name
    return parser


_UNSET = object()


def given_options(argv: Sequence[str] | None, command: str, dests: Sequence[str]) -> list[str]:
    """The options among ``dests`` that ``argv`` gives to ``command`` (as flags), whatever their values:
    parsed again with every default replaced by a marker (a value equal to the default is still given)."""
    parser = build_parser()
    parser.commands[command].set_defaults(**dict.fromkeys(dests, _UNSET))
    seen = parser.parse_args(argv)
    return [f"--{k.replace('_', '-')}" for k in dests if getattr(seen, k) is not _UNSET]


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
    jax.config.update("jax_enable_x64", not args.float32)
    cache = compilation_cache_dir()
    if cache is not None and args.command != "bench":  # bench measures compilation: never from a cache
        # A second run of the same problem loads its compiled programs instead of compiling them
        # (a cold `vbi-jax tune` at 300 km/h: 13 s, then 6 s here).
        jax.config.update("jax_compilation_cache_dir", cache)
        jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)
    if args.command == "bench":  # nor from a cache the environment names (JAX_COMPILATION_CACHE_DIR)
        jax.config.update("jax_enable_compilation_cache", False)
    with _interrupts() as interrupted:
        try:
            if args.command == "simulate" and args.config:
                given = given_options(argv, "simulate", CONFIG_REPLACES)
                if given:
                    raise ValueError(f"--config sets the vehicle, bridge, controller and run options; also given: "
                                     f"{', '.join(given)} (put them in the file)")
            rc = commands.COMMANDS[args.command](args)
        except ValueError as exc:
            print(f"vbi-jax: error: {exc}", file=sys.stderr)
            return 2
        except KeyboardInterrupt:
            if not interrupted:  # raised without a signal of ours: counts as Ctrl-C
                interrupted.append(signal.SIGINT)
        if interrupted:  # also when something on the way caught the KeyboardInterrupt: never exit 0 after Ctrl-C
            print("vbi-jax: interrupted; every file written so far is whole, the set of results may not be",
                  file=sys.stderr)
            return 128 + interrupted[-1]
        return rc


@contextlib.contextmanager
def _interrupts():
    """Record every SIGINT and SIGTERM while the command runs (its number; then raise KeyboardInterrupt as
    Python does for SIGINT), so that :func:`main` exits with 128 + that number (the shells' convention: 130
    after SIGINT, 143 after SIGTERM) even if the exception was swallowed on the way.  SIGTERM (``kill``, a
    batch system's time limit) thus stops the command as Ctrl-C does: ``reproduce`` interrupts its lanes
    (:func:`vbi_app.reproduce.run_lanes`) instead of leaving them running on their own, and a result set
    being written is finished first.  CPython discards an exception raised inside a garbage-collector
    callback (jax registers one), so a signal that arrives there is delivered again 10 ms later instead of
    raised: without that, a command interrupted at such a moment ran on to its end."""
    seen: list[int] = []

    def on_signal(signum, frame):
        seen.append(int(signum))
        if in_gc_callback(frame):
            again = threading.Timer(0.01, os.kill, (os.getpid(), signum))
            again.daemon = True  # a command that ends first exits with the status ``seen`` gives
            again.start()
            return
        raise KeyboardInterrupt

    previous = {}
    for sig in (signal.SIGINT, signal.SIGTERM):
        try:
            previous[sig] = signal.signal(sig, on_signal)
        except ValueError:  # not the main thread: leave the handlers alone
            break
    try:
        yield seen
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)


def in_gc_callback(frame) -> bool:
    """Whether ``frame`` (a signal handler's) runs inside one of :data:`gc.callbacks`."""
    codes = {getattr(cb, "__code__", None) for cb in gc.callbacks} - {None}
    while frame is not None:
        if frame.f_code in codes:
            return True
        frame = frame.f_back
    return False


if __name__ == "__main__":
    raise SystemExit(main())
