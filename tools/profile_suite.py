"""Where the test suite's time goes: the suite (or any pytest selection) run under py-spy, and its
samples summed by owner (test module, command, notebook kernel), by tapeid hot spot and by import.
Issue 22's suite target is CPU-bound (both cores busy for the whole run): what to make cheaper is
what this prints.

    python tools/profile_suite.py                        # the whole suite, -n auto, a cold compile cache
    python tools/profile_suite.py -- tests/test_tune.py  # any pytest arguments after --
    python tools/profile_suite.py --raw prof.txt         # the tables of a recorded run (py-spy --format raw)

py-spy (``pip install py-spy``; not a dependency of tapeid) samples every process of the run at
``--rate`` Hz: pytest's workers, the commands the tests start, the notebook kernels, the worker
pools. A sample is one thread's stack while py-spy deems it busy; seconds are samples / rate. So
the figures are thread time, not wall time, and py-spy counts some waits as busy (an event loop's
poll in a notebook kernel): read the shares. A compiler run (gcc, of the compiled simulators and
of the logs fit's chain) is no Python process and py-spy does not sample it: the run's compiler
is a wrapper (`compiler_wrapper`, as ``$CC``) that logs each compile's CPU seconds, summed by
library (its name without the hash) in a table of its own.
"""

from __future__ import annotations

import argparse
import os
import re
import shutil
import stat
import subprocess
import sys
import tempfile
from collections import Counter
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
#: A frame of py-spy's raw format: ``function (file:line)``.
FRAME = re.compile(r"^(?P<function>.*) \((?P<file>[^():]+):(?P<line>\d+)\)$")
#: A test module in a frame's file (py-spy shortens paths to the part below sys.path).
TEST_MODULE = re.compile(r"(?:^|/)(test_\w+\.py)$")


@dataclass(frozen=True)
class Sample:
    """One line of py-spy's raw output: the stack (outermost first) and how many samples had it."""

    frames: tuple[str, ...]
    count: int


def parse_raw(lines: Iterable[str]) -> list[Sample]:
    """The samples of py-spy's raw (collapsed) output; a line that is no ``stack count`` (a command
    line with a newline in it, cut in two) is skipped."""
    out = []
    for line in lines:
        stack, _, count = line.rstrip("\n").rpartition(" ")
        if stack and count.isdigit():
            out.append(Sample(tuple(stack.split(";")), int(count)))
    return out


def _process_command(frames: tuple[str, ...]) -> str:
    """The command line of the sampled process (the innermost ``process N:"..."`` frame)."""
    procs = [f for f in frames if f.startswith("process ")]
    if not procs:
        return ""
    text = procs[-1].split(":", 1)[1] if ":" in procs[-1] else procs[-1]
    return text.strip().strip('"')


def owner(frames: tuple[str, ...]) -> str:
    """Who the sample's time is for: the test module on the stack, else the kind of process (a
    ``tapeid`` command by its subcommand, a notebook kernel, a worker of a process pool, pytest
    itself: collection, scheduling, fixtures of conftest)."""
    for f in frames:
        m = FRAME.match(f)
        if m:
            t = TEST_MODULE.search(m["file"])
            if t:
                return t.group(1)
    cmd = _process_command(frames)
    words = cmd.split()
    for i, w in enumerate(words):
        if w.endswith("/tapeid") or w == "tapeid" or (w == "tapeid.cli" and i and words[i - 1] == "-m"):
            return "command: tapeid " + (words[i + 1] if i + 1 < len(words) else "")
    if "ipykernel" in cmd:
        return "notebook kernel"
    if "multiprocessing" in cmd or "spawn_main" in cmd or "forkserver" in cmd:
        # a pool's worker (the report's batch, the blind check): named by the first tapeid function it runs
        first = next((_function(f) for f in frames if "(tapeid/" in f), "")
        return "worker process" + (f": {first}" if first else "")
    if "pytest" in cmd or "sys.stdin.readline" in cmd:  # pytest and its xdist workers (execnet)
        return "pytest"
    return "other: " + (cmd[:60] or "?")


def _function(frame: str) -> str:
    """``function (file)`` of a frame, without its line: the lines of one function are one place."""
    m = FRAME.match(frame)
    return f"{m['function']} ({m['file']})" if m else frame


def hot_spot(frames: tuple[str, ...]) -> str:
    """Where the sample is in tapeid: the innermost function in ``tapeid/`` (native code it calls,
    IPOPT, a compiled chain, counts there) with its caller in tapeid; outside tapeid, the innermost
    function."""
    inside = [f for f in frames if "(tapeid/" in f]
    if not inside:
        return "(outside tapeid) " + (_function(frames[-1]) if frames else "?")
    return " < ".join(_function(f) for f in reversed(inside[-2:]))


def is_import(frames: tuple[str, ...]) -> bool:
    return any(f.startswith("_find_and_load ") for f in frames)


def imported_root(frames: tuple[str, ...]) -> str:
    """The first package an import (of tapeid, of a test module, of a notebook cell) loads that is
    not tapeid itself: what an import costs is mostly its third-party packages; when it loads
    nothing outside tapeid, the innermost tapeid module (its own code at import)."""
    modules = [m["file"] for f in frames if f.startswith("<module> (") and (m := FRAME.match(f))]
    outside = [b for b in modules[1:] if not b.startswith("tapeid/")]
    if outside:
        return outside[0].split("/")[0]
    own = [b for b in modules if b.startswith("tapeid/")]
    return own[-1] if own else (modules or ["?"])[0]


@dataclass(frozen=True)
class Summary:
    """The samples summed [s]: in all, by `owner`, by `hot_spot`, in imports and by `imported_root`."""

    rate_hz: float
    total_s: float
    by_owner: tuple[tuple[str, float], ...]
    by_spot: tuple[tuple[str, float], ...]
    import_s: float
    by_import: tuple[tuple[str, float], ...]


def summarise(samples: Iterable[Sample], rate_hz: float) -> Summary:
    if rate_hz <= 0:
        raise ValueError(f"rate_hz: expected a positive sampling rate, got {rate_hz}")
    owners, spots, imports = Counter(), Counter(), Counter()
    total = 0
    for s in samples:
        total += s.count
        owners[owner(s.frames)] += s.count
        if is_import(s.frames):
            imports[imported_root(s.frames)] += s.count
        else:
            spots[hot_spot(s.frames)] += s.count

    def seconds(c: Counter) -> tuple[tuple[str, float], ...]:
        return tuple((k, v / rate_hz) for k, v in c.most_common())

    return Summary(rate_hz, total / rate_hz, seconds(owners), seconds(spots), sum(imports.values()) / rate_hz,
                   seconds(imports))


def report(summary: Summary, top: int = 25) -> str:
    """The tables, each row its seconds and its share of all samples."""
    total = summary.total_s or 1.0

    def table(title: str, rows: tuple[tuple[str, float], ...]) -> list[str]:
        out = [f"\n{title}", f"{'s':>8} {'share':>6}  what"]
        out += [f"{v:8.1f} {100 * v / total:5.1f}%  {k}" for k, v in rows[:top]]
        if len(rows) > top:
            rest = sum(v for _, v in rows[top:])
            out.append(f"{rest:8.1f} {100 * rest / total:5.1f}%  ({len(rows) - top} more)")
        return out

    lines = [f"samples: {summary.total_s:.1f} s of busy thread time at {summary.rate_hz:g} Hz; "
             f"imports {summary.import_s:.1f} s ({100 * summary.import_s / total:.1f} %)"]
    lines += table("by owner (test module, command, process)", summary.by_owner)
    lines += table("by hot spot (innermost tapeid frame < its caller; imports apart)", summary.by_spot)
    lines += table("imports, by the first package outside tapeid they load", summary.by_import)
    return "\n".join(lines)


#: The compiler wrapper's source (`compiler_wrapper`): runs the real compiler, then appends
#: ``output-file user+system-CPU-seconds`` to the log.
WRAPPER = """#!{python}
import os, resource, subprocess, sys
args = sys.argv[1:]
out = args[args.index("-o") + 1] if "-o" in args[:-1] else "?"
before = resource.getrusage(resource.RUSAGE_CHILDREN)
code = subprocess.call([{compiler!r}, *args])
after = resource.getrusage(resource.RUSAGE_CHILDREN)
cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
with open({log!r}, "a") as fh:
    fh.write(f"{{os.path.basename(out)}} {{cpu:.3f}}\\n")
sys.exit(code)
"""


def compiler_wrapper(folder: Path, log: Path, compiler: str) -> Path:
    """An executable in ``folder`` that runs ``compiler`` with its arguments and logs each run's
    output file and CPU seconds to ``log`` (for ``$CC``: tapeid compiles with ``$CC`` first)."""
    path = folder / "cc"
    path.write_text(WRAPPER.format(python=sys.executable, compiler=compiler, log=str(log)))
    path.chmod(path.stat().st_mode | stat.S_IXUSR)
    return path


#: A compiled library's name: the part before its hash (``tapeid_logs_step_0799e44ccd-64ee...so``
#: -> ``tapeid_logs_step``), so that a kind of library is one row.
LIBRARY = re.compile(r"^(?P<kind>[a-z0-9_]+?)(?:_[0-9a-f]{10})?-[0-9a-f]+\.")


def compiles(lines: Iterable[str]) -> tuple[tuple[str, int, float], ...]:
    """``(library kind, compiles, CPU seconds)`` of the wrapper's log, the costliest first; a line
    that is not ``name seconds`` is skipped."""
    count, cpu = Counter(), Counter()
    for line in lines:
        name, _, seconds = line.strip().rpartition(" ")
        try:
            value = float(seconds)
        except ValueError:
            continue
        m = LIBRARY.match(name)
        kind = m["kind"] if m else name
        count[kind] += 1
        cpu[kind] += value
    return tuple((k, count[k], cpu[k]) for k, _ in cpu.most_common())


def compile_report(rows: tuple[tuple[str, int, float], ...]) -> str:
    total = sum(c for _, _, c in rows)
    out = [f"\ncompiler (not sampled): {sum(n for _, n, _ in rows)} compiles, {total:.1f} s of CPU",
           f"{'s':>8} {'count':>6}  library"]
    out += [f"{c:8.1f} {n:6d}  {k}" for k, n, c in rows]
    return "\n".join(out)


def record(raw: Path, rate_hz: float, pytest_args: list[str], warm: bool) -> int:
    """The suite run under py-spy into ``raw`` (and its compiles' CPU into ``raw`` + ``.cc``);
    pytest's exit status."""
    spy = shutil.which("py-spy") or shutil.which("py-spy", path=str(Path(sys.executable).parent))
    if spy is None:
        raise SystemExit("profile_suite: py-spy not found (pip install py-spy); or pass --raw FILE of a recorded run")
    env = dict(os.environ)
    env.setdefault("MPLBACKEND", "Agg")
    with tempfile.TemporaryDirectory(prefix="tapeid-cache-") as cache:
        if not warm:
            env["TAPEID_CACHE"] = cache  # as CI runs it: every library compiled once, in the run
        compiler = next((shutil.which(c) for c in (env.get("CC"), "cc", "gcc", "clang") if c and shutil.which(c)), None)
        log = Path(f"{raw}.cc")
        log.write_text("")
        if compiler is not None:
            env["CC"] = str(compiler_wrapper(Path(cache), log, compiler))
        cmd = [spy, "record", "--subprocesses", "--rate", f"{rate_hz:g}", "--format", "raw", "-o", str(raw), "--",
               sys.executable, "-m", "pytest", "-p", "no:cacheprovider", *(pytest_args or ["-n", "auto"])]
        print("profile_suite:", " ".join(cmd), file=sys.stderr)
        return subprocess.run(cmd, cwd=ROOT, env=env).returncode


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    pytest_args = argv[argv.index("--") + 1:] if "--" in argv else []
    own = argv[:argv.index("--")] if "--" in argv else argv
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--raw", type=Path, help="py-spy's raw output of a recorded run: its tables, nothing run")
    ap.add_argument("--out", type=Path, default=Path("profile-suite.txt"), help="where a new run's samples go")
    ap.add_argument("--rate", type=float, default=40.0, help="samples per second and thread (default 40)")
    ap.add_argument("--warm", action="store_true", help="keep $TAPEID_CACHE (default: a fresh one, as CI)")
    ap.add_argument("--top", type=int, default=25, help="rows per table")
    args = ap.parse_args(own)
    status = 0
    if args.raw is None:
        status = record(args.out, args.rate, pytest_args, args.warm)
        args.raw = args.out
    if not args.raw.is_file():
        raise SystemExit(f"profile_suite: {args.raw}: no such file (py-spy's raw output expected)")
    with open(args.raw, encoding="utf-8", errors="replace") as fh:
        print(report(summarise(parse_raw(fh), args.rate), args.top))
    cc_log = Path(f"{args.raw}.cc")
    if cc_log.is_file():
        print(compile_report(compiles(cc_log.read_text(encoding="utf-8").splitlines())))
    return status


if __name__ == "__main__":
    sys.exit(main())
