"""The comfort-versus-force front: one tuning problem per force limit.

Every member is the same problem (same entries, objective and start) with a different actuator
force limit, which is traced data, so one compilation serves them all.  They run one after the
other, or (``vectorize=True``) as one batch with the optimiser step ``jax.vmap``-ed over the members,
a converged member frozen (its step masked) while the others go on.
"""

from __future__ import annotations

import dataclasses
import sys
import time
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

import vbi_jax as vj

from . import loop, problem
from .measure import METRIC_NAMES
from .tuner import concrete, prepare, stopping, tune


class ParetoResult(NamedTuple):
    """``force_limits`` (P,) [N]; ``controllers``: the tuned controller per limit; ``gains``
    ``{name: (P,) or (P, width)}``; ``cost`` (P,) the objective (mean over entries);
    ``rms_body_acc``, ``max_force`` (P,) (means over entries, the axes of the front);
    ``status`` per member; ``evaluations`` (P,); ``wall_time`` [s]; ``settings`` (JSON values)."""

    force_limits: np.ndarray
    controllers: list
    gains: dict
    cost: np.ndarray
    rms_body_acc: np.ndarray
    max_force: np.ndarray
    status: list
    evaluations: np.ndarray
    wall_time: float
    settings: dict

    def to_json(self) -> dict:
        return {"force_limits_N": self.force_limits.tolist(),
                "gains": {k: np.asarray(v).tolist() for k, v in self.gains.items()},
                "cost": self.cost.tolist(), "rms_body_acc_m_s2": self.rms_body_acc.tolist(),
                "max_force_N": self.max_force.tolist(), "status": list(self.status),
                "evaluations": self.evaluations.tolist(), "wall_time_s": self.wall_time, "settings": self.settings}


def _with_limit(controller, limit):
    return dataclasses.replace(controller, actuator=dataclasses.replace(controller.actuator, force_limit=limit))


def pareto(vehicle, bridge, controller, *, speeds, force_limits, vectorize: bool = False, progress: bool = False,
           **kwargs) -> ParetoResult:
    """Tune ``controller`` once per entry of ``force_limits`` [N] (each > 0, finite), its actuator's
    limit replaced by each in turn.

    The other keyword arguments are those of :func:`tuning.tune` (``run``, ``objective``, ``gains``,
    ``optimizer``, …).  ``vectorize``: run the members as one ``jax.vmap``-ed batch (one compiled
    step for all; on an accelerator the batch runs side by side) instead of one after the other
    (the same compiled step reused, the limit being traced data).  On this project's 2-core CPU the
    sequential loop was measured ~3.6× faster for L-BFGS (56 s against 202 s for six limits): the
    batched line searches run in lockstep until the slowest member's has finished
    (``benchmarks/tune_gains.py --pareto``).
    """
    start = time.perf_counter()
    limits = np.atleast_1d(np.asarray(force_limits, dtype=float))
    if limits.ndim != 1 or limits.size == 0:
        raise ValueError("force_limits must be a non-empty 1-D sequence of limits [N]")
    if not np.all(np.isfinite(limits)) or np.any(limits <= 0):
        raise ValueError(f"force_limits must all be finite and > 0 [N], got {limits.tolist()}")
    if not isinstance(getattr(controller, "actuator", None), vj.Actuator):
        raise ValueError(f"controller must be a PID, SMC or Skyhook to be tuned, got {type(controller).__name__}")
    if vectorize and kwargs.get("constraints"):
        raise ValueError("pareto(vectorize=True) takes no constraints (the batched step has no rounds of the "
                         "augmented Lagrangian); use vectorize=False, which runs tune per limit")
    prep = prepare(vehicle, bridge, _with_limit(controller, float(limits[0])), speeds=speeds, **kwargs)
    settings = dict(prep.settings.to_json(), force_limit_N=None, force_limits_N=limits.tolist(),
                    vectorize=bool(vectorize))
    if not vectorize:
        results = []
        for i, lim in enumerate(limits):
            r = tune(vehicle, bridge, _with_limit(controller, float(lim)), speeds=speeds, **kwargs)
            if progress:
                sys.stderr.write(f"pareto {i + 1}/{limits.size}: limit {lim:g} N  cost "
                                 f"{r.metrics['after']['cost']:.4g}  ({r.evaluations} evaluations, "
                                 f"{time.perf_counter() - start:.0f} s)\n")
            results.append(r)
        controllers = [r.controller for r in results]
        return ParetoResult(
            force_limits=limits, controllers=controllers,
            gains={n: np.stack([np.asarray(getattr(c, n)) for c in controllers]) for n in prep.space.names},
            cost=np.array([r.metrics["after"]["mean"]["objective"] for r in results]),
            rms_body_acc=np.array([r.metrics["after"]["mean"]["rms_body_acc"] for r in results]),
            max_force=np.array([r.metrics["after"]["mean"]["max_force"] for r in results]),
            status=[r.status for r in results], evaluations=np.array([r.evaluations for r in results]),
            wall_time=time.perf_counter() - start, settings=settings)

    size = limits.size
    data = jax.tree_util.tree_map(lambda x: jnp.broadcast_to(jnp.asarray(x), (size,) + jnp.shape(x)), prep.data)
    # One controller per limit (built under vmap, where the limit is traced and validation is skipped:
    # every limit was checked above).
    template = jax.vmap(lambda lim: _with_limit(prep.data.template, lim))(jnp.asarray(limits))
    data = data._replace(template=template)
    theta0 = np.broadcast_to(prep.space.coordinates(prep.template), (size, prep.space.size))

    def report(it, cost, theta, evaluations):
        if progress:
            sys.stderr.write(f"pareto it {it:3d}  cost {', '.join(f'{c:.4g}' for c in cost)}\n")

    out = loop.run(theta0, data, prep.structure, prep.method, stopping(prep.settings.optimizer), batched=True,
                   callback=report)
    evaluate = jax.jit(jax.vmap(problem.entry_values, in_axes=(0, 0, None, None)), static_argnums=(2, 3))
    j, _, terms = evaluate(jnp.asarray(out.theta), data, prep.structure, METRIC_NAMES)
    controllers = []
    for i in range(size):
        member = jax.tree_util.tree_map(lambda x: x[i], data.template)
        controllers.append(concrete(prep.space.controller(member, jnp.asarray(out.theta[i]))))
    gains = {n: np.stack([np.asarray(getattr(c, n)) for c in controllers]) for n in prep.space.names}
    return ParetoResult(force_limits=limits, controllers=controllers, gains=gains,
                        cost=np.asarray(j).mean(axis=1), rms_body_acc=np.asarray(terms["rms_body_acc"]).mean(axis=1),
                        max_force=np.asarray(terms["max_force"]).mean(axis=1), status=out.status,
                        evaluations=out.history["evaluations"][-1], wall_time=time.perf_counter() - start,
                        settings=settings)
