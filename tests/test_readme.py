"""A newcomer follows the README: every line runs as written in a fresh clone (those that write or must
fail twice), and every figure the README quotes from tapeid's output is today's output (issue 14 item
4; issue 25 item 4).

The newcomer run (`newcomer`, one per module) clones the repository (``git clone`` of its committed
HEAD into a temporary folder: uncommitted edits are not in it, commit them first) and runs, in the
clone and in order, the command lines of README.md and then of datasets/README.md, each by bash:

- pass 1 runs every line as written; later lines use what earlier ones wrote (``fit.json`` feeds
  ``tapeid tune``); then the Python blocks of "The Python API", each as one script;
- pass 2 runs again every line that writes (an ``-o``), with ``--overwrite`` added: a rerun of the
  README must replace tapeid's own earlier output, whatever the spelling of ``-o``; and every line
  that must fail (its refusal holds over pass 1's outputs) and every script that regenerates files
  (``python datasets/make.py``). A line that writes nothing (``tapeid diagnose --json``,
  ``tapeid blindcheck``, ``tapeid model``...) runs once: a rerun has nothing to replace (`rerun`).

A line whose next line in the README is a ``tapeid ...: error:`` message must exit with status 2 and
print exactly that message, both times; every other line must exit 0 each time it runs (``tapeid report``
exits with the number of failed datasets: none of the shipped ones fails). Not run, and why:

- the Quickstart's ``python3 -m venv .venv && . .venv/bin/activate && pip install ...`` prefix: the
  lines run from their first ``tapeid`` on, with the tapeid under test (a fresh virtual environment and
  an install per test run would cost minutes; ``.ci/run`` does exactly that, and tests/test_setup.py
  keeps the README's install-and-test line equal to the one ``.ci/run`` runs);
- the Quickstart's second line ends in ``pytest``: this very suite (``.ci/run`` runs it);
- the Python blocks in pass 2: they write no file (the test checks that the clone's files are the
  same before and after them), so a rerun has nothing to replace.

After both passes no tracked file of the clone has changed (``datasets/make.py`` regenerates the
shipped datasets bit for bit, and no line writes into the repository's own files). The figures the
README quotes are read by tools/readme_figures.py from the outputs of the README's own lines in
pass 1, and the shipped screenshot's text (docs/report-summary.json) is compared with today's
report of the Quickstart line; in CI the screenshot is rendered again from that report.

The tests of the newcomer run are ``slow`` (minutes: the README's identify, tune, diagnose, blind
check and report lines, the writing ones twice); ``pytest -m "not slow" tests/test_readme.py`` runs the checks of the
text and of the tools alone.
"""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
import time
import warnings
from pathlib import Path

import pytest
from conftest import ROOT, in_ci, require_tool, tool

#: Lines refused before any work are quick; these compute for long (the module's cost).
SLOW = ("tapeid identify", "tapeid tune", "tapeid diagnose", "tapeid blindcheck", "tapeid report", "python datasets/make.py")


figures = tool("readme_figures")
screenshot = tool("readme_screenshot")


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


def readme_commands(root: Path = ROOT) -> list[tuple[str, str, str | None]]:
    """``(where, command, expected error line)`` of the shell lines, in the order a reader meets them."""
    readme = (root / "README.md").read_text(encoding="utf-8")
    cmds: list[tuple[str, str, str | None]] = []
    for line in _quickstart_lines(readme):
        if "pytest" in line.split("&&")[-1]:
            continue  # the test suite itself (.ci/run runs it; tests/test_setup.py)
        tail = line[line.index("tapeid "):]  # the environment is the one running this test
        cmds.append(("README.md Quickstart", tail, None))
    cmds += [("README.md", c, e) for c, e in _console_lines(readme)]
    cmds += [("datasets/README.md", c, None) for c in
             _datasets_readme_lines((root / "datasets" / "README.md").read_text(encoding="utf-8"))]
    return cmds


def with_overwrite(cmd: str) -> str:
    """``cmd`` as the rerun gives it: ``--overwrite`` after a line's arguments where it writes (an ``-o``),
    before its comment."""
    if not writes(cmd):
        return cmd
    body = bare(cmd)
    return f"{body} --overwrite{cmd[len(body):]}"


def writes(cmd: str) -> bool:
    """A ``tapeid`` line that writes its output through an ``-o``."""
    return cmd.startswith("tapeid ") and re.search(r"\s-o\s", cmd) is not None


def rerun(cmd: str, err: str | None) -> bool:
    """Pass 2 runs the line again: it writes through an ``-o``, must fail, or is a script (module doc)."""
    return bool(err) or not cmd.startswith("tapeid ") or writes(cmd)


def bare(cmd: str) -> str:
    """A line without its comment."""
    m = re.search(r"\s+#\s", cmd)
    return cmd[:m.start()] if m else cmd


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
    assert len(api_blocks((ROOT / "README.md").read_text(encoding="utf-8"))) >= 4
    # every source line of the figures is a README line, as written
    for cmd, _ in figures.SOURCES.values():
        assert cmd in map(bare, cmds), cmd


def test_the_install_the_newcomer_test_leaves_out_is_the_one_ci_runs():
    """The Quickstart's first line installs as its second does (the one .ci/run runs, tests/test_setup.py),
    without the test extra; the newcomer test runs it from its first ``tapeid`` on."""
    first, second = _quickstart_lines((ROOT / "README.md").read_text(encoding="utf-8"))
    install, tail = first.split(" && tapeid ", 1)
    assert install == second.split(" && pytest")[0].replace('pip install ".[test]"', "pip install .")
    assert install == "python3 -m venv .venv && . .venv/bin/activate && pip install ."
    assert second in (ROOT / ".ci" / "run").read_text(encoding="utf-8")
    assert COMMANDS[0][1] == "tapeid " + tail


@pytest.mark.parametrize("cmd, rerun", [
    ("tapeid identify datasets/paper-fig4 -o fit/            # FRF (NPZ, CSV), fit.json",
     "tapeid identify datasets/paper-fig4 -o fit/ --overwrite            # FRF (NPZ, CSV), fit.json"),
    ("tapeid report datasets/* -o reports/ --jobs 2", "tapeid report datasets/* -o reports/ --jobs 2 --overwrite"),
    ("tapeid identify datasets/paper-fig4 --json > fit.json  # params",
     "tapeid identify datasets/paper-fig4 --json > fit.json  # params"),
    ("tapeid model --r1 0.013 --r2 0.019 --json", "tapeid model --r1 0.013 --r2 0.019 --json"),
    ("python datasets/make.py paper-fig4", "python datasets/make.py paper-fig4"),
])
def test_the_rerun_adds_overwrite_to_the_lines_that_write(cmd, rerun):
    assert with_overwrite(cmd) == rerun


@pytest.mark.parametrize("cmd, err, again", [
    ("tapeid identify datasets/paper-fig4 -o fit/            # FRF (NPZ, CSV), fit.json", None, True),
    ("tapeid diagnose datasets/paper-fig4 --json             # the report", None, False),
    ("tapeid blindcheck --cases 4 --seed 1 --jobs 2", None, False),
    ("tapeid identify datasets/paper-fig4 --json > fit.json  # params", None, False),
    ("tapeid blindcheck --cases 0", "tapeid blindcheck: error: --cases must be at least 1", True),
    ("python datasets/make.py paper-fig4", None, True),
])
def test_the_second_pass_reruns_the_lines_that_write_fail_or_regenerate(cmd, err, again):
    assert rerun(cmd, err) is again


def test_the_figures_are_read_from_the_readme_and_a_stale_one_is_found():
    """tools/readme_figures.py finds each figure once in README.md and calls a changed one stale."""
    readme = (ROOT / "README.md").read_text(encoding="utf-8")
    printed = {f.name: figures.quoted(readme, f) for f in figures.FIGURES}
    assert printed["tuned crossovers [rad/s]"] and len(printed) == len(figures.FIGURES) >= 15
    fig = next(f for f in figures.FIGURES if f.name == "the fit's 2V/nu")
    (value,) = printed[fig.name]
    ok = figures.compare(readme, {}, [figures.Figure(fig.name, fig.source, fig.pattern, lambda o: [float(value)])])
    off = figures.compare(readme, {}, [figures.Figure(fig.name, fig.source, fig.pattern,
                                                      lambda o: [float(value) + 0.01])])
    assert ok[0][3] and not off[0][3]
    with pytest.raises(ValueError, match="quoted 0 times"):
        figures.quoted(readme, figures.Figure("absent", "fit", r"no such figure (\d+)", lambda o: [1.0]))


def test_every_figure_of_every_kind_is_quoted_once():
    """The notebooks', the tests' and the recorded benchmarks' figures are each found once in README.md,
    and their names are unique (a test names the figure it finds stale)."""
    readme = (ROOT / "README.md").read_text(encoding="utf-8")
    every = figures.FIGURES + figures.EMITTED + figures.RECORDED
    assert len({f.name for f in every}) == len(every) and len(figures.EMITTED) >= 15 and len(figures.RECORDED) >= 5
    for f in every:
        figures.quoted(readme, f)


def test_an_emitted_figure_that_changed_is_stale_and_one_that_rounds_to_it_is_not():
    """`stale` (the notebooks' and the tests' check) holds a value that rounds to the printed digit
    and names one that does not, with the README's and today's numbers."""
    source = "tests/test_export.py"
    good = {"largest_v": 7.26e-6, **{f"run_{i}_v": v for i, v in enumerate((5.69e-6, 5.55e-6, 7.26e-6, 2.77e-6, 5.07e-6))}}
    readme = (ROOT / "README.md").read_text(encoding="utf-8")
    assert figures.stale(source, good, readme) == []
    bad = figures.stale(source, {**good, "run_3_v": 2.9e-6}, readme)
    assert len(bad) == 1 and "README 7.3e-6, 5.7e-6, 5.5e-6, 7.3e-6, 2.8e-6, 5.1e-6" in bad[0] and "2.9e-06" in bad[0]
    with pytest.raises(ValueError, match="no README figure comes from"):
        figures.stale("tests/test_nothing.py", {})
    with pytest.raises(KeyError):  # a source that stops emitting a figure is not taken as holding it
        figures.stale(source, {"largest_v": 7.26e-6})


def test_the_benchmark_figures_are_those_of_their_last_recorded_run():
    """Each figure README.md takes from a benchmark that runs for minutes (benchmarks/records/, written
    by the benchmark: `python tools/readme_figures.py --records` prints them) equals what the last
    run of its command line recorded; that run's commit and time are named when it does not. These
    are the figures of the benchmark's last run, not recomputed here."""
    runs = figures.load_records()
    for f in figures.RECORDED:
        for cmd in f.commands:
            assert cmd in runs, f"{f.name}: no recorded run of python benchmarks/{cmd} (run it, commit its record)"
            assert runs[cmd]["commit"], cmd
    stale = figures.stale_recorded(runs=runs)
    assert not stale, "README.md differs from the benchmarks' last recorded runs:\n" + "\n".join(stale)
    # and a record that differs is found
    cmd = "bench_steps.py --seed 5 --only lab"
    changed = {**runs, cmd: {**runs[cmd], "figures": {"lab": {**runs[cmd]["figures"]["lab"], "K": 620.0}}}}
    (line,) = figures.stale_recorded(runs=changed)
    assert "recorded 620.0" in line and f"commit {runs[cmd]['commit']}" in line


def _env(clone: Path) -> dict:
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT), *filter(None, [env.get("PYTHONPATH")])])
    env["PATH"] = os.pathsep.join([str(Path(sys.executable).parent), env.get("PATH", "")])
    env.setdefault("MPLBACKEND", "Agg")
    return env


def _files(folder: Path) -> dict[str, tuple[int, int]]:
    """Every file under ``folder`` but .git: its size and modification time."""
    return {str(p.relative_to(folder)): (p.stat().st_size, p.stat().st_mtime_ns)
            for p in folder.rglob("*") if p.is_file() and ".git" not in p.relative_to(folder).parts}


@pytest.fixture(scope="module")
def newcomer(tmp_path_factory):
    """The fresh clone and the record of both passes: ``{"clone", "runs", "api_writes"}``."""
    git = require_tool(("git",), "git", "install git")
    if subprocess.run([git, "-C", str(ROOT), "rev-parse", "--git-dir"], capture_output=True).returncode:
        pytest.fail(f"{ROOT} is not a git repository: the newcomer test clones it")
    clone = tmp_path_factory.mktemp("newcomer") / "tapeid"
    subprocess.run([git, "clone", "-q", str(ROOT), str(clone)], check=True, timeout=300)
    if (clone / "README.md").read_bytes() != (ROOT / "README.md").read_bytes():
        warnings.warn("README.md has changes not committed: the fresh clone runs the committed one", stacklevel=1)
    env = _env(clone)
    runs = []

    def run(pass_no: int, where: str, cmd: str, err: str | None) -> None:
        start = time.perf_counter()
        proc = subprocess.run(["bash", "-c", cmd], cwd=clone, env=env, capture_output=True, text=True, timeout=1800)
        runs.append({"pass": pass_no, "where": where, "cmd": cmd, "err": err, "rc": proc.returncode,
                     "stdout": proc.stdout, "stderr": proc.stderr, "seconds": time.perf_counter() - start})

    commands = readme_commands(clone)
    for where, cmd, err in commands:
        run(1, where, cmd, err)
    before = _files(clone)
    for block in api_blocks((clone / "README.md").read_text(encoding="utf-8")):
        run(1, "README.md The Python API", f"python - <<'EOF'\n{block}EOF", None)
    after = _files(clone)
    api_writes = sorted(k for k in after.keys() | before.keys() if before.get(k) != after.get(k))
    for where, cmd, err in commands:
        if rerun(cmd, err):
            run(2, where, cmd if err else with_overwrite(cmd), err)
    if os.environ.get("TAPEID_ARTEFACTS"):  # the README's cost per line, for whoever makes it cheaper (not a check)
        keep = Path(os.environ["TAPEID_ARTEFACTS"])
        keep.mkdir(parents=True, exist_ok=True)
        (keep / "readme-lines.txt").write_text("".join(
            f"{r['pass']}  {r['seconds']:7.1f} s  exit {r['rc']}  {r['cmd'].splitlines()[min(1, r['cmd'].count(chr(10)))]}\n"
            for r in runs), encoding="utf-8")
    return {"clone": clone, "runs": runs, "api_writes": api_writes}


@pytest.mark.slow
def test_every_readme_line_exits_0_in_a_fresh_clone_both_times(newcomer):
    runs = newcomer["runs"]
    shell = [r for r in runs if r["pass"] == 1 and not r["where"].endswith("The Python API")]
    assert len(shell) >= 18
    assert sum(r["pass"] == 2 for r in runs) == sum(rerun(r["cmd"], r["err"]) for r in shell) >= 15
    assert sum("--overwrite" in r["cmd"] for r in runs if r["pass"] == 2) >= 10  # the lines that write
    bad = []
    for r in runs:
        expected = 2 if r["err"] else 0
        last = r["stderr"].strip().splitlines()[-1:] if r["stderr"].strip() else []
        if r["rc"] != expected or "Traceback" in r["stderr"] or (r["err"] and last != [r["err"]]):
            bad.append(f"pass {r['pass']}, {r['where']}: {r['cmd']}\n  exit {r['rc']} (expected {expected})\n"
                       f"{r['stderr'][-2000:]}")
    assert not bad, "\n\n".join(bad)
    assert newcomer["api_writes"] == [], "the Python API blocks wrote files"


@pytest.mark.slow
def test_no_tracked_file_of_the_clone_changes(newcomer):
    """Both passes leave the repository's files as cloned (datasets/make.py is bit for bit)."""
    status = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=newcomer["clone"],
                            capture_output=True, text=True, check=True).stdout
    assert status == ""


def _outputs(newcomer) -> dict:
    """The text of each figure source: the pass-1 stdout of its README line, or the file it redirects to."""
    out = {}
    for name, (cmd, keep) in figures.SOURCES.items():
        (run,) = [r for r in newcomer["runs"] if r["pass"] == 1 and bare(r["cmd"]) == cmd]
        out[name] = (newcomer["clone"] / keep).read_text(encoding="utf-8") if ">" in cmd else run["stdout"]
    return out


@pytest.mark.slow
def test_every_quoted_figure_is_todays_output(newcomer):
    """Each figure of tools/readme_figures.py, as the README prints it, against the README lines' output."""
    readme = (newcomer["clone"] / "README.md").read_text(encoding="utf-8")
    rows = figures.compare(readme, _outputs(newcomer))
    stale = [f"{name}: README {', '.join(p)}, today {figures.rounded(p, t)}" for name, p, t, ok in rows if not ok]
    assert not stale, "stale figures in README.md (python tools/readme_figures.py prints them all):\n" + "\n".join(stale)


def _same_shown(shipped: str, today: str) -> list[str]:
    """The differences of two screenshot texts: words exactly, numbers at the shipped text's digits."""
    number = r"-?\d+(?:\.\d+)?(?:e[-+]?\d+)?"
    words = [re.sub(number, "#", s) for s in (shipped, today)]
    if words[0] != words[1]:
        return [f"the text differs:\nshipped: {words[0]}\ntoday:   {words[1]}"]
    out = []
    for a, b in zip(re.findall(number, shipped), re.findall(number, today)):
        digits = len(a.split("e")[0].split(".")[1]) if "." in a.split("e")[0] else 0
        scale = 10.0 ** int(a.split("e")[1]) if "e" in a else 1.0
        if abs(float(a) - float(b)) > 0.6 * 10.0 ** -digits * scale:
            out.append(f"{a} shown, {b} today")
    return out


def test_same_shown_tells_a_changed_number_from_a_rounded_one():
    assert _same_shown("misfit 122 -> 1.018, se 1.22e-05", "misfit 122 -> 1.0183, se 1.2204e-05") == []
    assert _same_shown("misfit 122 -> 1.018", "misfit 135 -> 1.018") == ["122 shown, 135 today"]
    assert _same_shown("misfit 122", "gap 122")[0].startswith("the text differs")


@pytest.mark.slow
def test_the_shipped_screenshot_shows_todays_report(newcomer):
    """docs/report-summary.json is the text of docs/report-summary.png (its hash) and today's report of the
    Quickstart line shows the same (regenerate: the lines of tools/readme_screenshot.py's docstring)."""
    clone = newcomer["clone"]
    side = json.loads((clone / "docs" / "report-summary.json").read_text(encoding="utf-8"))
    image = clone / "docs" / "report-summary.png"
    assert f"]({image.relative_to(clone)})" in (clone / "README.md").read_text(encoding="utf-8")
    assert screenshot.sidecar(clone / side["report"], image)["png_sha256"] == side["png_sha256"], \
        "docs/report-summary.png is not the image docs/report-summary.json describes"
    today = screenshot.shown_text((clone / side["report"]).read_text(encoding="utf-8"))
    assert today.startswith("Identification report: paper-fig4\nSummary: report complete; fit ")
    diff = _same_shown(side["shown"], today)
    assert not diff, "the README's screenshot is not today's report:\n" + "\n".join(diff)


@pytest.mark.slow
def test_the_screenshot_is_rendered_again_from_todays_report(newcomer, tmp_path):
    """In CI (and wherever Chromium is) tools/readme_screenshot.py renders today's report: the image
    shows the shipped text and has the shipped width (the summary block was found); it is kept in
    $TAPEID_ARTEFACTS."""
    require_tool((os.environ.get("CHROMIUM", ""), "chromium", "chromium-browser", "google-chrome"),
                 "headless Chromium", "install Debian's 'chromium' package")
    clone = newcomer["clone"]
    keep = Path(os.environ.get("TAPEID_ARTEFACTS") or tmp_path)
    keep.mkdir(parents=True, exist_ok=True)
    out = keep / "report-summary.png"
    proc = subprocess.run([sys.executable, str(ROOT / "tools" / "readme_screenshot.py"),
                           str(clone / "reports" / "paper-fig4" / "report.html"), str(out)],
                          capture_output=True, text=True, timeout=300, env=_env(clone))
    assert proc.returncode == 0, proc.stderr
    from PIL import Image  # here: only this test reads images

    shipped = json.loads((clone / "docs" / "report-summary.json").read_text(encoding="utf-8"))
    rendered = json.loads(out.with_suffix(".json").read_text(encoding="utf-8"))
    assert _same_shown(shipped["shown"], rendered["shown"]) == []
    with Image.open(clone / "docs" / "report-summary.png") as a, Image.open(out) as b:
        assert abs(a.width - b.width) <= 8, (a.size, b.size)
        assert 0.8 < b.height / a.height < 1.25, (a.size, b.size)
    if in_ci():
        assert os.environ.get("TAPEID_ARTEFACTS"), "CI keeps the rendered screenshot in $TAPEID_ARTEFACTS"
