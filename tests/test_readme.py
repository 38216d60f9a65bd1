"""Every command line of README.md and datasets/README.md runs as written (issue 14, item 4).

The lines are taken from the files themselves, in order, and run by bash in one temporary folder
holding a copy of ``design/`` and ``datasets/`` (later lines use what earlier ones wrote: ``fit.json``
feeds ``tapeid tune``). A line whose next line in the README is a ``tapeid ...: error:`` message
must exit with status 2 and print exactly that message; every other line must exit 0 (``tapeid
report`` exits with the number of failed datasets: none of the shipped ones fails). The Quickstart lines set up a virtual
environment first (``python3 -m venv .venv && ... pip install . &&``): the test runs them in the
environment it runs in, from the first ``tapeid`` on; the second Quickstart line is ``pytest``, this
very suite, and is not run from inside itself (``.ci/run`` runs it, tests/test_setup.py checks that).
The Python blocks of the section "The Python API" run last, each as one script in the same folder.

Lines that compute for long (identify, tune, diagnose, blind check, report) are marked ``slow``:
``pytest -m "not slow" tests/test_readme.py`` runs the rest in about a minute.
"""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from conftest import ROOT

#: Lines that compute for long (a refused one does not: it stops before any work).
SLOW = ("tapeid identify", "tapeid tune", "tapeid diagnose", "tapeid blindcheck", "tapeid report", "python datasets/make.py")
#: Calls of the Python API that compute for long (as the commands of SLOW).
SLOW_CALLS = ("identify(", "tune(", "diagnose(", "run_blindcheck(", "run_batch(", "run_pipeline(")


def _console_lines(text: str) -> list[tuple[str, str | None]]:
    """``(command, expected error line or None)`` of every ``$ `` line of the console blocks."""
    out = []
    for block in re.findall(r"```console\n(.*?)```", text, flags=re.S):
        lines = block.splitlines()
        i = 0
        while i < len(lines):
            line = lines[i]
            if not line.startswith("$ "):
                i += 1
                continue
            cmd = line[2:]
            while cmd.rstrip().endswith("\\") and i + 1 < len(lines):
                i += 1
                cmd = cmd.rstrip()[:-1] + " " + lines[i].strip()
            nxt = lines[i + 1] if i + 1 < len(lines) else ""
            out.append((cmd.strip(), nxt if ": error: " in nxt and not nxt.startswith("$") else None))
            i += 1
    return out


def _quickstart_lines(text: str) -> list[str]:
    block = text.split("## Quickstart", 1)[1].split("```", 2)[1]
    return [ln.strip() for ln in block.splitlines()[1:] if ln.strip() and not ln.startswith("#")]


def api_blocks(text: str) -> list[str]:
    """The Python blocks of the README's API section, each run as one script."""
    section = text.split("## The Python API", 1)[1].split("\n## ", 1)[0]
    return re.findall(r"```python\n(.*?)```", section, flags=re.S)


def _datasets_readme_lines(text: str) -> list[str]:
    """The indented command lines of datasets/README.md and the alternatives in their comments."""
    out = []
    for ln in text.splitlines():
        if ln.startswith("    python ") or ln.startswith("    tapeid "):
            cmd, _, comment = ln.strip().partition("#")
            out.append(cmd.strip())
            alt = comment.strip()
            if alt.startswith("or:"):
                out.append(alt[3:].strip())
    return out


def readme_commands() -> list[tuple[str, str, str | None]]:
    """``(where, command, expected error line)`` in the order a reader meets them."""
    readme = (ROOT / "README.md").read_text(encoding="utf-8")
    cmds: list[tuple[str, str, str | None]] = []
    for line in _quickstart_lines(readme):
        if "pytest" in line.split("&&")[-1]:
            continue  # the test suite itself (.ci/run runs it; tests/test_setup.py)
        tail = line[line.index("tapeid "):]  # the environment is the one running this test
        cmds.append(("README.md Quickstart", tail, None))
    cmds += [("README.md", c, e) for c, e in _console_lines(readme)]
    cmds += [("datasets/README.md", c, None) for c in
             _datasets_readme_lines((ROOT / "datasets" / "README.md").read_text(encoding="utf-8"))]
    # the Python API's examples, after the commands (the tuning example reads nothing they wrote)
    cmds += [("README.md The Python API", f"python - <<'EOF'\n{block}EOF", None) for block in api_blocks(readme)]
    return cmds


COMMANDS = readme_commands()


def test_the_readmes_hold_the_commands_this_test_runs():
    cmds = [c for _, c, _ in COMMANDS]
    assert len(cmds) >= 18
    assert cmds[0] == "tapeid report datasets/paper-fig4 -o reports/"
    for must in ("tapeid lab run --design design/paper.toml --experiment startup -o my-startup",
                 "--experiment arc --arc search", "--fault none", "tapeid tune design/tune.toml --plant fit.json",
                 "python datasets/make.py paper-fig4"):
        assert any(must in c for c in cmds), must
    assert sum(e is not None for _, _, e in COMMANDS) >= 3


@pytest.fixture(scope="module")
def workspace(tmp_path_factory):
    ws = tmp_path_factory.mktemp("readme")
    shutil.copytree(ROOT / "design", ws / "design")
    shutil.copytree(ROOT / "datasets", ws / "datasets")
    return ws


def _env() -> dict:
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT), *filter(None, [env.get("PYTHONPATH")])])
    env["PATH"] = os.pathsep.join([str(Path(sys.executable).parent), env.get("PATH", "")])
    env.setdefault("MPLBACKEND", "Agg")
    return env


def _params():
    out = []
    for k, (where, cmd, err) in enumerate(COMMANDS):
        slow = err is None and (cmd.startswith(SLOW) or cmd.startswith("python - <<") and any(
            call in cmd for call in SLOW_CALLS))
        marks = [pytest.mark.slow] if slow else []
        label = cmd.splitlines()[1] if cmd.startswith("python - <<") else cmd
        out.append(pytest.param(where, cmd, err, marks=marks, id=f"{k:02d}-{label[:60]}"))
    return out


@pytest.mark.parametrize("where, cmd, err", _params())
def test_readme_line_runs_as_written(workspace, where, cmd, err):
    proc = subprocess.run(["bash", "-c", cmd], cwd=workspace, env=_env(), capture_output=True, text=True,
                          timeout=1800)
    expected = 2 if err else 0
    assert proc.returncode == expected, f"{where}: {cmd}\nexit {proc.returncode}\n{proc.stderr[-3000:]}"
    assert "Traceback" not in proc.stderr, proc.stderr[-3000:]
    if err:
        assert proc.stderr.strip().splitlines()[-1] == err
