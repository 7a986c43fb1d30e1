"""Test configuration: float64 and strict rank promotion (as diffrax's tests do)."""

import os

os.environ.setdefault("MPLBACKEND", "Agg")
# The CLI's persistent compilation cache stays off in tests (hermetic runs; test_cli turns it on in a
# subprocess of its own).
os.environ["VBI_JAX_CACHE"] = "off"

import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)
jax.config.update("jax_numpy_rank_promotion", "raise")
