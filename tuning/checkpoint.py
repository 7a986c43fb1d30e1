"""Tuning checkpoints: the optimiser's whole state in one ``.npz``, written atomically, read back safely.

The optimiser step is a pure function of its state, so a run resumed from a checkpoint takes exactly
the iterations the uninterrupted one would have.  A checkpoint carries a *signature* of the problem
(its settings, start, a digest of every array the compiled step sees, the jax/optax versions) and is
refused for any other; it holds numbers and strings only (read with ``allow_pickle=False``).
"""

from __future__ import annotations

import os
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


def load(path, signature: str, template):
    """``(iteration, state, hist, loop)`` from :func:`save`'s file, the state in the structure of
    ``template``; ``ValueError`` if it was written for another problem or is not a checkpoint."""
    try:
        data = io.read_npz(path)
    except (OSError, ValueError, EOFError) as exc:
        raise ValueError(f"checkpoint {str(path)!r} cannot be read: {exc}") from None
    if int(data.get("version", -1)) != VERSION or "signature" not in data:
        raise ValueError(f"checkpoint {str(path)!r} is not a vbi-jax tuning checkpoint (version {VERSION})")
    if str(data["signature"]) != signature:
        raise ValueError(f"checkpoint {str(path)!r} was written for a different tuning problem (settings or start "
                         "gains differ); remove it or run without resume")
    leaves, treedef = jax.tree_util.tree_flatten(template)
    restored = []
    for i, leaf in enumerate(leaves):
        saved = data.get(f"state_{i}")
        if saved is None or saved.shape != np.shape(leaf):
            raise ValueError(f"checkpoint {str(path)!r}: optimiser state leaf {i} has shape "
                             f"{None if saved is None else saved.shape}, expected {np.shape(leaf)}")
        restored.append(jnp.asarray(saved, dtype=jnp.result_type(leaf)))
    hist = {k[5:]: list(v) for k, v in data.items() if k.startswith("hist_")}
    loop = {k[5:]: v for k, v in data.items() if k.startswith("loop_")}
    return int(data["iteration"]), jax.tree_util.tree_unflatten(treedef, restored), hist, loop
