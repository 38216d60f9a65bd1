"""The test suite's wall time (issue 22's last row): this tree's suite against ``--baseline``'s, side by
side in one run, on the tests both commits have and, with ``--whole``, on each whole suite.

Each side is run as CI runs it: a fresh ``git clone`` of its commit, a fresh virtual environment with
``pip install ".[test]"``, an empty compile cache (``TAPEID_CACHE``), then the test line of that
commit's ``.ci/run`` (``pytest`` at 0725c05, which ran the suite in one process; ``pytest -n auto``
now). The sides run one after the other, never at once.

"The same tests" are the node ids both commits collect, plus the README test module of each
(``tests/test_readme.py``: it runs the README's command lines, whatever they are; its tests were
renamed when each line got a second pass, so no id of it is shared). The baseline commit's other
tests that are gone (the retired fitters', issue 22 item 4) and this tree's new ones (issues 22-27)
are what ``--whole`` adds.

Run:  python benchmarks/bench_suite.py [--baseline 0725c05] [--whole] [--keep DIR]
      (the same tests: about 40 minutes on two quiet cores; --whole: about 45 more)
      python benchmarks/bench_suite.py --only tests/test_frf.py   (a check of the script: about 4 minutes)

Measured 2026-12-24 (``--whole``, 20:37-21:53 UTC, this machine's two cores shared with nothing heavy; 2c79f3f is
c8adc59 with this script: the suite of session 13)::

    selection    side      commit   passed failed      wall       CPU
    same tests   baseline  0725c05     450      0    24.8 m    27.8 m
    same tests   head      2c79f3f     443      0     9.1 m    17.8 m
    whole suite  baseline  0725c05     466      0    26.4 m    29.6 m
    whole suite  head      2c79f3f     790      0    16.5 m    32.3 m

The baseline's suite took 26 min here, not the 16 min the issue quotes: a target on this machine is its
ratio to the baseline in the same run (12/16 = 0.75). The whole suite now takes 0.63 of the baseline's
wall with 324 tests more; the tests both commits have take 0.37 of it, and 0.64 of its CPU.

Prints, per side and selection: the tests run, passed and failed, the wall time of pytest and the CPU
time of pytest and its children (user + system). The pytest logs are kept in ``--keep`` (default a
temporary folder, named at the end).
"""

from __future__ import annotations

import argparse
import os
import resource
import shlex
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from _record import ROOT, record

#: The commit issue 22 was filed at (the "today" of its table: 16 min).
BASELINE = "0725c05"
#: Run whole on both sides: their tests differ by name, not by what they run (module doc).
WHOLE_MODULES = ("tests/test_readme.py",)

#: The pytest plugin that keeps the selected tests (written into the run's folder, loaded with -p).
SELECT_PLUGIN = '''"""Keep the tests whose node id is a line of $TAPEID_BENCH_SELECT (a line without '::': a whole module)."""
import os


def pytest_collection_modifyitems(config, items):
    lines = [ln.rstrip("\\n") for ln in open(os.environ["TAPEID_BENCH_SELECT"], encoding="utf-8") if ln.strip()]
    ids = {ln for ln in lines if "::" in ln}
    modules = {ln for ln in lines if "::" not in ln}
    keep, drop = [], []
    for item in items:
        (keep if item.nodeid in ids or item.nodeid.split("::")[0] in modules else drop).append(item)
    if drop:
        config.hook.pytest_deselected(items=drop)
        items[:] = keep
'''


def _run(cmd: list[str], cwd: Path, env: dict | None = None, log: Path | None = None) -> subprocess.CompletedProcess:
    out = subprocess.run(cmd, cwd=cwd, env=env, capture_output=True, text=True)
    if log is not None:
        log.write_text(out.stdout + out.stderr, encoding="utf-8")
    return out


def checkout(commit: str, folder: Path) -> Path:
    """A fresh clone of this repository at ``commit`` with its own virtual environment, installed
    as its README says (``pip install ".[test]"``)."""
    subprocess.run(["git", "clone", "-q", str(ROOT), str(folder)], check=True)
    subprocess.run(["git", "-C", str(folder), "checkout", "-q", commit], check=True)
    subprocess.run([sys.executable, "-m", "venv", str(folder / ".venv")], check=True)
    pip = _run([str(folder / ".venv" / "bin" / "pip"), "install", "-q", ".[test]"], folder)
    if pip.returncode:
        raise SystemExit(f"bench_suite: pip install of {commit} failed:\n{pip.stderr[-2000:]}")
    return folder


def test_line(folder: Path) -> list[str]:
    """The pytest arguments of the commit's ``.ci/run`` (its ``... && pytest ARGS`` line)."""
    for line in (folder / ".ci" / "run").read_text(encoding="utf-8").splitlines():
        if '".[test]"' in line and "&& pytest" in line:
            return shlex.split(line.split("&& pytest", 1)[1])
    raise SystemExit(f"bench_suite: no pytest line in {folder / '.ci' / 'run'}")


def collected(folder: Path, env: dict) -> list[str]:
    out = _run([str(folder / ".venv" / "bin" / "python"), "-m", "pytest", "--collect-only", "-q",
                "-p", "no:cacheprovider"], folder, env)
    ids = [ln for ln in out.stdout.splitlines() if "::" in ln]
    if not ids:
        raise SystemExit(f"bench_suite: nothing collected in {folder}:\n{out.stdout[-1000:]}{out.stderr[-1000:]}")
    return ids


def environment(folder: Path, cache: Path) -> dict:
    """The environment of a CI run of the checkout (``.ci/run``'s variables), its cache empty."""
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "PYTEST_ADDOPTS", "VIRTUAL_ENV")}
    env.update(MPLBACKEND="Agg", CI="true", TAPEID_ARTEFACTS=str(folder / "ci-artefacts"), TAPEID_CACHE=str(cache),
               PATH=f"{folder / '.venv' / 'bin'}:{env.get('PATH', '')}")
    return env


def run_suite(folder: Path, pytest_args: list[str], selection: list[str] | None, keep: Path, tag: str) -> dict:
    """pytest with ``pytest_args`` (its CI's, `test_line`) on ``selection`` (node ids and modules; None:
    all), timed, with an empty compile cache of its own beside the checkout."""
    env = environment(folder, folder.parent / f"cache-{tag}")
    args = [str(folder / ".venv" / "bin" / "python"), "-m", "pytest", *pytest_args, "-p", "no:cacheprovider"]
    if selection is not None:
        plugin = keep / "plugin"
        plugin.mkdir(exist_ok=True)
        (plugin / "tapeid_bench_select.py").write_text(SELECT_PLUGIN, encoding="utf-8")
        chosen = keep / f"{tag}.ids"
        chosen.write_text("\n".join(selection) + "\n", encoding="utf-8")
        env.update(PYTHONPATH=str(plugin), TAPEID_BENCH_SELECT=str(chosen))
        args += ["-p", "tapeid_bench_select"]
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    start = time.perf_counter()
    out = _run(args, folder, env, keep / f"{tag}.log")
    wall = time.perf_counter() - start
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    tail = out.stdout.strip().splitlines()[-1] if out.stdout.strip() else ""
    counts = {word: 0 for word in ("passed", "failed", "error", "skipped", "deselected")}
    for part in tail.strip("= ").split(","):
        bits = part.split()
        for word in counts:
            if len(bits) >= 2 and bits[1].rstrip("s") == word:
                counts[word] = int(bits[0])
    return {"wall_s": round(wall, 1), "cpu_s": round(cpu, 1), **counts, "summary": tail}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--baseline", default=BASELINE, help="the commit to compare with (default %(default)s)")
    ap.add_argument("--whole", action="store_true", help="also each commit's whole suite")
    ap.add_argument("--only", nargs="+", help="run only these test modules on both sides (a check of the script)")
    ap.add_argument("--keep", type=Path, help="folder for the pytest logs (default a temporary one)")
    args = ap.parse_args(argv)
    head = subprocess.run(["git", "-C", str(ROOT), "rev-parse", "--short", "HEAD"], capture_output=True,
                          text=True, check=True).stdout.strip()
    keep = args.keep or Path(tempfile.mkdtemp(prefix="tapeid-bench-suite-"))
    keep.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(prefix="tapeid-bench-suite-") as tmp:
        sides = {"baseline": args.baseline, "head": head}
        folders = {}
        for side, commit in sides.items():
            print(f"{side} {commit}: clone, virtual environment, pip install", flush=True)
            folders[side] = checkout(commit, Path(tmp) / side)
        ids = {side: collected(f, environment(f, Path(tmp) / "collect-cache")) for side, f in folders.items()}
        shared = set(ids["baseline"]) & set(ids["head"])
        if args.only:
            common = list(args.only)
        else:
            common = sorted(i for i in shared if i.split("::")[0] not in WHOLE_MODULES) + list(WHOLE_MODULES)
        lines = {side: test_line(f) for side, f in folders.items()}
        selections = {"same tests": common}
        if args.whole and not args.only:
            selections["whole suite"] = None
        results: dict = {}
        for name, selection in selections.items():
            for side, folder in folders.items():
                tag = f"{side}-{name.replace(' ', '-')}"
                print(f"{side} {sides[side]}, {name}: pytest {' '.join(lines[side])}", flush=True)
                results.setdefault(name, {})[side] = r = run_suite(folder, lines[side], selection, keep, tag)
                print(f"  {r['summary']}  (wall {r['wall_s']:.0f} s, CPU {r['cpu_s']:.0f} s)", flush=True)
    print(f"\nthe test suite, {args.baseline} (issue 22's today: 16 min) against {head} (target 12 min); "
          f"tests collected: {len(ids['baseline'])} and {len(ids['head'])}, shared by id {len(shared)}")
    print(f"{'selection':<12} {'side':<9} {'commit':<8} {'passed':>6} {'failed':>6} {'wall':>9} {'CPU':>9}")
    for name, by_side in results.items():
        for side, r in by_side.items():
            print(f"{name:<12} {side:<9} {sides[side]:<8} {r['passed']:>6} {r['failed'] + r['error']:>6} "
                  f"{r['wall_s'] / 60:>7.1f} m {r['cpu_s'] / 60:>7.1f} m")
    print(f"(pytest logs: {keep})")
    if not args.only:
        # the record's command line without --keep (where the logs went says nothing of the figures)
        given = sys.argv[1:] if argv is None else list(argv)
        if "--keep" in given:
            del given[given.index("--keep"):given.index("--keep") + 2]
        record("bench_suite", given,
               {name: {side: {k: v for k, v in r.items() if k != "summary"} for side, r in by_side.items()}
                for name, by_side in results.items()})
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
