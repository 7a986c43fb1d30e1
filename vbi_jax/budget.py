"""Resource bounds, checked before anything is compiled: the memory a time history takes, the steps a
sweep or a tuning evaluation runs, the steps one crossing may count."""

from __future__ import annotations

from .validate import check_positive

MAX_CROSSING_STEPS = 2**31 - 2
"""The most steps of one crossing: the rollout counts steps in int32."""

HISTORY_BUDGET = 8e9
"""[bytes] the largest time history kept by default (``simulate``'s and ``sweep``'s ``max_bytes``)."""
STEP_BUDGET = 1e9
"""The most entry-steps one sweep, or one tuning evaluation, runs by default (``max_steps``): about
25 minutes of the paper's bogie at 1.5 µs per step on this project's CPU, 500× the paper's 143-speed
sweep; below 2³¹, so that no crossing overflows the rollout's int32 step counters."""


def sample_bytes(vehicle, n_modes: int) -> float:
    """An upper bound [bytes] on one sample of a :class:`~vbi_jax.History`: 8 bytes × (8 per body DOF,
    axle and actuator, 4 per mode, 16); within 1.4× of the actual for the bogie and the 32-axle train."""
    return 8.0 * (8 * (vehicle.n_dofs + vehicle.n_axles + vehicle.n_actuators) + 4 * n_modes + 16)


def check_budget(what: str, steps: float, max_steps: float, history: float = 0.0,
                 max_bytes: float = HISTORY_BUDGET) -> None:
    """Refuse work of ``steps`` entry-steps over ``max_steps``, or time histories of ``history`` bytes
    over ``max_bytes``, before anything is compiled, saying what to do instead."""
    check_positive("max_steps", max_steps)
    check_positive("max_bytes", max_bytes)
    if steps > max_steps:
        raise ValueError(f"{what} needs {steps:.3g} steps in all, over max_steps = {max_steps:.3g}: shorten "
                         "Run.duration, raise Run.dt, run fewer entries, or pass a larger max_steps")
    if history > max_bytes:
        raise ValueError(f"{what}: its time histories need about {history / 1e9:.3g} GB, over max_bytes = "
                         f"{max_bytes / 1e9:.3g} GB: shorten Run.duration, raise Run.dt, pass a larger max_bytes, "
                         "or keep only the metrics (histories=False: memory independent of the steps)")
