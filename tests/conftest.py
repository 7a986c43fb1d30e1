"""Test configuration: float64 and strict rank promotion (as diffrax's tests do), and one persistent
compilation cache for the run."""

import atexit
import os
import shutil
import tempfile

os.environ.setdefault("MPLBACKEND", "Agg")
# The CLI's own cache (in the user's cache folder) stays off in tests; test_cli turns it on in a
# subprocess of its own.
os.environ["VBI_JAX_CACHE"] = "off"
# One persistent compilation cache for this test run, shared by xdist's workers and every subprocess
# they start (CLI runs, notebook kernels, the guide): a program two tests compile is compiled once.  It
# is a fresh folder each run, made by the first process (xdist's controller, before it starts the
# workers, which inherit the variable) and removed when that process exits, so no run depends on an
# earlier one.  `vbi-jax bench`, which measures compilation, turns it off.
if "PYTEST_XDIST_WORKER" not in os.environ and "JAX_COMPILATION_CACHE_DIR" not in os.environ:
    _cache = tempfile.mkdtemp(prefix="vbi-jax-test-xla-")
    os.environ["JAX_COMPILATION_CACHE_DIR"] = _cache
    atexit.register(shutil.rmtree, _cache, ignore_errors=True)
os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0.5")

import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)
jax.config.update("jax_numpy_rank_promotion", "raise")
