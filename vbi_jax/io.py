"""Results files written atomically (temporary name, then rename), with provenance."""

from __future__ import annotations

import contextlib
import csv
import io
import json
import os
import platform
import signal
import subprocess
import sys
import tempfile
import threading
from pathlib import Path
from typing import Any, Iterable, Sequence

import jax
import numpy as np

from .version import __version__


def ensure_dir(path: str | os.PathLike) -> Path:
    """Create ``path`` (and parents); a clear error if it cannot be written."""
    p = Path(path)
    try:
        p.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ValueError(f"output directory {str(p)!r} cannot be created: {exc.strerror}") from exc
    if not os.access(p, os.W_OK):
        raise ValueError(f"output directory {str(p)!r} is not writable")
    return p


def write_bytes_atomic(path: str | os.PathLike, data: bytes) -> Path:
    """Write ``data`` to ``path`` via a temporary file in the same directory and ``os.replace``."""
    path = Path(path)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    return path


def check_outputs(folder: str | os.PathLike, names: Sequence[str]) -> Path:
    """Refuse, before any work and without creating anything, a result set that could not be written:
    ``folder`` (existing or to be made) must lie under a writable directory with no file in its way, and
    none of its ``names`` may be a directory.  Returns ``folder`` as a Path."""
    p = Path(folder)
    for ancestor in (p, *p.parents):
        if ancestor.exists():
            if not ancestor.is_dir():
                raise ValueError(f"output directory {str(p)!r} cannot be created: {str(ancestor)!r} is a file")
            if not os.access(ancestor, os.W_OK | os.X_OK):
                raise ValueError(f"output directory {str(p)!r} is not writable ({str(ancestor)!r})")
            break
    for name in names:
        if (p / name).is_dir():
            raise ValueError(f"output file {str(p / name)!r} is a directory; remove it or choose another --out")
    return p


def write_set(folder: str | os.PathLike, files: dict[str, bytes]) -> list[Path]:
    """A result set: every file of ``files`` (name → contents) into ``folder`` (made if need be), each
    atomically, with SIGINT and SIGTERM held back until the last one is in place — so an interrupted run
    leaves the previous set or the new one, never a mix of both (the interrupt is delivered right after)."""
    out = ensure_dir(check_outputs(folder, list(files)))
    for parent in sorted({(out / name).parent for name in files}):
        ensure_dir(parent)
    with _signals_held():
        return [write_bytes_atomic(out / name, data) for name, data in files.items()]


class Staged:
    """A result set held in memory while it is computed and written whole by :meth:`commit`
    (:func:`write_set`): a study that fails or is interrupted half-way leaves the previous set in
    place, not a mix.  ``folder`` is checked on construction (:func:`check_outputs`), before the work;
    names may hold sub-folders (``"case/tune.json"``)."""

    def __init__(self, folder: str | os.PathLike):
        self.folder = check_outputs(folder, [])
        self.files: dict[str, bytes] = {}

    def add(self, name: str, data: bytes) -> Path:
        """Stage ``data`` as ``name``; returns the path it will have."""
        if name in self.files:
            raise ValueError(f"{str(self.folder / name)!r} is staged twice")
        self.files[name] = data
        return self.folder / name

    def figure(self, fig, name: str, dpi: int = 150) -> Path:
        return self.add(name, figure_bytes(fig, Path(name).suffix.lstrip(".") or "png", dpi))

    def csv(self, name: str, header: Sequence[str], rows: Iterable[Sequence[Any]]) -> Path:
        return self.add(name, csv_bytes(header, rows))

    def json(self, name: str, obj: Any) -> Path:
        return self.add(name, json_bytes(obj))

    def text(self, name: str, text: str) -> Path:
        return self.add(name, text.encode("utf-8"))

    def include(self, other: "Staged", under: str) -> list[Path]:
        """Stage every file of ``other`` under the sub-folder ``under``."""
        return [self.add(f"{under}/{name}", data) for name, data in other.files.items()]

    def commit(self) -> list[Path]:
        """Write the set (:func:`write_set`); returns the paths written."""
        return write_set(self.folder, self.files)


@contextlib.contextmanager
def _signals_held():
    """SIGINT and SIGTERM deferred for the duration: recorded by temporary handlers, then handed to the
    previous ones on exit (a signal mask would not do: the kernel delivers a process's signal to any thread
    that does not block it, and jax runs threads of its own).  Outside the main thread, where Python cannot
    set handlers, a no-op."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    pending: list[int] = []
    held = (signal.SIGINT, signal.SIGTERM)
    previous = {sig: signal.signal(sig, lambda signum, frame: pending.append(signum)) for sig in held}
    try:
        yield
    finally:
        for sig in held:
            signal.signal(sig, signal.SIG_DFL if previous[sig] is None else previous[sig])  # None: not set from Python
        for sig in dict.fromkeys(pending):
            handler = previous[sig]
            if callable(handler):
                handler(sig, None)
            elif handler in (signal.SIG_DFL, None):
                if sig == signal.SIGINT:
                    raise KeyboardInterrupt
                signal.raise_signal(sig)  # the default action, now that the set is whole


def csv_bytes(header: Sequence[str], rows: Iterable[Sequence[Any]]) -> bytes:
    """A CSV file's contents (floats written exactly, by ``repr``)."""
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(header)
    for row in rows:
        w.writerow([_fmt(x) for x in row])
    return buf.getvalue().encode("utf-8")


def json_bytes(obj: Any) -> bytes:
    """Strict JSON's contents (see :func:`write_json`)."""
    return (json.dumps(plain(obj), indent=2, allow_nan=False) + "\n").encode("utf-8")


def figure_bytes(fig, fmt: str = "png", dpi: int = 150) -> bytes:
    """A matplotlib figure rendered as ``fmt``."""
    buf = io.BytesIO()
    fig.savefig(buf, format=fmt, dpi=dpi, bbox_inches="tight")
    return buf.getvalue()


def write_text_atomic(path: str | os.PathLike, text: str) -> Path:
    return write_bytes_atomic(path, text.encode("utf-8"))


def write_json(path: str | os.PathLike, obj: Any) -> Path:
    """Strict JSON (non-finite numbers, e.g. of a diverged run, become ``null``), written atomically."""
    return write_bytes_atomic(path, json_bytes(obj))


def plain(x: Any) -> Any:
    """``x`` as plain JSON values: dicts, lists, str, bool, None, int, float; arrays become (nested)
    lists; non-finite numbers become ``None``."""
    if isinstance(x, dict):
        return {k: plain(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [plain(v) for v in x]
    if isinstance(x, (str, bool)) or x is None:
        return x
    if isinstance(x, (int, np.integer)):
        return int(x)
    if isinstance(x, (float, np.floating)):
        return float(x) if np.isfinite(x) else None
    if isinstance(x, np.ndarray) or hasattr(x, "tolist"):
        return plain(np.asarray(x).tolist())
    raise TypeError(f"not JSON serialisable: {type(x).__name__}")


def write_npz(path: str | os.PathLike, **arrays: Any) -> Path:
    """numpy arrays in one ``.npz``, written atomically (numeric arrays and strings only: no pickles)."""
    buf = io.BytesIO()
    np.savez(buf, **{k: np.asarray(v) for k, v in arrays.items()})
    return write_bytes_atomic(path, buf.getvalue())


def read_npz(path: str | os.PathLike) -> dict[str, np.ndarray]:
    """Every array of an ``.npz`` file, read with ``allow_pickle=False``."""
    with np.load(Path(path), allow_pickle=False) as data:
        return {k: data[k] for k in data.files}


def write_csv(path: str | os.PathLike, header: Sequence[str], rows: Iterable[Sequence[Any]]) -> Path:
    return write_bytes_atomic(path, csv_bytes(header, rows))


def save_figure(fig, path: str | os.PathLike, dpi: int = 150) -> Path:
    return write_bytes_atomic(path, figure_bytes(fig, Path(path).suffix.lstrip(".") or "png", dpi))


def _fmt(x: Any) -> Any:
    if isinstance(x, (float, np.floating)):
        return repr(float(x))
    return x


def provenance(argv: Sequence[str] | None = None, **parameters: Any) -> dict[str, Any]:
    """Package and jax versions, dtype, git commit (if any), command line and parameters."""
    commit = None
    try:
        commit = subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True, timeout=5,
                                cwd=Path(__file__).resolve().parent).stdout.strip() or None
    except (OSError, subprocess.SubprocessError):
        pass
    return {
        "vbi_jax": __version__,
        "jax": jax.__version__,
        "python": platform.python_version(),
        "dtype": "float64" if jax.config.jax_enable_x64 else "float32",
        "git_commit": commit,
        "command": list(sys.argv if argv is None else argv),
        "parameters": parameters,
    }
