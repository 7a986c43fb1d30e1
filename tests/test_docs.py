"""The runnable examples in the docstrings and the README's five-line example."""

import doctest
import pathlib
import re

import numpy as np
import pytest

import vbi_jax
import vbi_jax as vj


def test_docstring_examples():
    result = doctest.testmod(vbi_jax, optionflags=doctest.ELLIPSIS)
    assert result.attempted > 0 and result.failed == 0


def test_readme_example_runs():
    text = (pathlib.Path(__file__).resolve().parents[1] / "README.md").read_text()
    code = re.search(r"```python\n(.*?)```", text, re.S).group(1)
    namespace: dict = {}
    exec(compile(code, "README.md", "exec"), namespace)
    assert namespace["grad"] < 0  # more proportional gain, less RMS acceleration at the paper's gains


def test_tuning_docstring_examples():
    import tuning.objectives

    result = doctest.testmod(tuning.objectives, optionflags=doctest.ELLIPSIS)
    assert result.attempted > 0 and result.failed == 0


def test_readme_tuning_example_runs():
    text = (pathlib.Path(__file__).resolve().parents[1] / "README.md").read_text()
    blocks = re.findall(r"```python\n(.*?)```", text, re.S)
    namespace: dict = {}
    exec(compile(blocks[0] + blocks[1], "README.md", "exec"), namespace)
    # The evidence: with a 1 kN, 5 ms-lag actuator, tuned PID has >= 80 % lower RMS body acceleration than
    # the paper's gains on the same actuator ("before" is that run, to the last bits).
    r, tuned, pid = namespace["r"], namespace["tuned"], namespace["pid"]
    paper = vj.simulate(vj.paper_bogie(), vj.paper_bridge(), pid, speed=300 / 3.6)
    rms = [float(np.sqrt(np.mean(np.asarray(t.body_acc) ** 2))) for t in (paper, tuned)]
    print(f"1 kN, 5 ms: {rms[0]:.5f} -> {rms[1]:.3g} m/s² ({100 * (1 - rms[1] / rms[0]):.2f} % lower); {r.gains()}")
    assert r.metrics["before"]["cost"] == pytest.approx(rms[0], rel=1e-12)
    assert rms[1] <= 0.2 * rms[0]
    assert float(abs(tuned.force).max()) <= 1000.0


def test_readme_train_example_runs():
    text = (pathlib.Path(__file__).resolve().parents[1] / "README.md").read_text()
    blocks = re.findall(r"```python\n(.*?)```", text, re.S)
    code = blocks[0].split("grad =")[0] + next(b for b in blocks if "zeng2014_train" in b)
    # two speeds of its range (the same compiled rollout; the full range is the same code, longer)
    code = code.replace("np.arange(150, 425, 25) / 3.6", "np.array([250.0, 350.0]) / 3.6")
    namespace: dict = {}
    exec(compile(code, "README.md", "exec"), namespace)
    res = namespace["res"]
    assert res.max_car_acc.shape == (2, 8) and np.all(res.max_deck_acc < 3.5)


def test_readme_hardware_example_runs():
    # The realistic-control block after the first: the same calls on short crossings and one iteration.
    text = (pathlib.Path(__file__).resolve().parents[1] / "README.md").read_text()
    blocks = re.findall(r"```python\n(.*?)```", text, re.S)
    code = blocks[0].split("grad =")[0] + "import tuning\n" + next(b for b in blocks if "vj.Sensors()" in b)
    code = code.replace("seeds=[0],", "seeds=[0], run=vj.Run(duration=0.3), optimizer=tuning.Optimizer(max_steps=1),")
    namespace: dict = {}
    exec(compile(code, "README.md", "exec"), namespace)
    g = namespace["r"].generalisation()
    assert set(g) == {"training_before", "training", "validation_before", "validation", "gap"}


def test_readme_is_a_first_page():
    text = (pathlib.Path(__file__).resolve().parents[1] / "README.md").read_text()
    assert len(text.splitlines()) <= 150
    # its module table names the packages as they are
    for pkg in ("vbi_jax", "tuning", "vbi_app"):
        assert f"| `{pkg}` |" in text


def _guide_blocks():
    text = (ROOT / "docs" / "guide.md").read_text()
    return re.findall(r"```python\n(.*?)```", text, re.S)


ROOT = pathlib.Path(__file__).resolve().parents[1]


def test_the_guide_runs():
    # Every code block of docs/guide.md, in order, in one namespace (the tuning and Monte Carlo blocks
    # shortened: the same calls on fewer samples and iterations).
    code = "\n".join(_guide_blocks())
    code = code.replace("n_samples=32", "n_samples=2").replace("max_steps=50", "max_steps=2")
    code = code.replace("np.arange(28.8, 540.1, 3.6) / 3.6", "np.array([100.0, 300.0]) / 3.6")
    code = code.replace("driveby.survey(vj.zeng2014_trailer_car(),", "driveby.survey(vj.paper_bogie(),")
    code = code.replace("beam_model.damaged(fe, 9.0, 2.0, 0.1))", "beam_model.damaged(fe, 9.0, 2.0, 0.1), iterations=1)")
    namespace: dict = {}
    exec(compile(code, "docs/guide.md", "exec"), namespace)
    # the last block: the in-loop Metrics reducer and the History of the same crossing agree
    traj = namespace["traj"]
    assert namespace["m"]["max_body_acc"] == pytest.approx(float(vj.peak(traj.body_acc, traj.t, (0.0, 0.8))[0]),
                                                           rel=1e-12)


def test_docs_build_without_warnings(tmp_path):
    # mkdocs with mkdocstrings: the API reference is generated from the docstrings; strict mode turns
    # every warning (a broken reference, a docstring that does not parse) into a failure.
    import subprocess
    import sys

    done = subprocess.run([sys.executable, "-m", "mkdocs", "build", "--strict", "--site-dir", str(tmp_path / "site")],
                          cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr[-3000:]
    assert "WARNING" not in done.stderr
    api = (tmp_path / "site" / "api" / "vbi_jax" / "index.html").read_text()
    assert "vbi_jax.rollout.rollout" in api and "vbi_jax.metrics.Metrics" in api
