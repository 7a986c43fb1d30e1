"""Input checks that run on concrete values before anything is compiled.

Every check names the parameter, the offending value and the accepted range.
Values that are JAX tracers (a parameter being differentiated or vmapped) are
skipped: they were checked when the concrete pytree was built.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import jax
import numpy as np


def is_concrete(value: Any) -> bool:
    """True if ``value`` holds no tracer (so it can be inspected now)."""
    return not any(isinstance(leaf, jax.core.Tracer) for leaf in jax.tree_util.tree_leaves(value))


REAL_KINDS = "iuf"
"""numpy dtype kinds a real parameter may have: integers and floats — not bools, complex numbers,
strings or objects, which ``float()`` would silently convert (``True`` → 1.0, ``1+2j`` → 1.0 with a
warning, ``"80"`` → 80.0) while the original went on into the computation."""


def _as_array(name: str, value: Any) -> np.ndarray:
    """``value`` as a float array, refusing any value that is not real numbers as it stands."""
    try:
        kind = np.asarray(value).dtype.kind
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name} must be a real number or array of numbers, got {value!r}") from exc
    if kind not in REAL_KINDS or isinstance(value, type):
        what = {"b": "a bool", "c": "a complex number", "U": "a string", "S": "bytes"}.get(kind, type(value).__name__)
        raise ValueError(f"{name} must be a real number or array of numbers (int or float), got {what}: {value!r}")
    return np.asarray(value, dtype=float)


def _fmt(arr: np.ndarray) -> str:
    return repr(arr.item()) if arr.ndim == 0 else np.array2string(arr, precision=6)


def check_real(name: str, value: Any, *, lower: float | None = None, upper: float | None = None,
               lower_open: bool = False, upper_open: bool = False, allow_inf: bool = False) -> None:
    """Raise ``ValueError`` unless every element of ``value`` is finite and in range.

    The range is ``lower <= value <= upper`` (strict where ``*_open``); ``allow_inf`` admits ``+inf``
    (a limit that is explicitly absent).
    """
    if not is_concrete(value):
        return
    arr = _as_array(name, value)
    rng = str(Range(lower, upper, lower_open, upper_open, allow_inf))
    if allow_inf:
        arr = np.where(np.isposinf(arr), np.finfo(float).max, arr)
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be {'a number' if allow_inf else 'finite and'} in {rng}, got {_fmt(arr)}")
    if lower is not None and (np.any(arr <= lower) if lower_open else np.any(arr < lower)):
        raise ValueError(f"{name} must be in {rng}, got {_fmt(arr)}")
    if upper is not None and (np.any(arr >= upper) if upper_open else np.any(arr > upper)):
        raise ValueError(f"{name} must be in {rng}, got {_fmt(arr)}")


@dataclasses.dataclass(frozen=True)
class Range:
    """An accepted interval for a real parameter (every element of it): ``lower <= value <= upper``,
    strict where ``*_open``; ``allow_inf`` admits ``+inf`` (a limit that is explicitly absent).

    One declaration serves both checks: :meth:`check` raises on concrete values before anything is
    compiled; its traced twin, :func:`vbi_jax.admissible.first_invalid`, tests the same bounds inside a
    rollout and turns a value outside them into the run status ``"invalid parameter"``."""

    lower: float | None = None
    upper: float | None = None
    lower_open: bool = False
    upper_open: bool = False
    allow_inf: bool = False

    def check(self, name: str, value: Any) -> None:
        """``ValueError`` naming ``name``, the value and the range, unless ``value`` lies in it (concrete
        values; tracers pass)."""
        check_real(name, value, lower=self.lower, upper=self.upper, lower_open=self.lower_open,
                   upper_open=self.upper_open, allow_inf=self.allow_inf)

    def __str__(self) -> str:
        lo = "-inf" if self.lower is None else f"{self.lower:g}"
        hi = "inf" if self.upper is None else f"{self.upper:g}"
        closed_hi = not (self.upper_open or self.upper is None) or self.allow_inf
        return f"{'(' if self.lower_open or self.lower is None else '['}{lo}, {hi}{']' if closed_hi else ')'}"


REAL = Range()
"""Any finite real number."""
NONNEGATIVE = Range(lower=0.0)
"""Finite and >= 0."""
POSITIVE = Range(lower=0.0, lower_open=True)
"""Finite and > 0."""


def check_ranges(obj: Any, owner: str | None = None) -> None:
    """Check every field ``obj``'s class lists in its ``RANGES`` (``{field: Range}``; ``None`` values
    are absent options and pass), naming each ``owner.field`` (default: the class's name)."""
    owner = type(obj).__name__ if owner is None else owner
    for field, accepted in type(obj).RANGES.items():
        value = getattr(obj, field)
        if value is not None:
            accepted.check(f"{owner}.{field}", value)


def check_scalar(name: str, value: Any, what: str = "a scalar") -> None:
    """``value`` must be 0-dimensional (where concrete)."""
    if is_concrete(value) and np.ndim(value) != 0:
        raise ValueError(f"{name} must be {what}, got shape {np.shape(value)}")


def check_positive(name: str, value: Any) -> None:
    """Finite and strictly positive."""
    check_real(name, value, lower=0.0, lower_open=True)


def check_nonnegative(name: str, value: Any) -> None:
    """Finite and >= 0."""
    check_real(name, value, lower=0.0)


def check_int(name: str, value: Any, *, lower: int, upper: int | None = None) -> int:
    """An integer in ``[lower, upper]``; returns it as ``int``."""
    rng = f"[{lower}, inf)" if upper is None else f"[{lower}, {upper}]"
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        if isinstance(value, float) and math.isfinite(value) and value == int(value):
            value = int(value)
        else:
            raise ValueError(f"{name} must be an integer in {rng}, got {value!r}")
    value = int(value)
    if value < lower or (upper is not None and value > upper):
        raise ValueError(f"{name} must be an integer in {rng}, got {value}")
    return value


def whole_number(ratio: float) -> int | None:
    """``ratio`` as a positive whole number (to 1e-6 relative: a period that is a multiple of a time step
    computed in floating point), or ``None`` if it is not one."""
    n = round(ratio)
    return n if n >= 1 and abs(ratio - n) <= 1e-6 * max(1.0, ratio) else None


def check_choice(name: str, value: Any, choices: tuple[str, ...]) -> str:
    """One of ``choices``."""
    if value not in choices:
        raise ValueError(f"{name} must be one of {', '.join(repr(c) for c in choices)}; got {value!r}")
    return value
