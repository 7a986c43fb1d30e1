"""The study notebooks: each runs top to bottom in quick mode, and the committed ones carry a full run."""

import importlib.util
import pathlib

import pytest

NOTEBOOKS = pathlib.Path(__file__).resolve().parents[1] / "notebooks"
spec = importlib.util.spec_from_file_location("notebook_runner", NOTEBOOKS / "run.py")
runner = importlib.util.module_from_spec(spec)
spec.loader.exec_module(runner)
PATHS = runner.notebooks()
IDS = [p.stem for p in PATHS]


def test_the_four_studies_are_there():
    assert IDS == ["01_paper_reproduction", "02_gain_tuning", "03_design_space", "04_bridges_and_monitoring"]


@pytest.mark.parametrize("path", PATHS, ids=IDS)
def test_notebook_runs_in_quick_mode(path, tmp_path):
    # nbclient raises CellExecutionError on the first cell that fails.
    import nbformat

    saved, _ = runner.execute(path, quick=True, out=tmp_path)
    nb = nbformat.read(saved, as_version=4)
    assert nb.metadata["vbi_jax"]["quick"] is True
    assert any(o.get("data", {}).get("image/png") for c in nb.cells if c.cell_type == "code" for o in c.outputs)
    assert path.read_bytes() != saved.read_bytes()  # the committed notebook is left alone


@pytest.mark.parametrize("path", PATHS, ids=IDS)
def test_committed_notebook_carries_a_full_run(path):
    import nbformat

    nb = nbformat.read(path, as_version=4)
    assert nb.metadata["vbi_jax"]["quick"] is False, "regenerate with `python notebooks/run.py`"
    code = [c for c in nb.cells if c.cell_type == "code"]
    assert all(c.execution_count is not None for c in code), "a cell was not executed"
    assert not [o for c in code for o in c.outputs if o.output_type == "error"]
    assert sum(bool(o.get("data", {}).get("image/png")) for c in code for o in c.outputs) >= 2
    first = next(c for c in nb.cells if c.cell_type == "markdown").source
    assert "**Run time:**" in first and "not yet measured" not in first
    # The conclusions are text a reader can check against the printed numbers: at least one number.
    last_md = [c.source for c in nb.cells if c.cell_type == "markdown"][-1]
    assert "## Conclusions" in last_md or "## What differs" in last_md
    assert any(ch.isdigit() for ch in last_md.split("\n", 1)[1])


def test_quick_run_refuses_to_overwrite_the_committed_notebook():
    with pytest.raises(SystemExit):
        runner.main(["--quick"])
