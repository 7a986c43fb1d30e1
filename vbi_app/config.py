"""Scenario files: a vehicle, a bridge, a controller and the run options in one TOML file.

Read with :mod:`tomllib` and validated against the same rules as the Python API (every
parameter by name, with its accepted range, before anything is compiled); an unknown section
or key is refused with the list of accepted ones.  SI units, except ``speed_kmh``::

    [vehicle]
    preset = "paper_bogie"            # or model = "half_car" | "sprung_mass" | "moving_force" + its keys

    [bridge]
    preset = "paper"                  # or L, E, I, mu, c, zeta [m, Pa, m⁴, kg/m, N·s/m², -], or a continuous
                                      # or damaged beam by finite elements (vbi_jax.fe_beam), its modes computed:
    # spans = [20.0, 20.0]            # [m]; EI [N·m²] and mu [kg/m]: a number or one per span; zeta; per_span;
    # EI = 2.4e10                     # reference [m] (where midspan is taken; default the first span's middle);
                                      # static_correction = true: midspan with the left-out modes' static share
    # mu = 15000.0
    # [[bridge.supports]]             # default: pinned at every span end; kind = pinned | fixed | spring | free,
    # x = 20.0                        # kv [N/m], kr [N·m/rad] for springs
    # kind = "spring"
    # kv = 5e8
    # [[bridge.damage]]               # EI × (1 − fraction) over [x0, x1] [m]
    # x0 = 26.0
    # x1 = 28.0
    # fraction = 0.2

    [controller]
    type = "pid"                      # passive | pid | smc | skyhook
    kp = 11989.0                      # gains; smc: alpha, k, phi, boundary; skyhook: c_sky
    ki = 42264.0
    kd = 20765.0
    force_limit = 1000.0              # the actuator: force_limit [N], tau [s], period [s], order (1 | 2),
    rate_limit = 2e5                  #   rate_limit [N/s], stroke_limit [m] (a bump stop; passive too),
    stroke_limit = 0.03               #   bump_stiffness [N/m], bump_damping [N·s/m]

    [sensors]                         # optional: what the controller measures (absent: the exact kinematics)
    sample_rate = 1000.0              # [Hz]; anti_alias_hz, anti_alias_order, integrator_hz, delay, seed
    [sensors.accelerometer]           # [m/s²]: noise_density [m/s²/√Hz], bias, quantum (defaults: vbi_jax.Sensors)
    noise_density = 9.8e-4
    [sensors.deflection]              # [m]: noise_density [m/√Hz], bias, quantum

    [run]
    speed_kmh = 300.0                 # or speed [m/s]
    dt = 1e-4                         # the vbi_jax.Run: dt [s], duration [s], n_modes, approach [m], window
    n_modes = 4
    approach = 0.0
    track = "smooth"                  # as `vbi-jax simulate --track`: german-low, fra-5, sine:A:L, csv:PATH
    seed = 0

``vbi-jax simulate --config scenario.toml`` runs one; ``configs/`` holds the paper's cases.
"""

from __future__ import annotations

import os
import tomllib
from pathlib import Path
from typing import Any, NamedTuple

import vbi_jax as vj
from vbi_jax import controllers as ctl
from vbi_jax import fe_beam, params
from vbi_jax.validate import check_positive

from .tracks import track_from_spec

VEHICLE_PRESETS = {"paper_bogie": params.paper_bogie, "biggs": params.biggs_vehicle}
BRIDGE_PRESETS = {"paper": params.paper_bridge, "biggs": params.biggs_bridge}
VEHICLE_MODELS = {
    "half_car": ("body_mass", "body_inertia", "d1", "d2", "k", "c", "wheel_mass"),
    "sprung_mass": ("mass", "k", "c", "wheel_mass"),
    "moving_force": ("loads", "offsets"),
}
BRIDGE_KEYS = ("L", "E", "I", "mu", "c", "zeta")
FE_BRIDGE_KEYS = ("spans", "EI", "mu", "zeta", "supports", "damage", "per_span", "reference", "static_correction")
SUPPORT_KEYS = ("x", "kind", "kv", "kr")
DAMAGE_KEYS = ("x0", "x1", "fraction")
ACTUATOR_KEYS = ("force_limit", "tau", "period", "order", "rate_limit")
BUMP_KEYS = {"stroke_limit": "clearance", "bump_stiffness": "stiffness", "bump_damping": "damping"}
CONTROLLER_KEYS = {
    "passive": tuple(BUMP_KEYS),
    "pid": ("kp", "ki", "kd") + ACTUATOR_KEYS + tuple(BUMP_KEYS),
    "smc": ("alpha", "k", "phi", "boundary") + ACTUATOR_KEYS + tuple(BUMP_KEYS),
    "skyhook": ("c_sky",) + ACTUATOR_KEYS + tuple(BUMP_KEYS),
}
SENSOR_KEYS = ("sample_rate", "anti_alias_hz", "anti_alias_order", "integrator_hz", "delay", "seed")
CHANNEL_KEYS = ("noise_density", "bias", "quantum")
RUN_KEYS = ("speed_kmh", "speed", "dt", "duration", "n_modes", "approach", "window", "track", "seed")
SECTIONS = ("vehicle", "bridge", "controller", "sensors", "run")


class Scenario(NamedTuple):
    """A validated scenario: the parameter pytrees, ``speed`` [m/s], the :class:`vbi_jax.Run`, the rail
    profile (``track``, None: smooth) and the names it was built from (``names``, for provenance)."""

    vehicle: Any
    bridge: Any
    controller: Any
    speed: float
    run: vj.Run
    track: Any
    names: dict


def _unknown(where: str, table: dict, allowed) -> None:
    extra = sorted(set(table) - set(allowed))
    if extra:
        raise ValueError(f"{where}: unknown key{'s' if len(extra) > 1 else ''} {', '.join(map(repr, extra))}; "
                         f"accepted: {', '.join(allowed) or '(none)'}")


def _number(where: str, key: str, value):
    if isinstance(value, bool) or not isinstance(value, (int, float, list)):
        raise ValueError(f"{where}.{key} must be a number (or a list of numbers), got {value!r}")
    if isinstance(value, list) and not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in value):
        raise ValueError(f"{where}.{key} must be a list of numbers, got {value!r}")
    return value


def _scalar(where: str, key: str, value) -> float:
    """A single finite-or-not number (range checks are the parameter's own)."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ValueError(f"{where}.{key} must be a number, got {value!r}")
    return float(value)


def _preset(where: str, table: dict, presets: dict):
    """``(the preset's pytree, its name)`` for a section that is just ``preset = "name"``."""
    _unknown(where, table, ("preset",))
    name = table["preset"]
    if not isinstance(name, str) or name not in presets:
        raise ValueError(f"{where}.preset must be one of {', '.join(presets)}, got {name!r}")
    return presets[name](), name


PER_AXLE = ("k", "c", "wheel_mass", "loads", "offsets")
"""Vehicle keys that may be one number or a list (one per axle)."""


def _vehicle(table: dict) -> tuple[params.Vehicle, str]:
    if "preset" in table:
        return _preset("[vehicle]", table, VEHICLE_PRESETS)
    model = table.get("model")
    if model not in VEHICLE_MODELS:
        raise ValueError(f"[vehicle] needs preset = {' | '.join(VEHICLE_PRESETS)} or model = "
                         f"{' | '.join(VEHICLE_MODELS)}, got model = {model!r}")
    keys = VEHICLE_MODELS[model]
    _unknown(f"[vehicle] (model = {model!r})", table, ("model",) + keys)
    values = {k: (_number("[vehicle]", k, v) if k in PER_AXLE else _scalar("[vehicle]", k, v))
              for k, v in table.items() if k != "model"}
    required = {"half_car": keys, "sprung_mass": ("mass", "k"), "moving_force": ("loads",)}[model]
    missing = [k for k in required if k not in values]
    if missing:
        raise ValueError(f"[vehicle] (model = {model!r}) is missing {', '.join(missing)}")
    builder = {"half_car": params.half_car, "sprung_mass": params.sprung_mass,
               "moving_force": params.moving_force}[model]
    return builder(**values), model


def _bridge(table: dict, n_modes: int) -> tuple[Any, str]:
    if "preset" in table:
        return _preset("[bridge]", table, BRIDGE_PRESETS)
    if "spans" in table:
        return _fe_bridge(table, n_modes), "fe"
    _unknown("[bridge]", table, BRIDGE_KEYS)
    missing = [k for k in ("L", "E", "I", "mu") if k not in table]
    if missing:
        raise ValueError(f"[bridge] needs preset = {' | '.join(BRIDGE_PRESETS)} or L, E, I, mu; missing "
                         f"{', '.join(missing)}")
    return params.Bridge(**{k: _scalar("[bridge]", k, v) for k, v in table.items()}), "custom"


def _entries(where: str, value, keys: tuple, build):
    """An array of tables (``[[bridge.supports]]``) as objects, each key checked."""
    if not isinstance(value, list) or not all(isinstance(v, dict) for v in value):
        raise ValueError(f"{where} must be an array of tables ([[{where[1:-1]}]] entries), got {value!r}")
    out = []
    for entry in value:
        _unknown(where, entry, keys)
        out.append(build(**{k: v if isinstance(v, str) else _scalar(where, k, v) for k, v in entry.items()}))
    return tuple(out)


def _fe_bridge(table: dict, n_modes: int) -> vj.ModalBridge:
    """``[bridge]`` with ``spans``: a :class:`vbi_jax.fe_beam.Beam` and its computed modes (``n_modes``,
    the run's)."""
    _unknown("[bridge] (with spans)", table, FE_BRIDGE_KEYS)
    missing = [k for k in ("EI", "mu") if k not in table]
    if missing:
        raise ValueError(f"[bridge] with spans needs EI [N·m²] and mu [kg/m]; missing {', '.join(missing)}")
    values = {k: _number("[bridge]", k, table[k]) for k in ("spans", "EI", "mu") if k in table}
    supports = _entries("[bridge.supports]", table["supports"], SUPPORT_KEYS, fe_beam.Support) \
        if "supports" in table else None
    damage = _entries("[bridge.damage]", table.get("damage", []), DAMAGE_KEYS, fe_beam.Damage)
    beam = fe_beam.Beam(**values, supports=supports, damage=damage,
                        zeta=_scalar("[bridge]", "zeta", table.get("zeta", 0.0)))
    options = {k: table[k] for k in ("per_span",) if k in table}
    correction = table.get("static_correction", False)
    if not isinstance(correction, bool):
        raise ValueError(f"[bridge] static_correction must be true or false, got {correction!r}")
    reference = None if "reference" not in table else _scalar("[bridge]", "reference", table["reference"])
    return fe_beam.modal_bridge(beam, n_modes, reference=reference, static_correction=correction, **options)


def _sensors(table: dict) -> vj.Sensors:
    """The ``[sensors]`` table: the defaults of :class:`vbi_jax.Sensors` with its keys changed."""
    _unknown("[sensors]", table, SENSOR_KEYS + vj.sensors.CHANNELS)
    values = {}
    for key, value in table.items():
        if key in vj.sensors.CHANNELS:
            if not isinstance(value, dict):
                raise ValueError(f"[sensors.{key}] must be a table of {', '.join(CHANNEL_KEYS)}, got {value!r}")
            _unknown(f"[sensors.{key}]", value, CHANNEL_KEYS)
            base = getattr(vj.Sensors(), key)
            values[key] = vj.Channel(**{**{f: getattr(base, f) for f in CHANNEL_KEYS},
                                        **{f: _scalar(f"[sensors.{key}]", f, v) for f, v in value.items()}})
        elif key in ("anti_alias_order", "delay", "seed"):
            if isinstance(value, bool) or not isinstance(value, int):
                raise ValueError(f"[sensors].{key} must be an integer, got {value!r}")
            values[key] = value
        else:
            values[key] = _scalar("[sensors]", key, value)
    try:
        return vj.Sensors(**values)
    except ValueError as exc:
        raise ValueError(str(exc).replace("Sensors.", "[sensors].")) from None


def _controller(table: dict, sensors=None):
    kind = table.get("type", "passive")
    if not isinstance(kind, str) or kind not in CONTROLLER_KEYS:
        raise ValueError(f"[controller].type must be one of {', '.join(CONTROLLER_KEYS)}, got {kind!r}")
    _unknown(f"[controller] (type = {kind!r})", table, ("type",) + CONTROLLER_KEYS[kind])
    values = {k: v for k, v in table.items() if k != "type"}
    for k, v in values.items():
        if k == "boundary":
            if not isinstance(v, str):
                raise ValueError(f"[controller].boundary must be a string (sign, sat, tanh), got {v!r}")
        elif k in ("kp", "ki", "kd", "k", "c_sky"):
            _number("[controller]", k, v)  # one gain, or one per actuator
        elif k == "order":
            if isinstance(v, bool) or not isinstance(v, int):
                raise ValueError(f"[controller].order must be 1 or 2 (the actuator lag's order), got {v!r}")
        else:
            values[k] = _scalar("[controller]", k, v)
    bump = {BUMP_KEYS[k]: values.pop(k) for k in tuple(BUMP_KEYS) if k in values}
    if bump and "clearance" not in bump:
        raise ValueError("[controller]: bump_stiffness and bump_damping need stroke_limit [m] (the bump stop's clearance)")
    stop = vj.BumpStop(**bump) if bump else None
    if kind == "passive":
        if sensors is not None:
            raise ValueError("[sensors] needs an active controller ([controller].type = pid, smc or skyhook)")
        return ctl.Passive(vj.Actuator(bump_stop=stop)), kind
    actuator = vj.Actuator(**{k: values.pop(k) for k in ACTUATOR_KEYS if k in values}, bump_stop=stop)
    if kind == "pid":
        gains = dict(zip(("kp", "ki", "kd"), ctl.PAPER_PID_GAINS))
        gains.update(values)
        return ctl.PID(**gains, actuator=actuator, sensors=sensors), kind
    if kind == "smc":
        return ctl.paper_smc(**values, actuator=actuator, sensors=sensors), kind
    values.setdefault("c_sky", ctl.PAPER_PID_GAINS[2])
    return ctl.Skyhook(**values, actuator=actuator, sensors=sensors), kind


def _run(table: dict) -> tuple[float, vj.Run, str, int]:
    """``(speed [m/s], Run, track spec, seed)`` of the ``[run]`` table."""
    _unknown("[run]", table, RUN_KEYS)
    if "speed_kmh" in table and "speed" in table:
        raise ValueError("[run]: give speed_kmh or speed [m/s], not both")
    if "speed" in table:
        speed = _scalar("[run]", "speed", table["speed"])
        check_positive("[run].speed", speed)
    else:
        kmh = _scalar("[run]", "speed_kmh", table.get("speed_kmh", 300.0))
        check_positive("[run].speed_kmh", kmh)
        speed = kmh / 3.6
    options = {k: (_scalar("[run]", k, table[k]) if k != "window" else table[k])
               for k in ("dt", "duration", "approach", "window") if k in table}
    if "n_modes" in table:
        options["n_modes"] = table["n_modes"]
    try:
        run = vj.Run(**options)
    except ValueError as exc:
        raise ValueError(str(exc).replace("Run.", "[run].")) from None
    track = table.get("track", "smooth")
    if not isinstance(track, str):
        raise ValueError(f"[run].track must be a string (smooth, german-low, fra-5, sine:A:L, csv:PATH), got {track!r}")
    seed = table.get("seed", 0)
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise ValueError(f"[run].seed must be an integer in [0, inf), got {seed!r}")
    return speed, run, track, seed


def from_dict(data: dict, where: str = "scenario", base: str | os.PathLike | None = None) -> Scenario:
    """A :class:`Scenario` from a parsed TOML table (``base``: directory that relative ``csv:`` paths
    are taken from)."""
    if not isinstance(data, dict):
        raise ValueError(f"{where}: a scenario is a table of sections, got {type(data).__name__}")
    _unknown(where, data, SECTIONS)
    for name in SECTIONS:
        if name in data and not isinstance(data[name], dict):
            raise ValueError(f"{where}: [{name}] must be a table, got {data[name]!r}")
    vehicle, vname = _vehicle(data.get("vehicle", {"preset": "paper_bogie"}))
    speed, run, spec, seed = _run(data.get("run", {}))
    bridge, bname = _bridge(data.get("bridge", {"preset": "biggs" if vname == "biggs" else "paper"}), run.n_modes)
    sensors = _sensors(data["sensors"]) if "sensors" in data else None
    controller, cname = _controller(data.get("controller", {}), sensors)
    if sensors is not None:
        try:
            sensors.check_rate(run.dt)
        except ValueError as exc:
            raise ValueError(str(exc).replace("Sensors.", "[sensors].")) from None
    if spec.startswith("csv:") and base is not None and not os.path.isabs(spec[4:]):
        spec = "csv:" + str(Path(base) / spec[4:])
    track = track_from_spec(spec, seed, name="[run].track")
    names = {"vehicle": vname, "bridge": bname, "controller": cname, "sensors": "ideal" if sensors is None else "measured",
             "track": spec}
    return Scenario(vehicle, bridge, controller, speed, run, track, names)


def load(path: str | os.PathLike) -> Scenario:
    """Read and validate the scenario file ``path`` (TOML); ``ValueError`` naming the file and the key."""
    path = Path(path)
    try:
        with open(path, "rb") as fh:
            data = tomllib.load(fh)
    except FileNotFoundError:
        raise ValueError(f"config file {str(path)!r} does not exist") from None
    except tomllib.TOMLDecodeError as exc:
        raise ValueError(f"config file {str(path)!r} is not valid TOML: {exc}") from None
    try:
        return from_dict(data, where=str(path), base=path.parent)
    except ValueError as exc:
        msg = str(exc)
        raise ValueError(msg if msg.startswith(str(path)) else f"{path}: {msg}") from None
