"""The README is part of the product: its commands and examples must stay true."""

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
README = (ROOT / "README.md").read_text()


def _bash_blocks():
    return re.findall(r"```bash\n(.*?)```", README, re.S)


def test_ci_runs_the_readme_test_command():
    test_command = _bash_blocks()[1].strip()
    assert "pytest" in test_command
    ci = (ROOT / ".ci" / "run").read_text()
    assert test_command in ci.splitlines()


def test_setup_command_runs_a_scenario_and_writes_its_recording():
    run_command = _bash_blocks()[0].strip()
    assert "lqgobs run" in run_command and "--record" in run_command


def test_python_examples_run():
    blocks = re.findall(r"```python\n(.*?)```", README, re.S)
    assert len(blocks) >= 2
    namespaces = []
    for block in blocks:
        namespace: dict = {}
        exec(compile(block, "README.md", "exec"), namespace)  # noqa: S102
        namespaces.append(namespace)
    assert namespaces[0]["inside"].tolist() == [True, False]


def test_readme_lists_the_builtin_scenarios():
    from lqgobs_drake import builtin_scenarios

    for name in builtin_scenarios():
        assert name in README
