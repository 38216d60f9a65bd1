"""IPOPT through CasADi, set up in one place: the options every solve shares, and a Ctrl-C that stops.

Every IPOPT problem of tapeid (the fitting engine of `tapeid.ident`, the tuning NLP of
`tapeid.tune`) is built by `ipopt_solver`, which adds the options they all share (quiet unless
``TAPEID_IPOPT_DEBUG`` is set, no banner, no timing table) to the problem's own.

Ctrl-C. CasADi's IPOPT interface polls for a pending signal at each iteration and inside the
evaluations of the problem's functions (``PyErr_CheckSignals``, which runs Python's SIGINT handler).
A `KeyboardInterrupt` raised by the handler is taken as a failed solve (status
``NonIpopt_Exception_Thrown``, with a ``KeyboardInterruptException`` warning) when the iteration's
check meets it, and as a failed *evaluation* when an evaluation's check meets it: IPOPT shortens its
step and goes on, and the Ctrl-C is spent. Which check meets a signal is a race, lost more often on
a loaded machine (a test's solve ran on for a minute after its SIGINT, and re-raising the interrupt
every 20 ms did not always win it either). So during a solve `IpoptSolver`'s handler raises
nothing: it records the interrupt, and the solve's iteration callback (CasADi's
``iteration_callback``, called at the end of every IPOPT iteration) returns 1, which IPOPT obeys
with ``User_Requested_Stop``; the interrupt is raised again as soon as CasADi returns (within one
iteration of the signal: milliseconds; within ``iteration_callback_step`` iterations for a solver
that runs the callback only every few, as the fitting engine's: each run costs CasADi a gradient).
The command line turns it into exit status 130 with one line.
Only the main thread receives signals, so a solve in another thread runs as CasADi runs it.

Building a problem is one long call too: CasADi's Jacobian of the fitting engine's whole residual
takes seconds and looks for no signal, so Python's handler waits for its end. CasADi lets go of
the GIL in such calls, so `interruptible` runs a build in a thread that the main thread waits
for in short steps, taking the Ctrl-C at once; the build, dropped, ends in the background, and the
next `interruptible` build waits for it first (two CasADi builds never run at once). Any other long
call that looks for no signal is the command line's to cut short (`tapeid.cli`: the process ends
half a second after a Ctrl-C that Python's handler has not taken).
"""

from __future__ import annotations

__all__ = ["OK_STATUSES", "IpoptSolver", "interruptible", "ipopt_solver"]

import io
import os
import signal
import sys
import threading
from collections.abc import Callable, Mapping
from typing import Any, TypeVar

import casadi as ca

T = TypeVar("T")

#: IPOPT's statuses of a converged solve.
OK_STATUSES = ("Solve_Succeeded", "Solved_To_Acceptable_Level")


def print_level() -> int:
    """IPOPT's print level: 0, or 5 when the environment sets ``TAPEID_IPOPT_DEBUG`` (for diagnosis)."""
    return 5 if os.environ.get("TAPEID_IPOPT_DEBUG") else 0


def ipopt_options(ipopt: Mapping[str, Any] | None = None, **casadi: Any) -> dict:
    """The nlpsol options of a solve: the shared ones, IPOPT's own ``ipopt`` (names without the
    ``ipopt.`` prefix) and CasADi's ``casadi`` (``hess_lag``, ``expand``...)."""
    return {"ipopt.print_level": print_level(), "ipopt.sb": "yes", "print_time": False,
            **{f"ipopt.{k}": v for k, v in (ipopt or {}).items()}, **casadi}


class _StopRequest(ca.Callback):
    """CasADi's ``iteration_callback`` of a solve: 1 (stop) once `requested`, else 0 (module doc).

    Its inputs are the solver's outputs at the current iterate (``nlpsol_out``: x, f, g, lam_x,
    lam_g, lam_p), read by nothing."""

    def __init__(self, name: str, n_x: int, n_g: int, n_p: int):
        ca.Callback.__init__(self)
        self.requested = False
        self._sizes = {"x": n_x, "f": 1, "g": n_g, "lam_x": n_x, "lam_g": n_g, "lam_p": n_p}
        self.construct(f"{name}_stop_request", {})

    def get_n_in(self) -> int:
        return ca.nlpsol_n_out()

    def get_n_out(self) -> int:
        return 1

    def get_name_in(self, i: int) -> str:
        return ca.nlpsol_out(i)

    def get_sparsity_in(self, i: int) -> ca.Sparsity:
        return ca.Sparsity.dense(self._sizes[ca.nlpsol_out(i)], 1)

    def eval(self, arg):
        return [1 if self.requested else 0]


def _numel(nlp: Mapping[str, Any], key: str) -> int:
    return int(nlp[key].numel()) if key in nlp else 0


class IpoptSolver:
    """A CasADi IPOPT solver (``casadi.nlpsol``) whose call raises `KeyboardInterrupt` on Ctrl-C
    (module doc); ``stats()`` as CasADi's."""

    def __init__(self, name: str, nlp: Mapping[str, Any], ipopt: Mapping[str, Any] | None = None,
                 **casadi: Any):
        self.name = name
        nlp = dict(nlp)
        # Kept referenced for the solver's life: CasADi holds the callback without owning it.
        self._stop = _StopRequest(name, _numel(nlp, "x"), _numel(nlp, "g"), _numel(nlp, "p"))
        self._solver = ca.nlpsol(name, "ipopt", nlp,
                                 ipopt_options(dict(ipopt or {}), iteration_callback=self._stop, **casadi))

    def stats(self) -> dict:
        return self._solver.stats()

    def __call__(self, **args: Any) -> dict:
        previous = signal.getsignal(signal.SIGINT)
        if threading.current_thread() is not threading.main_thread() or not callable(previous):
            return self._solver(**args)  # no Python handler runs here: nothing of ours to catch
        stop = self._stop
        stop.requested = False

        def on_sigint(signum, frame):
            try:
                previous(signum, frame)  # the caller's handler decides whether this is an interrupt
            except KeyboardInterrupt:
                stop.requested = True  # the next iteration's callback stops the solve (module doc)

        stderr, held = sys.stderr, io.StringIO()
        signal.signal(signal.SIGINT, on_sigint)
        sys.stderr = held  # CasADi writes its warnings through Python's stderr
        try:
            out = self._solver(**args)
        finally:
            signal.signal(signal.SIGINT, previous)
            sys.stderr = stderr
        if stop.requested:
            stop.requested = False
            raise KeyboardInterrupt
        if held.getvalue():  # a warning of a solve that was not interrupted is the user's to see
            stderr.write(held.getvalue())
        return out


def ipopt_solver(name: str, nlp: Mapping[str, Any], ipopt: Mapping[str, Any] | None = None,
                 **casadi: Any) -> IpoptSolver:
    """The IPOPT solver of ``nlp`` (``{"x", "p", "f", "g"}`` as ``casadi.nlpsol``) with IPOPT's
    options ``ipopt`` (without the ``ipopt.`` prefix) and CasADi's ``casadi``, besides the shared
    ones (`ipopt_options`)."""
    return IpoptSolver(name, nlp, ipopt, **casadi)



#: Builds left running by an interrupt (`interruptible`).
_DROPPED: list[threading.Thread] = []


def interruptible(build: Callable[[], T]) -> T:
    """``build()``, in a thread the main thread waits for so that Ctrl-C stops it at once (module
    doc); in any other thread, ``build()`` as it is."""
    while _DROPPED:  # an interrupted build still running: CasADi builds one at a time
        _DROPPED[0].join()
        _DROPPED.pop(0)
    if threading.current_thread() is not threading.main_thread():
        return build()
    box: dict[str, Any] = {}

    def run() -> None:
        try:
            box["value"] = build()
        except BaseException as exc:  # noqa: BLE001 - handed to the waiting thread, raised there
            box["error"] = exc

    worker = threading.Thread(target=run, name="tapeid-build", daemon=True)
    worker.start()
    try:
        while worker.is_alive():
            worker.join(0.05)
    except BaseException:
        _DROPPED.append(worker)
        raise
    if "error" in box:
        raise box["error"]
    return box["value"]
