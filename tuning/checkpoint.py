"""Tuning checkpoints: the optimiser's whole state in one ``.npz``, written atomically, read back safely.

The optimiser step is a pure function of its state, so a run resumed from a checkpoint takes exactly
the iterations the uninterrupted one would have.  A checkpoint carries a *signature* of the problem
(its settings, start, a digest of every array the compiled step sees, the jax/optax versions) and is
refused for any other; it holds numbers and strings only (read with ``allow_pickle=False``).
"""

from __future__ import annotations

import os
import zipfile
import zlib
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from vbi_jax import io
from vbi_jax.validate import check_int

VERSION = 1


class Checkpoint(NamedTuple):
    """Where and how often :func:`tuning.tune` saves its state: ``path`` (a ``.npz`` file), ``every``
    iterations (≥ 1; and after the start and at the end), and ``resume``: continue from ``path`` if it
    exists (it must have been written for the same problem)."""

    path: Any
    every: int = 5
    resume: bool = False

    def checked(self) -> "Checkpoint":
        """``self`` validated (``ValueError`` by name)."""
        if not isinstance(self.path, (str, os.PathLike)):
            raise ValueError(f"Checkpoint.path must be a file path, got {self.path!r}")
        if not isinstance(self.resume, bool):
            raise ValueError(f"Checkpoint.resume must be True or False, got {self.resume!r}")
        return self._replace(every=check_int("Checkpoint.every", self.every, lower=1))

    def exists(self) -> bool:
        return os.path.exists(self.path)


def save(path, signature: str, iteration: int, state, hist: dict, loop: dict) -> None:
    """The host loop's complete state after ``iteration``, atomically, as one ``.npz`` (no pickles):
    the jitted step's state leaves, the history so far and the stopping bookkeeping."""
    arrays = {f"state_{i}": np.asarray(leaf) for i, leaf in enumerate(jax.tree_util.tree_leaves(state))}
    arrays.update({f"hist_{k}": np.stack(v) for k, v in hist.items()})
    arrays.update({f"loop_{k}": np.asarray(v) for k, v in loop.items()})
    io.write_npz(path, version=VERSION, signature=np.asarray(signature), iteration=iteration, **arrays)


HISTORY = ("cost", "grad_norm", "theta", "evaluations", "accepted")
"""The history a checkpoint carries, one row per iteration from the start."""
BOOKKEEPING = ("best_theta", "best_value", "status", "active", "calm", "rejected", "prev", "backoffs", "compile_time")
"""The stopping bookkeeping a checkpoint carries (:func:`tuning.loop.run`'s ``loop``)."""


def _read(path) -> dict:
    """Every array of the file, or one ``ValueError`` line naming it: missing, not a zip archive,
    truncated or CRC-damaged (``np.load`` reads lazily: every member is read here)."""
    try:
        return io.read_npz(path)
    except (zipfile.BadZipFile, zlib.error) as exc:
        raise ValueError(f"checkpoint {str(path)!r} is damaged (not a complete zip archive: {exc}); "
                         "remove it or run without resume") from None
    except (OSError, ValueError, EOFError, KeyError) as exc:
        raise ValueError(f"checkpoint {str(path)!r} cannot be read: {exc}") from None


def load(path, signature: str, template, max_steps: int | None = None):
    """``(iteration, state, hist, loop)`` from :func:`save`'s file, the state in the structure of
    ``template``; one ``ValueError`` line naming the file if it was written for another problem, is not
    a checkpoint, is damaged, lacks an array, holds one of the wrong shape or kind, a non-finite optimiser
    state, or an iteration outside ``[0, max_steps]``."""
    data = _read(path)
    where = f"checkpoint {str(path)!r}"
    version = data.get("version")
    if version is None or version.shape != () or version.dtype.kind not in "iu" or int(version) != VERSION \
            or "signature" not in data:
        raise ValueError(f"{where} is not a vbi-jax tuning checkpoint (version {VERSION})")
    if str(data["signature"]) != signature:
        raise ValueError(f"{where} was written for a different tuning problem (settings or start "
                         "gains differ); remove it or run without resume")
    iteration = data.get("iteration")
    upper = "" if max_steps is None else f", {max_steps}"
    if iteration is None or iteration.shape != () or iteration.dtype.kind not in "iu" or int(iteration) < 0 or (
            max_steps is not None and int(iteration) > max_steps):
        raise ValueError(f"{where}: iteration must be a whole number in [0{upper}], got "
                         f"{None if iteration is None else iteration.tolist()!r}")
    done = int(iteration)
    leaves, treedef = jax.tree_util.tree_flatten(template)
    restored = []
    for i, leaf in enumerate(leaves):
        saved = _array(data, f"state_{i}", where, np.shape(leaf), np.dtype(jnp.result_type(leaf)).kind)
        if saved.dtype.kind == "f" and not np.all(np.isfinite(saved)):
            raise ValueError(f"{where}: optimiser state leaf {i} is not finite")
        restored.append(jnp.asarray(saved, dtype=jnp.result_type(leaf)))
    hist = {k: list(_array(data, f"hist_{k}", where, None, None, rows=done + 1)) for k in HISTORY}
    loop = {k: _array(data, f"loop_{k}", where, None, None) for k in BOOKKEEPING}
    for k in ("best_theta", "best_value"):
        if loop[k].dtype.kind != "f" or not np.all(np.isfinite(loop[k])):
            raise ValueError(f"{where}: loop_{k} must hold finite numbers")
    return done, jax.tree_util.tree_unflatten(treedef, restored), hist, loop


def _array(data: dict, key: str, where: str, shape, kind, rows: int | None = None) -> np.ndarray:
    """``data[key]``, checked: present, of ``shape`` (``None``: any) and dtype kind ``kind`` (a numpy
    kind letter, signed and unsigned integers alike; ``None``: any), with ``rows`` leading rows."""
    saved = data.get(key)
    if saved is None:
        raise ValueError(f"{where}: the array {key!r} is missing")
    if shape is not None and saved.shape != tuple(shape):
        raise ValueError(f"{where}: {key} has shape {saved.shape}, expected {tuple(shape)}")
    if kind is not None and not (saved.dtype.kind == kind or {kind, saved.dtype.kind} <= {"i", "u"}):
        raise ValueError(f"{where}: {key} has dtype {saved.dtype}, expected kind {kind!r}")
    if rows is not None and (saved.ndim == 0 or saved.shape[0] != rows):
        raise ValueError(f"{where}: {key} has {saved.shape[0] if saved.ndim else 0} rows, expected {rows} "
                         "(one per iteration from the start)")
    return saved
