"""The host loop around the compiled optimiser step: the start's back-off, stopping, history,
checkpoints and progress.

:func:`run` evaluates the start (backing the gains off by factors of 2 towards the passive system,
which is stable, while its cost is not finite), then calls the jitted step of
:mod:`tuning.optimize` until every member of the batch has converged, stalled or used its
iterations, keeping the best accepted iterate of each.
"""

from __future__ import annotations

import math
import sys
import time
from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from . import checkpoint as ckpt
from . import problem
from .optimize import Method, compiled_batched_step, compiled_step, init_state, strong, tree_where


def costs(log_values):
    """The costs from the log-costs the step works on (an overflow, e.g. a constraint's steep penalty
    far outside its limit, is ``inf`` without a warning)."""
    with np.errstate(over="ignore"):
        return np.exp(log_values)


def grad_norms(grads) -> np.ndarray:
    """Euclidean norms along the last axis of ``grads`` (B, n).  A row whose squares overflow (entries past
    1e154: a step into a destabilised loop) or underflow is scaled by its largest entry first, so that its
    finite norm is not ``inf`` (or 0); the others are ``np.linalg.norm``'s, to the bit.  A row holding
    ``inf`` has an infinite norm, one holding ``nan`` a ``nan`` norm."""
    g = np.asarray(grads, dtype=float)
    with np.errstate(over="ignore", under="ignore"):
        norms = np.linalg.norm(g, axis=-1)
    peak = np.abs(g).max(axis=-1, initial=0.0)
    rescale = np.isfinite(peak) & (peak > 0) & ((norms == np.inf) | (norms == 0))
    if rescale.any():
        scale = np.where(rescale, peak, 1.0)
        norms = np.where(rescale, scale * np.linalg.norm(g / scale[..., None], axis=-1), norms)
    return norms


class Outcome(NamedTuple):
    """What :func:`run` returns (leading axis B for a batch of problems).

    ``theta``: the best accepted coordinates; ``value``: their cost in the problem's units;
    ``history``: per iteration ``cost`` (B,), ``grad_norm`` (of the log-cost),
    ``theta`` (B, n), ``evaluations`` (cumulative), ``accepted``; ``status`` per member:
    ``"converged"``, ``"max_steps"`` or ``"stalled"``; ``backoffs``: gain halvings needed
    to make the start finite; ``wall_time`` [s]; ``compile_time`` [s] of the first step call.
    """

    theta: np.ndarray
    value: np.ndarray
    history: dict
    status: list
    backoffs: np.ndarray
    wall_time: float
    compile_time: float


class Stopping(NamedTuple):
    """When a member stops: ``rtol`` relative improvement of an accepted step for ``patience`` steps,
    a gradient norm below ``gtol`` (of the log-cost), ``max_rejections`` rejected steps in a row, or
    ``max_steps``.  L-BFGS stops (converged) at a rejected step from a fresh state: the first
    iteration's, or the one after a rejection, which reset the memory (no decrease along the L-BFGS
    direction nor along the gradient; a further step would repeat that search exactly)."""

    max_steps: int
    rtol: float
    gtol: float = 1e-9
    patience: int = 1
    max_rejections: int = 8


class Driver(NamedTuple):
    """The compiled step bound to one problem: ``call(state, active)``, ``col(x)`` (the host view
    (B, ...)), the batch ``size`` and the method."""

    call: Callable
    col: Callable
    size: int
    method: Method


def _driver(data, structure, method: Method, batched: bool, size: int) -> Driver:
    fn = compiled_batched_step if batched else compiled_step

    def call(state, active):
        # Strongly typed inputs every time: a weakly typed leaf (a Python scalar turned array) in one
        # call and a strong one in the next would compile the step twice.
        return fn(strong(state), strong(data), jnp.asarray(active if batched else active[0], bool),
                  structure=structure, method=method)

    def col(x):
        return np.asarray(x).reshape(size, *np.shape(x)[1 if batched else 0:])

    return Driver(call, col, size, method)


def _start(d: Driver, theta0, batched: bool, max_backoff: int, started: float):
    """Evaluate the start (a zero gradient makes the first step a pure evaluation), backing non-finite
    members off towards smaller gains; returns the state, the evaluations, the back-offs and the time
    [s] from ``started`` to the end of the first call (the compilation and one evaluation)."""
    make = jax.vmap(lambda th: init_state(d.method, th)) if batched else (lambda th: init_state(d.method, th))
    backoffs = np.zeros(d.size, int)
    state = d.call(make(theta0), np.ones(d.size, bool))
    jax.block_until_ready(state.value)
    compile_time = time.perf_counter() - started
    evaluations = d.col(state.evaluations).copy()
    while True:
        bad = ~np.isfinite(d.col(state.value))
        if not bad.any() or backoffs.max() >= max_backoff:
            break
        shift = jnp.asarray(np.where(bad, math.log(2.0), 0.0))
        fresh = d.call(make(state.theta - (shift[:, None] if batched else shift[0])), bad)
        backoffs += bad
        evaluations += d.col(fresh.evaluations)
        state = tree_where(jnp.asarray(bad if batched else bad[0]), fresh, state)
    if not np.all(np.isfinite(d.col(state.value))):
        raise FloatingPointError(f"the cost is not finite at the start even after {max_backoff} halvings of "
                                 f"the gains; check the model and the controller")
    fresh_opt = (jax.vmap(lambda th: init_state(d.method, th).opt_state)(state.theta) if batched
                 else init_state(d.method, state.theta).opt_state)
    state = state._replace(opt_state=fresh_opt,
                           evaluations=jnp.asarray(evaluations if batched else evaluations[0], jnp.int32))
    return state, evaluations, backoffs, compile_time


def run(theta0, data: problem.Data, structure: problem.Structure, method: Method, stopping: Stopping, *,
        max_backoff: int = 40, batched: bool = False, callback: Callable | None = None,
        checkpoint: ckpt.Checkpoint | None = None, signature: str = "") -> Outcome:
    """Minimise the problem's cost from ``theta0`` ((n,), or (B, n) with ``batched`` and ``data``'s
    leaves stacked along a leading B axis) until ``stopping`` says so.
    ``callback(iteration, cost (B,), theta (B, n), evaluations (B,))`` is called after every step.

    ``checkpoint``: the loop's whole state is written to its path (atomically) after the start, every
    ``every`` iterations and at the end; with ``resume`` the run continues from that file if it exists
    (it must carry the same ``signature``, a description of the problem): the step is a pure function
    of the saved state, so the resumed run takes exactly the iterations the uninterrupted one would have."""
    start = time.perf_counter()
    theta0 = jnp.asarray(theta0, dtype=float)
    d = _driver(data, structure, method, batched, theta0.shape[0] if batched else 1)
    if checkpoint is not None and checkpoint.resume and checkpoint.exists():
        template = strong(jax.vmap(lambda th: init_state(method, th))(theta0) if batched else init_state(method, theta0))
        done, state, hist, loop = ckpt.load(checkpoint.path, signature, template, stopping.max_steps)
        return _iterate(d, state, stopping, callback, start, hist, loop, done, checkpoint, signature)
    state, evaluations, backoffs, compile_time = _start(d, theta0, batched, max_backoff, start)
    hist = {"cost": [costs(d.col(state.value))], "grad_norm": [grad_norms(d.col(state.grad))],
            "theta": [d.col(state.theta)], "evaluations": [evaluations.copy()], "accepted": [np.ones(d.size, bool)]}
    best_theta, best_value = d.col(state.theta).copy(), d.col(state.value).copy()
    loop = {"best_theta": best_theta, "best_value": best_value, "status": np.asarray(["max_steps"] * d.size),
            "active": np.ones(d.size, bool), "calm": np.zeros(d.size, int), "rejected": np.zeros(d.size, int),
            "prev": best_value.copy(), "backoffs": backoffs, "compile_time": np.asarray(compile_time)}
    if callback:
        callback(0, costs(best_value), best_theta, evaluations)
    if checkpoint is not None:
        ckpt.save(checkpoint.path, signature, 0, state, hist, loop)
    return _iterate(d, state, stopping, callback, start, hist, loop, 0, checkpoint, signature)


def _iterate(d: Driver, state, stopping: Stopping, callback, start, hist, loop, done, checkpoint,
             signature) -> Outcome:
    """The iterations after ``done`` (0: after the start), with the bookkeeping ``loop`` (see :func:`run`)."""
    book = {k: np.array(v) for k, v in loop.items()}
    status = [str(x) for x in book.pop("status")]
    hist = {k: list(v) for k, v in hist.items()}
    for it in range(done + 1, stopping.max_steps + 1):
        if not book["active"].any():
            break
        state = d.call(state, book["active"])
        value, ok = d.col(state.value), d.col(state.accepted)
        gnorm = grad_norms(d.col(state.grad))
        theta_now, evaluations = d.col(state.theta), d.col(state.evaluations)
        for i in np.flatnonzero(book["active"]):
            status[i] = _judge(book, i, bool(ok[i]), value[i], gnorm[i], theta_now[i], stopping, d.method,
                               it == 1) or status[i]
        for key, v in (("cost", costs(value)), ("grad_norm", gnorm), ("theta", theta_now),
                       ("evaluations", evaluations.copy()), ("accepted", ok.copy())):
            hist[key].append(v)
        if callback:
            callback(it, costs(value), theta_now, evaluations)
        if checkpoint is not None and (it % checkpoint.every == 0 or not book["active"].any()
                                       or it == stopping.max_steps):
            ckpt.save(checkpoint.path, signature, it, state, hist, dict(book, status=np.asarray(status)))
    return Outcome(theta=book["best_theta"], value=costs(book["best_value"]),
                   history={k: np.stack(v) for k, v in hist.items()}, status=status, backoffs=book["backoffs"],
                   wall_time=time.perf_counter() - start, compile_time=float(book["compile_time"]))


def _judge(book: dict, i: int, ok: bool, value, gnorm, theta, stopping: Stopping, method: Method,
           first: bool) -> str | None:
    """Update member ``i``'s bookkeeping after a step (``first``: the loop's first iteration, from the
    start's fresh optimiser state); its new status if it stops, else None."""
    if ok:
        book["rejected"][i] = 0
        rel = -np.expm1(value - book["prev"][i])  # relative improvement of the cost (values are logs)
        book["calm"][i] = book["calm"][i] + 1 if rel < stopping.rtol else 0
        book["prev"][i] = value
        if value < book["best_value"][i]:
            book["best_value"][i], book["best_theta"][i] = value, theta
        if book["calm"][i] >= stopping.patience or gnorm < stopping.gtol:
            book["active"][i] = False
            return "converged"
        return None
    book["rejected"][i] += 1
    if book["rejected"][i] >= stopping.max_rejections:
        book["active"][i] = False
        return "stalled"
    if method.name == "lbfgs" and (book["rejected"][i] >= 2 or first):
        # A rejected step resets L-BFGS's memory, so the next one searches along the gradient; a step
        # from that fresh state (or from the start's) is a function of the point alone, and once it is
        # rejected, another from the same point would repeat it to the last bit.
        book["active"][i] = False
        return "converged"  # no decrease along the L-BFGS direction nor the gradient
    return None


class Progress:
    """A one-line progress report on stderr: iteration, cost, gains, elapsed time and an upper bound
    of the time left (at ``max_steps`` iterations); ``\\r``-updated on a terminal."""

    def __init__(self, names, units: str, max_steps: int, values_of: Callable, enabled: bool = True, stream=None):
        self.names, self.units, self.max_steps, self.values_of = names, units, max_steps, values_of
        self.enabled = enabled
        self.stream = stream or sys.stderr
        self.start = self.first = time.perf_counter()
        self.tty = getattr(self.stream, "isatty", lambda: False)()

    def __call__(self, it, cost, theta, evaluations):
        if not self.enabled:
            return
        gains = self.values_of(theta[0])
        text = "  ".join(f"{n}={np.asarray(gains[n]).ravel()[0]:.4g}" for n in self.names)
        now = time.perf_counter()
        if it == 0:
            self.first = now  # the start's evaluation includes compilation: iterations are timed after it
        elapsed = now - self.start
        per = (now - self.first) / it if it else None
        eta = f"eta ≤ {per * (self.max_steps - it):.0f} s" if per is not None else "eta ?"
        line = (f"tune it {it:3d}/{self.max_steps}  cost {cost[0]:.6g} {self.units}  {text}  "
                f"evals {int(evaluations[0])}  {elapsed:.1f} s, {eta}")
        self.stream.write(("\r" + line) if self.tty else (line + "\n"))
        self.stream.flush()

    def close(self):
        if self.enabled and self.tty:
            self.stream.write("\n")
            self.stream.flush()

