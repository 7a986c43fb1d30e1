"""What :func:`tuning.tune` returns: the :class:`Settings` it ran with and the :class:`TuneResult`."""

from __future__ import annotations

import math
from typing import Any, NamedTuple

import vbi_jax as vj
from vbi_jax.io import plain

from . import constraints as cons
from . import objectives as obj
from . import optimize
from .gains import UNITS as GAIN_UNITS, GainSpace


class Settings(NamedTuple):
    """A tuning problem as run, in the option objects it was given (resolved: the gradient mode, the
    gains tuned, the number of groups)."""

    run: vj.Run
    speeds: tuple
    objective: obj.Objective
    actuator: vj.Actuator
    space: GainSpace
    per_actuator: bool
    optimizer: optimize.Optimizer
    n_scenarios: int
    n_tracks: int
    entries: int
    groups: int
    constraints: cons.Constraints = cons.NONE
    sensors: Any = None
    n_seeds: int = 0

    def to_json(self) -> dict:
        """The settings as plain JSON values (SI units; the keys ``tune.json`` has always carried, and
        ``constraints`` ``{metric: limit}`` with ``constraint_tol`` when there are any)."""
        o, a, opt, run = self.objective, self.actuator, self.optimizer, self.run
        unlimited = a.force_limit is None or math.isinf(float(a.force_limit))
        extra = ({"constraints": dict(zip(self.constraints.names, self.constraints.limits)),
                  "constraint_tol": self.constraints.tol} if self.constraints else {})
        extra.update(hardware_json(a, self.sensors, self.n_seeds))
        defaults = optimize.Optimizer._field_defaults  # set only when not the default: the keys tune.json has carried
        if opt.method == "lbfgs" and opt.memory != defaults["memory"]:
            extra["lbfgs_memory"] = opt.memory
        if opt.max_norm != defaults["max_norm"]:
            extra["max_norm"] = opt.max_norm
        return {**extra, "objective": o.describe(), "objective_units": o.units,
                "window": run.window if isinstance(run.window, str) else list(run.window),
                "speeds_m_s": list(self.speeds), "speeds_kmh": [v * 3.6 for v in self.speeds],
                "n_scenarios": self.n_scenarios, "reduction": o.reduction,
                "temperature": o.temperature if o.reduction == "softmax" else None,
                "force_limit_N": None if unlimited else float(a.force_limit), "tau_s": float(a.tau),
                "period_s": a.period, **a.bandwidth(run.dt), "penalty": o.penalty, "gains": list(self.space.names),
                "gain_units": {n: GAIN_UNITS[n] for n in self.space.names}, "per_actuator": self.per_actuator,
                "bounds": {n: list(b) for n, b in zip(self.space.names, self.space.bounds) if b is not None},
                "optimizer": opt.method, "gradient": opt.gradient, "max_steps": opt.max_steps, "rtol": opt.rtol,
                "learning_rate": opt.learning_rate if opt.method == "adam" else None, "dt_s": run.dt,
                "n_modes": run.n_modes, "groups": self.groups, "entries": self.entries, "n_tracks": self.n_tracks,
                "approach_m": run.approach}


def hardware_json(actuator: vj.Actuator, sensors, n_seeds: int) -> dict:
    """The actuator's rate limit, lag order and bump stop and the sensors, as plain JSON values — only
    those that are set (a problem without them has the keys ``tune.json`` has always carried)."""
    out: dict[str, Any] = {}
    if actuator.rate_limit is not None:
        out["rate_limit_N_s"] = float(actuator.rate_limit)
    if actuator.order != 1:
        out["lag_order"] = actuator.order
    if actuator.bump_stop is not None:
        b = actuator.bump_stop
        out["bump_stop"] = {"clearance_m": float(b.clearance), "stiffness_N_m": float(b.stiffness),
                            "damping_N_s_m": float(b.damping)}
    if sensors is not None:
        out["sensors"] = {"sample_rate_hz": float(sensors.sample_rate), "delay_samples": sensors.delay,
                          "anti_alias_hz": float(sensors.anti_alias_hz), "anti_alias_order": sensors.anti_alias_order,
                          "integrator_hz": float(sensors.integrator_hz), "seed": int(sensors.seed),
                          **{name: {"noise_density": float(ch.noise_density), "bias": float(ch.bias),
                                    "quantum": float(ch.quantum)}
                             for name, ch in (("accelerometer", sensors.accelerometer),
                                              ("deflection", sensors.deflection))}}
    if n_seeds:
        out["n_seeds"] = n_seeds
    return out


class TuneResult(NamedTuple):
    """The outcome of :func:`tune`.

    ``controller``: the tuned controller (best accepted iterate, with its actuator), ready for
    ``vj.simulate``; ``start``: the controller tuning started from; ``history``: per iteration
    ``cost`` [objective units], ``grad_norm`` (of the cost w.r.t. the log-gains), ``evaluations``
    (cumulative cost-and-gradient evaluations), ``accepted``, and ``gains`` ``{name: (iterations,) or
    (iterations, width)}`` (with constraints also ``round``, the augmented-Lagrangian round of each
    iteration, whose ``cost`` is the round's merit: the cost times ``exp ψ``); ``metrics``: ``{"before":
    ..., "after": ...}``, each ``{"cost", "entries": [per (scenario, speed[, track]): speed, scenario
    and every objective term], "mean": {term: mean over entries}}`` (with constraints also
    ``"constraints"``: :func:`tuning.constraints.report`, which says which bind); ``settings``: the
    :class:`Settings`; ``status``: ``"converged"``, ``"max_steps"``, ``"stalled"`` or, when a
    constraint is still violated by more than its tolerance, ``"infeasible"``; ``evaluations``;
    ``rollouts`` = evaluations × entries; ``wall_time`` and ``compile_time`` [s]; ``backoffs``: gain
    halvings applied to make a destabilising start finite; ``rounds``: per augmented-Lagrangian round
    its violations ``g``, multipliers and ρ (empty without constraints).
    """

    controller: Any
    start: Any
    history: dict
    metrics: dict
    settings: Settings
    status: str
    evaluations: int
    rollouts: int
    wall_time: float
    compile_time: float
    backoffs: int
    rounds: tuple = ()

    def generalisation(self) -> dict | None:
        """The tuned controller's cost on the training set and on the validation set (``None`` without
        one), before and after tuning, and the generalisation gap ``validation/training − 1`` after."""
        held = self.metrics.get("validation")
        if held is None:
            return None
        train, val = self.metrics["after"]["cost"], held["after"]["cost"]
        return {"training_before": self.metrics["before"]["cost"], "training": train,
                "validation_before": held["before"]["cost"], "validation": val, "gap": val / train - 1.0}

    def gains(self) -> dict:
        """The tuned gains ``{name: float or list}``."""
        return {n: plain(getattr(self.controller, n)) for n in self.settings.space.names}

    def to_json(self) -> dict:
        """Everything as plain JSON-ready values (non-finite numbers as ``None``)."""
        hist = {k: plain(v) for k, v in self.history.items() if k != "gains"}
        hist["gains"] = {k: plain(v) for k, v in self.history["gains"].items()}
        return {"controller": type(self.controller).__name__, "status": self.status,
                "start_gains": {n: plain(getattr(self.start, n)) for n in self.settings.space.names},
                "tuned_gains": self.gains(), "settings": plain(self.settings.to_json()), "metrics": plain(self.metrics),
                "evaluations": self.evaluations, "rollouts": self.rollouts, "wall_time_s": self.wall_time,
                "compile_time_s": self.compile_time, "backoffs": self.backoffs, "history": hist,
                **({"rounds": [{"violation": r.g.tolist(), "multipliers": r.multipliers.tolist(), "rho": r.rho}
                                for r in self.rounds]} if self.rounds else {})}
