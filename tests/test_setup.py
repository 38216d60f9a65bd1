"""The README's Quickstart and CI stay in step: CI runs exactly the README's test command."""

from conftest import ROOT


def quickstart_commands():
    text = (ROOT / "README.md").read_text()
    block = text.split("## Quickstart", 1)[1].split("```", 2)[1]
    return [line.strip() for line in block.splitlines()[1:] if line.strip() and not line.startswith("#")]


def test_readme_opens_with_two_quickstart_commands():
    commands = quickstart_commands()
    assert len(commands) == 2
    assert "tapeid" in commands[0] and "pip install" in commands[0]
    assert "[test]" in commands[1] and "pytest" in commands[1]


def test_ci_runs_the_readme_test_command_in_a_fresh_venv():
    ci = (ROOT / ".ci" / "run").read_text()
    assert "venv" in ci
    assert quickstart_commands()[1] in ci
    assert ci.rstrip().endswith("ruff check .")  # then the linter, in that environment
