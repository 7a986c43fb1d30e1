"""Execute the study notebooks top to bottom and save them with their outputs.

    python notebooks/run.py                 # every notebook, full run, saved in place
    python notebooks/run.py 02_gain_tuning  # one of them
    python notebooks/run.py --quick --out /tmp/nb   # smoke run (VBI_JAX_QUICK=1), saved elsewhere

Needs the ``notebooks`` extra (``pip install -e '.[notebooks]'``: nbclient, nbformat, ipykernel).
A full run stamps the measured wall time into the notebook's ``**Run time:**`` line and its metadata.
"""

from __future__ import annotations

import argparse
import os
import platform
import re
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
QUICK_ENV = "VBI_JAX_QUICK"
RUN_TIME = re.compile(r"^\*\*Run time:\*\*.*$", re.M)
QUICK_CLAUSE = re.compile(r"^\*\*Run time:\*\*.*; ([^;]*?) with `VBI_JAX_QUICK=1`\.$", re.M)


def notebooks(names=()) -> list[Path]:
    """The study notebooks in order, or those whose stem starts with one of ``names``."""
    paths = sorted(HERE.glob("[0-9][0-9]_*.ipynb"))
    if names:
        paths = [p for p in paths if any(p.stem.startswith(n.removesuffix(".ipynb")) for n in names)]
        if not paths:
            raise SystemExit(f"no notebook matches {list(names)}; have {[p.stem for p in sorted(HERE.glob('*.ipynb'))]}")
    return paths


def execute(path: Path, *, quick: bool, out: Path | None = None, timeout: int = 1200) -> tuple[Path, float]:
    """Run one notebook in a fresh kernel (cwd = ``notebooks/``); raise on the first failing cell.

    Saves to ``out / path.name`` (default: in place, full runs only).  Returns (saved path, seconds).
    """
    import nbformat
    from nbclient import NotebookClient

    from vbi_jax import io

    if out is None and quick:
        raise ValueError("a quick run must not overwrite the committed notebook: give out")
    nb = nbformat.read(path, as_version=4)
    previous = os.environ.get(QUICK_ENV)
    os.environ[QUICK_ENV] = "1" if quick else "0"
    try:
        started = time.perf_counter()
        NotebookClient(nb, timeout=timeout, kernel_name="python3",
                       resources={"metadata": {"path": str(HERE)}}).execute()
        seconds = time.perf_counter() - started
    finally:
        if previous is None:
            os.environ.pop(QUICK_ENV, None)
        else:
            os.environ[QUICK_ENV] = previous
    if not quick:
        first = next(c for c in nb.cells if c.cell_type == "markdown")
        # the quick run's figure is not measured here: keep what the line said of it
        said = QUICK_CLAUSE.search(first.source)
        stamp = (f"**Run time:** {seconds / 60:.1f} min for the full run ({seconds:.0f} s, measured by "
                 f"`python notebooks/run.py` on a {os.cpu_count()}-core {platform.machine()} CPU); "
                 f"{said.group(1) if said else 'about a minute'} with `VBI_JAX_QUICK=1`.")
        first.source = RUN_TIME.sub(stamp, first.source)
    nb.metadata["vbi_jax"] = {"quick": quick, "wall_time_s": round(seconds, 1)}
    target = (out / path.name) if out is not None else path
    io.ensure_dir(target.parent)
    io.write_text_atomic(target, nbformat.writes(nb))
    return target, seconds


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("names", nargs="*", help="notebook name prefixes (default: all)")
    parser.add_argument("--quick", action="store_true", help=f"smoke run ({QUICK_ENV}=1); needs --out")
    parser.add_argument("--out", type=Path, help="folder to save the executed notebooks in (default: in place)")
    args = parser.parse_args(argv)
    if args.quick and args.out is None:
        parser.error("--quick needs --out (the committed notebooks carry the full run)")
    for path in notebooks(args.names):
        print(f"{path.name}: running ({'quick' if args.quick else 'full'}) ...", flush=True)
        target, seconds = execute(path, quick=args.quick, out=args.out)
        print(f"{path.name}: {seconds:.0f} s -> {target}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
