"""Ctrl-C (issue 23 item 5): a real SIGINT stops every command within a second, in IPOPT solves too.

IPOPT, through CasADi, catches SIGINT: the solve returned "NonIpopt_Exception_Thrown" with a
``KeyboardInterruptException`` warning on stderr and the command ran on to exit 0. The commands
below are started as real processes; once their progress shows the fit under way, SIGINT is sent
and the time to their exit is measured (printed; bounded here by 5 s, the requirement is 1 s:
tests on a loaded machine are no benchmark). Each must exit 130 with one line, no CasADi warning
and no traceback, and leave in its output folder only complete files: no temporary file, a report
folder either complete or without its report.json, an index that parses.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import casadi as ca
import numpy as np
import pytest

from tapeid.cli import INTERRUPT_AGAIN_S
from tapeid.model import OK_STATUSES, ipopt_solver

ROOT = Path(__file__).resolve().parents[1]
FIG4 = ROOT / "datasets" / "paper-fig4"
#: The bound of the test [s] (the requirement: 1 s; see the module doc).
BOUND_S = 5.0


def _as_in_a_terminal() -> None:
    """A child's SIGINT as a foreground command's: the default. A suite started in the background
    (``cmd &`` in a script, ``nohup``) ignores SIGINT, its children inherit that, and Python (and
    tapeid's command line) then leaves the signal ignored, as a background job should."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)


@pytest.fixture
def sigint_default():
    """Python's own SIGINT handler for an in-process test, whatever the suite was started with."""
    previous = signal.signal(signal.SIGINT, signal.default_int_handler)
    yield
    signal.signal(signal.SIGINT, previous)


def _long_problem(n: int = 3000):
    """An extended Rosenbrock problem that IPOPT (L-BFGS, no acceptable stop) works on for seconds."""
    x = ca.SX.sym("x", n)
    f = ca.sum1(100 * (x[1:] - x[:-1] ** 2) ** 2 + (1 - x[:-1]) ** 2)
    # max_wall_time: a Ctrl-C that is lost fails the test in a minute instead of hanging the suite
    return ipopt_solver("long", {"x": x, "f": f}, {"max_iter": 100000, "tol": 1e-30, "acceptable_iter": 0,
                                                    "hessian_approximation": "limited-memory",
                                                    "max_wall_time": 60.0}), n


#: A process of its own for the solve: the library's state left by the suite's other tests (a compiled
#: step's OpenMP threads, handlers) is not this test's subject; a real SIGINT to a real process is.
_SOLVE_SCRIPT = """
import json, sys, time
import numpy as np
sys.path.insert(0, sys.argv[1])
from test_interrupt import _long_problem
solver, n = _long_problem()
print("solving", file=sys.stderr, flush=True)
try:
    solver(x0=np.zeros(n))
    raised = False
except KeyboardInterrupt:
    raised = True
print(json.dumps({"raised": raised, "status": solver.stats()["return_status"],
                  "iterations": solver.stats()["iter_count"]}), flush=True)
"""


def test_a_sigint_during_a_solve_raises_keyboard_interrupt_without_casadi_warning():
    proc = subprocess.Popen([sys.executable, "-c", _SOLVE_SCRIPT, str(ROOT / "tests")], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, env={**os.environ, "PYTHONPATH": str(ROOT)},
                            preexec_fn=_as_in_a_terminal)
    assert proc.stderr.readline().strip() == "solving"
    time.sleep(0.5)  # into IPOPT's iterations
    t0 = time.perf_counter()
    proc.send_signal(signal.SIGINT)
    out, err = proc.communicate(timeout=120)
    after = time.perf_counter() - t0
    doc = json.loads(out)
    print(f"\nsolve stopped, process ended {after * 1e3:.1f} ms after SIGINT ({doc['iterations']} iterations)")
    assert doc["raised"] and after < BOUND_S, (doc, err)
    assert doc["status"] not in OK_STATUSES  # it did stop, not finish
    assert "KeyboardInterruptException" not in err  # CasADi's warning held back


class _SlowTerm(ca.Callback):
    """A zero term of the objective evaluated in Python, slowly: nearly all of the solve's time is
    spent inside its evaluations, where CasADi also looks for a pending signal."""

    def __init__(self, n: int):
        ca.Callback.__init__(self)
        self.n, self.calls = n, 0
        self.construct("slow_term", {})

    def get_sparsity_in(self, i):
        return ca.Sparsity.dense(self.n, 1)

    def eval(self, arg):
        self.calls += 1
        time.sleep(0.01)
        return [0.0]

    def has_jacobian(self):
        return True

    def get_jacobian(self, name, inames, onames, opts):
        x, out = ca.MX.sym("x", self.n), ca.MX.sym("out", 1)
        return ca.Function(name, [x, out], [ca.MX.zeros(1, self.n)], inames, onames, opts)


def test_a_sigint_inside_an_evaluation_stops_the_solve_in_process(capfd, sigint_default):
    """The race of the old handler (the module doc of tapeid/model/_ipopt.py): a KeyboardInterrupt
    raised inside a function evaluation was a failed evaluation, the Ctrl-C spent and the solve run
    on. Here the signal lands inside one (the slow term takes ~all of the time): the solve stops."""
    n = 200
    x = ca.MX.sym("x", n)
    term = _SlowTerm(n)
    f = ca.sumsqr(x - 1) * ca.sumsqr(x + 1) + term(x)
    solver = ipopt_solver("slow", {"x": x, "f": f}, {"max_iter": 100000, "tol": 1e-30, "acceptable_iter": 0,
                                                      "hessian_approximation": "limited-memory",
                                                      "max_wall_time": 60.0})
    sent = []

    def fire():
        time.sleep(0.5)
        sent.append(time.perf_counter())
        os.kill(os.getpid(), signal.SIGINT)

    threading.Thread(target=fire, daemon=True).start()
    with pytest.raises(KeyboardInterrupt):
        solver(x0=np.linspace(-3, 3, n))
    after = time.perf_counter() - sent[0]
    assert term.calls > 20  # the signal came during the solve, among its evaluations
    assert after < BOUND_S, after
    assert solver.stats()["return_status"] == "User_Requested_Stop"
    assert "KeyboardInterruptException" not in capfd.readouterr().err
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler  # the handler is given back


_SWALLOW_SCRIPT = """
import sys, time
sys.path.insert(0, sys.argv[1])
from tapeid.cli import _Interrupts
interrupts = _Interrupts("swallow")
try:
    print("waiting", flush=True)  # inside the try: the test's SIGINT may come at once
    while True:
        time.sleep(0.01)
except KeyboardInterrupt:  # a library that takes the Ctrl-C as a failed step and goes on
    t0 = time.perf_counter()
    print("lost", flush=True)
try:
    while True:
        time.sleep(0.01)
except KeyboardInterrupt:
    print(f"raised again after {time.perf_counter() - t0:.2f} s", flush=True)
    interrupts.end(130, say=False)
"""


def test_an_interrupt_that_a_library_drops_is_raised_again():
    proc = subprocess.Popen([sys.executable, "-c", _SWALLOW_SCRIPT, str(ROOT)], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, preexec_fn=_as_in_a_terminal)
    assert proc.stdout.readline().strip() == "waiting"
    proc.send_signal(signal.SIGINT)
    out, err = proc.communicate(timeout=60)
    lines = out.splitlines()
    assert proc.returncode == 130 and lines[0] == "lost", (out, err)
    again = float(lines[1].split()[3])
    assert INTERRUPT_AGAIN_S - 0.5 < again < INTERRUPT_AGAIN_S + 2.0, lines


_LOST_SCRIPT = """
import sys, time
sys.path.insert(0, sys.argv[1])
import tapeid.cli as cli

def run(args, name):  # a command in which a library drops the Ctrl-C, and that ends before it is raised again
    try:
        print("waiting", flush=True)
        while True:
            time.sleep(0.01)
    except KeyboardInterrupt:
        print("lost", flush=True)
    return 0

cli._run = run
sys.argv = ["tapeid", "model", "--r1", "0.013", "--r2", "0.019"]
sys.exit(cli.main())
"""


def test_a_command_that_ends_after_a_lost_interrupt_exits_130_not_0():
    """identify once ended with exit 0 after its Ctrl-C (the interrupt dropped inside CasADi in its
    last second, the command done before `INTERRUPT_AGAIN_S`): a command that ends after a Ctrl-C
    it did not stop on says "interrupted" and exits 130 (what it computed after the loss may hold
    a solve the lost interrupt failed)."""
    proc = subprocess.Popen([sys.executable, "-c", _LOST_SCRIPT, str(ROOT)], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, preexec_fn=_as_in_a_terminal)
    assert proc.stdout.readline().strip() == "waiting"
    proc.send_signal(signal.SIGINT)
    out, err = proc.communicate(timeout=60)
    assert proc.returncode == 130 and out.splitlines() == ["lost"], (out, err)
    assert err.strip().splitlines() == ["tapeid model: interrupted"], err


def test_a_solve_without_interrupt_converges_as_before():
    x = ca.SX.sym("x", 2)
    solver = ipopt_solver("small", {"x": x, "f": (x[0] - 1) ** 2 + (x[1] + 2) ** 2})
    sol = solver(x0=[0, 0])
    assert solver.stats()["return_status"] == "Solve_Succeeded"
    np.testing.assert_allclose(np.asarray(sol["x"]).ravel(), [1.0, -2.0], atol=1e-8)


class _Command:
    """A tapeid command run as its own process (``python -m tapeid.cli``), stderr read as it comes."""

    def __init__(self, *args: str, cwd: Path):
        env = {**os.environ, "PYTHONPATH": str(ROOT)}
        self.proc = subprocess.Popen([sys.executable, "-m", "tapeid.cli", *args], cwd=cwd, env=env,
                                     stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, preexec_fn=_as_in_a_terminal)
        self.lines: list[str] = []
        self.reader = threading.Thread(target=self._read, daemon=True)
        self.reader.start()

    def _read(self) -> None:
        for line in self.proc.stderr:
            self.lines.append(line.rstrip("\n"))

    def wait_for(self, marker: str, timeout: float = 240.0) -> None:
        t0 = time.monotonic()
        while not any(marker in line for line in self.lines):
            if self.proc.poll() is not None:
                raise AssertionError(f"exited {self.proc.returncode} before '{marker}': {self.lines[-5:]}")
            if time.monotonic() - t0 > timeout:
                self.proc.kill()
                raise AssertionError(f"no '{marker}' in {timeout} s: {self.lines[-5:]}")
            time.sleep(0.02)

    def interrupt(self) -> float:
        """SIGINT now; the seconds until the process exits."""
        t0 = time.perf_counter()
        self.proc.send_signal(signal.SIGINT)
        try:
            self.proc.wait(timeout=60)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            raise AssertionError(f"still running 60 s after SIGINT: {self.lines[-5:]}") from None
        seconds = time.perf_counter() - t0
        self.reader.join(5)
        self.proc.stdout.close()
        return seconds


def _check_stopped(cmd: _Command, name: str, seconds: float) -> None:
    print(f"tapeid {name}: exit {cmd.proc.returncode} {seconds:.2f} s after SIGINT")
    assert cmd.proc.returncode == 130, cmd.lines[-5:]
    assert seconds < BOUND_S
    said = [line for line in cmd.lines if "interrupted" in line]
    assert len(said) == 1 and said[0].startswith(f"tapeid {name}: interrupted"), cmd.lines[-5:]
    assert cmd.lines[-1] == said[0]
    assert not any("Traceback" in line or "KeyboardInterruptException" in line or "WARNING" in line
                   for line in cmd.lines), cmd.lines


def _check_folder(out: Path) -> list[str]:
    """Nothing half-written under ``out``: no temporary file, every JSON parses, a report folder
    holding report.json has every file it lists. Returns the files found (relative)."""
    if not out.exists():
        return []
    files = sorted(str(p.relative_to(out)) for p in out.rglob("*") if p.is_file())
    assert not [f for f in files if f.endswith(".tmp")], files
    for f in files:
        if f.endswith(".json"):
            doc = json.loads((out / f).read_text(encoding="utf-8"))
            if Path(f).name == "report.json":
                folder = (out / f).parent
                missing = [k for k in doc.get("files", {}) if not (folder / k).is_file()]
                assert not missing, (f, missing)
    return files


@pytest.mark.parametrize("marker", ["step 1: trying", "standard errors from the scatter"])
def test_identify_stops_on_sigint_in_the_fit(marker, tmp_path):
    cmd = _Command("identify", str(FIG4), "-o", str(tmp_path / "out"), cwd=tmp_path)
    cmd.wait_for(marker)
    _check_stopped(cmd, "identify", cmd.interrupt())
    assert _check_folder(tmp_path / "out") == []  # identify writes its folder only at the end


def test_identify_stops_on_sigint_while_the_engine_is_built(tmp_path):
    cmd = _Command("identify", str(FIG4), cwd=tmp_path)
    cmd.wait_for("building the fitting engine")
    _check_stopped(cmd, "identify", cmd.interrupt())


def test_diagnose_stops_on_sigint_in_the_selection(tmp_path):
    cmd = _Command("diagnose", str(FIG4), "-o", str(tmp_path / "out"), cwd=tmp_path)
    cmd.wait_for("step 1: trying")
    _check_stopped(cmd, "diagnose", cmd.interrupt())
    assert _check_folder(tmp_path / "out") == []


def test_report_stops_on_sigint_and_leaves_only_complete_files(tmp_path):
    out = tmp_path / "reports"
    cmd = _Command("report", str(FIG4), "-o", str(out), cwd=tmp_path)
    cmd.wait_for("identify (2/3)")
    time.sleep(2.0)  # into the fit
    _check_stopped(cmd, "report", cmd.interrupt())
    files = _check_folder(out)
    assert "paper-fig4/report.json" not in files  # the unfinished report is not there
    if "index.json" in files:  # the index says so
        doc = json.loads((out / "index.json").read_text(encoding="utf-8"))
        assert [e["status"] for e in doc["datasets"]] == ["pending"]


def _descendants(pid: int) -> set[int]:
    """The processes below ``pid`` (Linux: /proc/PID/task/*/children)."""
    out: set[int] = set()
    for task in Path(f"/proc/{pid}/task").glob("*"):
        try:
            kids = [int(k) for k in (task / "children").read_text().split()]
        except OSError:
            continue
        for k in kids:
            out |= {k} | _descendants(k)
    return out


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"


def test_report_with_workers_stops_them_on_sigint(tmp_path):
    out = tmp_path / "reports"
    second = tmp_path / "second"
    second.symlink_to(FIG4, target_is_directory=True)
    cmd = _Command("report", str(FIG4), str(second), "-o", str(out), "--jobs", "2", cwd=tmp_path)
    cmd.wait_for("identify (2/3)")
    time.sleep(2.0)
    workers = _descendants(cmd.proc.pid)
    assert len(workers) >= 2, workers  # the two workers (and the queue's manager)
    _check_stopped(cmd, "report", cmd.interrupt())
    t0 = time.perf_counter()
    while any(_alive(p) for p in workers) and time.perf_counter() - t0 < BOUND_S:
        time.sleep(0.05)
    print(f"  its {len(workers)} child processes gone {time.perf_counter() - t0:.2f} s after the parent")
    assert not [p for p in workers if _alive(p)]  # none left writing a report
    files = _check_folder(out)
    assert not [f for f in files if f.endswith("report.json")], files


def test_blindcheck_stops_on_sigint(tmp_path):
    out = tmp_path / "check"
    cmd = _Command("blindcheck", "--cases", "2", "-o", str(out), cwd=tmp_path)
    cmd.wait_for("case 1/2")
    time.sleep(8.0)  # into the case's diagnosis
    _check_stopped(cmd, "blindcheck", cmd.interrupt())
    assert "blindcheck.json" not in _check_folder(out)


def test_tune_stops_on_sigint_in_its_nlp(tmp_path):
    out = tmp_path / "tuned.toml"
    cmd = _Command("tune", str(ROOT / "design" / "tune.toml"), "--plant", str(ROOT / "tests" / "data" / "fit-paper-fig4.json"),
                   "-o", str(out), cwd=tmp_path)
    cmd.wait_for("start design")
    time.sleep(1.0)  # into the IPOPT solves from the starts
    _check_stopped(cmd, "tune", cmd.interrupt())
    assert not out.exists() and not list(tmp_path.glob(".*tmp"))


def test_a_command_started_with_sigint_ignored_keeps_it_ignored(tmp_path):
    """A background job (``tapeid identify ... &`` in a script) is not stopped by the terminal's
    Ctrl-C: it runs to its end and writes its outputs."""
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    proc = subprocess.Popen([sys.executable, "-m", "tapeid.cli", "identify", str(FIG4), "-o", str(tmp_path / "out")],
                            cwd=tmp_path, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_IGN))
    err = []
    for line in proc.stderr:
        err.append(line)
        if "step 1: trying" in line:
            break
    proc.send_signal(signal.SIGINT)
    out, rest = proc.communicate(timeout=600)
    err.append(rest)
    assert proc.returncode == 0 and "interrupted" not in "".join(err), err[-3:]
    assert (tmp_path / "out" / "fit.json").is_file()


def test_an_error_that_a_ctrl_c_caused_is_the_interrupt_not_a_bug(capsys):
    # A KeyboardInterrupt raised by the handler inside a C call that then returns a result surfaces
    # as "SystemError: ... returned a result with an exception set" (seen in blindcheck): exit 130.
    import argparse  # here: only this test builds a command's namespace by hand

    from tapeid.cli import EXIT_ERROR, EXIT_INTERRUPTED, _run

    def interrupted_inside_c(args):
        try:
            raise KeyboardInterrupt
        except KeyboardInterrupt as exc:
            raise SystemError("<built-in method __array__> returned a result with an exception set") from exc

    def a_bug(args):
        raise SystemError("a bug of ours")

    assert _run(argparse.Namespace(func=interrupted_inside_c, debug=False), "blindcheck") == EXIT_INTERRUPTED
    assert capsys.readouterr().err == "tapeid blindcheck: interrupted\n"
    assert _run(argparse.Namespace(func=a_bug, debug=False), "blindcheck") == EXIT_ERROR
    assert "SystemError: a bug of ours (unexpected" in capsys.readouterr().err
