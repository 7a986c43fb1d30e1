"""The runnable examples in the docstrings and the README's five-line example."""

import doctest
import pathlib
import re

import vbi_jax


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
    r = namespace["r"]
    assert r.metrics["after"]["cost"] < 0.2 * r.metrics["before"]["cost"]
    assert float(abs(namespace["tuned"].force).max()) <= 1000.0
