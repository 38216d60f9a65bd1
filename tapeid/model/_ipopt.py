"""IPOPT through CasADi, set up in one place: the options every solve shares, and a Ctrl-C that stops.

Every IPOPT problem of tapeid (the fitting engine of `tapeid.ident`, the tuning NLP of
`tapeid.tune`) is built by `ipopt_solver`, which adds the options they all share (quiet unless
``TAPEID_IPOPT_DEBUG`` is set, no banner, no timing table) to the problem's own.

Ctrl-C. CasADi's IPOPT interface polls for a pending signal at each iteration
(``PyErr_CheckSignals``, which runs Python's SIGINT handler). When the handler raises
`KeyboardInterrupt`, CasADi catches it, prints a ``KeyboardInterruptException`` warning on stderr
and returns from the solve with status ``NonIpopt_Exception_Thrown``: to the caller a failed solve
like any other, so a structure selection went on with its next start and a command ran to its end
(only a second Ctrl-C, outside a solve, stopped it). `IpoptSolver` wraps the handler for the
length of a solve: when it raises `KeyboardInterrupt` the solve is marked interrupted, CasADi's
warning is held back, and the interrupt is raised again as soon as CasADi returns (one iteration
after the signal: milliseconds). The command line turns it into exit status 130 with one line.
CasADi also looks for a signal inside the evaluations of the problem's functions, where a raised
`KeyboardInterrupt` is taken as a failed evaluation: IPOPT shortens its step and goes on, and the
one Ctrl-C is spent (a test saw a solve run on for minutes). So once the handler has raised, a
SIGALRM every `REARM_S` raises it again until CasADi returns: one of them lands in the
per-iteration check, which stops the solve.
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

#: The interval [s] at which an interrupt is raised again until CasADi's solve returns (module doc).
REARM_S = 0.02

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


class IpoptSolver:
    """A CasADi IPOPT solver (``casadi.nlpsol``) whose call raises `KeyboardInterrupt` on Ctrl-C
    (module doc); ``stats()`` as CasADi's."""

    def __init__(self, name: str, nlp: Mapping[str, Any], ipopt: Mapping[str, Any] | None = None,
                 **casadi: Any):
        self.name = name
        self._solver = ca.nlpsol(name, "ipopt", dict(nlp), ipopt_options(dict(ipopt or {}), **casadi))

    def stats(self) -> dict:
        return self._solver.stats()

    def __call__(self, **args: Any) -> dict:
        previous = signal.getsignal(signal.SIGINT)
        if threading.current_thread() is not threading.main_thread() or not callable(previous):
            return self._solver(**args)  # no Python handler runs here: nothing of ours to catch
        state = {"interrupted": False, "solving": True}
        # Re-raise by SIGALRM until CasADi stops (module doc), unless the caller uses the alarm.
        rearm = hasattr(signal, "setitimer") and signal.getsignal(signal.SIGALRM) in (signal.SIG_DFL, None)
        alarm = signal.getsignal(signal.SIGALRM) if rearm else None

        def on_sigint(signum, frame):
            if not state["solving"]:  # the solve has returned: the interrupt is raised below
                state["interrupted"] = True
                return
            try:
                previous(signum, frame)
            except KeyboardInterrupt:
                state["interrupted"] = True
                if rearm:
                    signal.setitimer(signal.ITIMER_REAL, REARM_S)
                raise

        def on_alarm(signum, frame):
            if state["solving"]:
                signal.setitimer(signal.ITIMER_REAL, REARM_S)
                raise KeyboardInterrupt

        stderr, held = sys.stderr, io.StringIO()
        signal.signal(signal.SIGINT, on_sigint)
        if rearm:
            signal.signal(signal.SIGALRM, on_alarm)
        sys.stderr = held  # CasADi writes its warnings through Python's stderr
        try:
            out = self._solver(**args)
        except KeyboardInterrupt:  # raised by a handler after CasADi returned
            state["interrupted"] = True
        finally:
            state["solving"] = False  # first: no handler raises from here on
            if rearm:
                signal.setitimer(signal.ITIMER_REAL, 0)
                signal.signal(signal.SIGALRM, alarm)
            sys.stderr = stderr
            signal.signal(signal.SIGINT, previous)
        if state["interrupted"]:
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
