"""Progress of a batch: a line per stage with the elapsed time and an estimate of the rest.

``verbosity``: 0 (``--quiet``: failures and the final line only), 1 (default: a line per stage
of each dataset, ``[i/n] dataset: stage (k/m), 12 s elapsed, about 40 s left``, and one per
finished dataset), 2 (``--verbose``: the same; kept for the flag). On a TTY the running datasets
are redrawn in place (a bar, the stage, elapsed and ETA) below the finished lines; elsewhere (CI)
only plain lines are written.

The estimate weighs the stages by their usual share of a dataset's time (`STAGE_WEIGHTS`) and,
once a dataset has finished, by the mean time of the finished ones.
"""

from __future__ import annotations

__all__ = ["Progress"]

import sys
import time
from typing import TextIO

BAR = 20
#: Usual share of a dataset's time per stage (identify and diagnose fit models; validate reads files).
STAGE_WEIGHTS = {"validate": 0.02, "identify": 0.3, "diagnose": 0.68, "tune": 0.3}


class Progress:
    """Receives batch events and shows them; `NullProgress` shows nothing."""

    def __init__(self, total: int, stream: TextIO | None = None, verbosity: int = 1, tty: bool | None = None):
        self.stream = stream if stream is not None else sys.stderr
        self.total, self.verbosity = total, verbosity
        self.tty = bool(tty if tty is not None else getattr(self.stream, "isatty", lambda: False)())
        self.finished = 0
        self.active: dict[str, tuple[str, int, int]] = {}
        self._drawn = 0
        self._t0 = time.perf_counter()
        self._started: dict[str, float] = {}
        self._stages: dict[str, list[str]] = {}
        self._durations: list[float] = []

    # ---------------------------------------------------------------- events
    def stage(self, name: str, stage: str, k: int, n: int) -> None:
        self.active[name] = (stage, k, n)
        self._started.setdefault(name, time.perf_counter())
        self._stages.setdefault(name, [])
        if stage not in self._stages[name]:
            self._stages[name].append(stage)
        if self.tty and self.verbosity > 0:
            self._redraw()
        elif self.verbosity >= 1:
            i = self.finished + len(self.active)
            self._line(f"[{min(i, self.total)}/{self.total}] {name}: {stage} ({k + 1}/{n}), "
                       f"{self.elapsed():.0f} s elapsed, {self.eta_text()}")

    def elapsed(self) -> float:
        return time.perf_counter() - self._t0

    def _fraction(self, name: str) -> float:
        """Fraction of dataset ``name`` done, from the stages it has started."""
        stage, k, n = self.active[name]
        seen = self._stages.get(name, [])
        names = list(seen) + [f"#{j}" for j in range(len(seen), n)]
        w = [STAGE_WEIGHTS.get(s, 1.0 / max(n, 1)) for s in names[:n]]
        return sum(w[:k]) / sum(w) if sum(w) > 0 else k / max(n, 1)

    def eta(self) -> float | None:
        """Seconds left for the whole batch (None before anything can be estimated)."""
        done = self.finished + sum(self._fraction(nm) for nm in self.active)
        if self._durations:
            per = sum(self._durations) / len(self._durations)
            left = 0.0
            for nm in self.active:
                left += max(per * (1.0 - self._fraction(nm)), 0.0)
            queued = self.total - self.finished - len(self.active)
            return left + queued * per
        if done < 0.1 or self.elapsed() < 1.0:  # too early: the first seconds say little
            return None
        return max(self.elapsed() / done * self.total - self.elapsed(), 0.0)

    def eta_text(self) -> str:
        e = self.eta()
        return "estimating the rest" if e is None else f"about {_seconds(e)} left"

    def done(self, name: str, status: str, error: str | None = None, skipped: bool = False,
             seconds: float = 0.0, warnings: int = 0) -> None:
        self.active.pop(name, None)
        self.finished += 1
        if not skipped and status == "ok" and seconds > 0:
            self._durations.append(seconds)
        head = f"[{self.finished}/{self.total}] {name}: "
        if status != "ok":
            text = head + f"FAILED: {error}"
        elif skipped:
            text = head + "up to date, skipped"
        else:
            text = head + f"ok ({seconds:.1f} s" + (f", {warnings} warning(s))" if warnings else ")")
        if status != "ok" or self.verbosity >= 1:
            self._line(text)
        elif self.tty:
            self._redraw()

    def close(self, failures: int, skipped: int) -> None:
        self.active.clear()
        dt = time.perf_counter() - self._t0
        self._line(f"tapeid report: {_n(self.total, 'dataset')}, {self.total - failures} ok, {failures} failed, "
                   f"{skipped} up to date, {dt:.1f} s")

    # ---------------------------------------------------------------- drawing
    def _erase(self) -> None:
        if self._drawn:
            self.stream.write(f"\x1b[{self._drawn}F\x1b[J")
            self._drawn = 0

    def _line(self, text: str) -> None:
        if self.tty:
            self._erase()
        self.stream.write(text + "\n")
        if self.tty:
            self._redraw(erase=False)
        self.stream.flush()

    def _redraw(self, erase: bool = True) -> None:
        if erase:
            self._erase()
        lines = [f"{'batch':<24} {_bar(self.finished, self.total)} {self.finished}/{self.total}"]
        for name, (stage, k, n) in sorted(self.active.items()):
            lines.append(f"{name[:24]:<24} {_bar(k, n)} {stage} ({k + 1}/{n})")
        lines[0] += f"  {self.elapsed():.0f} s elapsed, {self.eta_text()}"
        self.stream.write("\n".join(lines) + "\n")
        self._drawn = len(lines)
        self.stream.flush()


class NullProgress(Progress):
    """Progress that shows nothing (library use)."""

    def __init__(self, total: int = 0):
        super().__init__(total, stream=sys.stderr, verbosity=0, tty=False)

    def _line(self, text: str) -> None:
        pass


def _n(n: int, word: str) -> str:
    return f"{n} {word}" + ("" if n == 1 else "s")


def _seconds(s: float) -> str:
    return f"{s:.0f} s" if s < 90 else f"{s / 60:.1f} min"


def _bar(k: int, n: int) -> str:
    filled = int(round(BAR * k / max(n, 1)))
    return "[" + "#" * filled + "-" * (BAR - filled) + "]"
