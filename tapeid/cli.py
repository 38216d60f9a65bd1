"""The ``tapeid`` command line: arguments in, library calls, text or JSON out.

No computation lives here: each subcommand parses its options, calls one library function and
formats what it returns. Every error reaches the user as one line on stderr with exit status 2:
the errors tapeid raises on purpose (bad input, an output it must not write, failed solvers) name
what was wrong; anything else is a bug, printed as one line that says to rerun with ``--debug``
for the traceback. The command modules import the numerical libraries only when they run, so that
``--help`` answers at once.
"""

from __future__ import annotations

import _thread
import argparse
import os
import re
import signal
import sys
import threading
import time
from collections.abc import Sequence

from tapeid import __version__
from tapeid.commands import (
    register_dataset,
    register_diagnose,
    register_excite,
    register_export,
    register_identify,
    register_lab,
    register_model,
    register_report,
    register_tune,
)
from tapeid.errors import TapeidError

# One BLAS thread unless the environment sets it (before numpy is imported, which the commands do
# when they run): tapeid's linear algebra is many small problems (least squares of a run's 1,024
# samples on ten columns, 8 x 8 and 10 x 10 stacks), for which OpenBLAS's threads cost more than
# they share; on a busy 2-core machine they spin: the diagnosis's 80 least-squares projections of
# paper-fig4's replays took 0.64 s CPU (1.9 s wall) with its threads, 0.02 s with one, the same
# numbers to the bit (diagnose --json byte for byte).
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

#: Exit status of every refused command (bad input, bad output, failed solver, a bug).
EXIT_ERROR = 2
#: Exit status of a command stopped by Ctrl-C (128 + SIGINT, as the shell reports it).
EXIT_INTERRUPTED = 130
#: After a Ctrl-C the command unwinds (an output being written is removed, the folder's lock
#: released) and exits at once. Python runs its SIGINT handler between two steps of Python code;
#: inside one long call of a numerical library that looks for no signal (CasADi's Jacobian of the
#: engine's whole residual takes seconds) the handler waits for the call's end. When it has not
#: run this long [s] after the signal, the process ends without it: no output is open then.
INTERRUPT_GRACE_S = 0.5
#: A `KeyboardInterrupt` that Python's handler raised can still be lost: raised where a library
#: takes it as a failed step and goes on. CasADi's operators try each overload in turn, converting
#: a numpy argument by calling Python (``DM_from_array``); an exception raised inside that try is
#: read as "not this overload" and dropped (a tune ran on for a minute after its Ctrl-C, 2 in ~50
#: trials on a loaded machine, the handler's frame in ``DM_from_array`` under ``casadi.minus``).
#: IPOPT's evaluations drop it the same way (`tapeid.model.IpoptSolver`). When the command has not
#: ended this long [s] after the handler ran (a batch's unwinding, which stops its workers, takes
#: well under it), the interrupt is raised again (as a second Ctrl-C would), every
#: `INTERRUPT_GRACE_S`, and after `INTERRUPT_GIVE_UP_S` the process ends without unwinding.
INTERRUPT_AGAIN_S = 2.0
INTERRUPT_GIVE_UP_S = 6.0


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of every subcommand."""
    parser = argparse.ArgumentParser(prog="tapeid", description=__doc__.splitlines()[0])
    parser.add_argument("--version", action="version", version=f"tapeid {__version__}")
    parser.add_argument("--debug", action="store_true",
                        help="show the Python traceback of an unexpected error (a bug: please report it)")
    sub = parser.add_subparsers(dest="command", required=True)

    register_model(sub)
    register_lab(sub)
    register_dataset(sub)
    register_identify(sub)
    register_tune(sub)
    register_diagnose(sub)
    register_report(sub)
    register_excite(sub)
    register_export(sub)
    return parser


def plain_numbers(text: str) -> str:
    """``np.float64(0.598)`` -> ``0.598`` (numpy's repr of a scalar) in a message."""
    return re.sub(r"np\.(?:float|int|uint|bool_?)\d*\(([^()]*)\)", r"\1", text)


class _Interrupts:
    """Ctrl-C in a process the command owns (the console script): the handler's run is recorded,
    a watcher thread ends the process when the handler does not run in `INTERRUPT_GRACE_S` (or
    raises the interrupt again when the command has not ended `INTERRUPT_AGAIN_S` after it), and
    the process ends without the interpreter's teardown (freeing the compiled CasADi problems
    takes half a second) once the command has unwound."""

    def __init__(self, name: str):
        self.name = name
        self.seen = threading.Event()  # a SIGINT arrived (the signal's C handler, at once)
        self.handled = threading.Event()  # Python's handler ran: the command is unwinding
        self.ending = threading.Lock()
        read, write = os.pipe()
        os.set_blocking(write, False)
        signal.signal(signal.SIGINT, self.on_sigint)
        signal.set_wakeup_fd(write)  # the C-level handler writes the signal's number here
        os.register_at_fork(after_in_child=self.forked)  # a forked worker's signals are its own
        threading.Thread(target=self.watch, args=(read,), name="tapeid-interrupts", daemon=True).start()

    @staticmethod
    def forked() -> None:
        try:
            signal.set_wakeup_fd(-1)
        except ValueError:  # forked from another thread: it has no wakeup fd to drop
            pass

    def on_sigint(self, signum, frame):
        self.handled.set()
        raise KeyboardInterrupt

    def watch(self, read: int) -> None:
        while signal.SIGINT not in os.read(read, 64):
            pass
        self.seen.set()
        if not self.handled.wait(INTERRUPT_GRACE_S):
            self.end(EXIT_INTERRUPTED, say=True)
        # handled: the command unwinds and `main` ends the process; if it is still here, the
        # interrupt was lost (`INTERRUPT_AGAIN_S`)
        waited = INTERRUPT_AGAIN_S
        time.sleep(INTERRUPT_AGAIN_S)
        while waited < INTERRUPT_GIVE_UP_S:
            _thread.interrupt_main(signal.SIGINT)  # Python's handler runs again in the main thread
            time.sleep(INTERRUPT_GRACE_S)
            waited += INTERRUPT_GRACE_S
        self.end(EXIT_INTERRUPTED, say=True)

    def end(self, code: int, say: bool) -> None:
        """Exit with ``code`` now (one line first when ``say``); the first caller wins."""
        with self.ending:
            if say:
                _interrupted(self.name)
            for stream in (sys.stdout, sys.stderr):
                try:
                    stream.flush()
                except (OSError, ValueError):  # a reader that went away, a closed stream
                    pass
            os._exit(code)


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``tapeid`` console script.

    Called without ``argv`` (the console script, ``python -m tapeid.cli``) the command owns the
    process: Ctrl-C ends it within a second with status 130 (`_Interrupts`). Called with ``argv``
    (tests, a caller's own process) it returns 130 after a `KeyboardInterrupt`.
    """
    own = argv is None
    argv = list(sys.argv[1:] if argv is None else argv)
    debug = "--debug" in argv  # anywhere on the line, not only before the subcommand
    args = build_parser().parse_args([a for a in argv if a != "--debug"])
    args.debug = debug
    name = args.command
    # a command started with SIGINT ignored (a background job: `cmd &` in a script, nohup) keeps it ignored
    terminal = signal.getsignal(signal.SIGINT) is not signal.SIG_IGN
    interrupts = _Interrupts(name) if own and terminal and threading.current_thread() is threading.main_thread() else None
    code = _run(args, name)
    if interrupts is not None and (interrupts.seen.is_set() or interrupts.handled.is_set()):
        if code != EXIT_INTERRUPTED:
            # a Ctrl-C the command did not stop on: the interrupt was lost inside a library call
            # (`INTERRUPT_AGAIN_S`) and the command ended before it was raised again; what it
            # computed after the loss (a solve the lost interrupt failed) is no result to exit 0 on
            code = _interrupted(name)
        interrupts.end(code, say=False)  # unwound: nothing of the interpreter's teardown is needed
    return code


def _caused_by_interrupt(exc: BaseException) -> bool:
    """Whether ``exc`` comes of a Ctrl-C: a `KeyboardInterrupt` raised inside a C call that returned a
    result all the same surfaces as a ``SystemError`` (or a failed solve) caused by it."""
    seen = set()
    while exc is not None and id(exc) not in seen:
        if isinstance(exc, KeyboardInterrupt):
            return True
        seen.add(id(exc))
        exc = exc.__cause__ or exc.__context__
    return False


def _run(args: argparse.Namespace, name: str) -> int:
    try:
        return args.func(args)
    except Exception as exc:  # noqa: BLE001 - every error becomes one line (`_error`)
        if not _caused_by_interrupt(exc):
            return _error(args, name, exc)
        return _interrupted(name)
    except KeyboardInterrupt:
        return _interrupted(name)


def _interrupted(name: str) -> int:
    """The one line of a command that a Ctrl-C ended, and its exit status."""
    print(f"tapeid {name}: interrupted", file=sys.stderr)
    return EXIT_INTERRUPTED


def _error(args: argparse.Namespace, name: str, exc: Exception) -> int:
    """One line for an error, and its exit status; the traceback with ``--debug``."""
    if isinstance(exc, BrokenPipeError):  # the reader (e.g. `| head`) went away: not an error of ours
        sys.stderr.close()
        return 0
    if args.debug:
        raise exc
    if isinstance(exc, TapeidError):
        print(f"tapeid {name}: error: {plain_numbers(str(exc))}", file=sys.stderr)
        return EXIT_ERROR
    # the one place where a bug becomes one line
    text = plain_numbers(str(exc).splitlines()[0] if str(exc).strip() else "")
    what = f"{type(exc).__name__}: {text}" if text else type(exc).__name__
    if isinstance(exc, OSError) and exc.filename:  # the system refused a file (disk full, permission)
        print(f"tapeid {name}: error: {exc.filename}: {exc.strerror or what} (run with --debug for the "
              f"traceback)", file=sys.stderr)
    else:
        print(f"tapeid {name}: error: {what} (unexpected; run with --debug for the traceback)", file=sys.stderr)
    return EXIT_ERROR


if __name__ == "__main__":
    sys.exit(main())
