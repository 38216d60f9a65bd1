"""Progress of a batch: a bar per running dataset and its stage on a terminal, log lines otherwise.

``verbosity``: 0 (``--quiet``: failures and the final line only), 1 (default: one line per
dataset), 2 (``--verbose``: also every stage and every warning count). On a TTY the running
datasets are redrawn in place below the finished lines; elsewhere (CI) only plain lines are written.
"""

from __future__ import annotations

import sys
import time
from typing import TextIO

BAR = 20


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

    # ---------------------------------------------------------------- events
    def stage(self, name: str, stage: str, k: int, n: int) -> None:
        self.active[name] = (stage, k, n)
        if self.tty and self.verbosity > 0:
            self._redraw()
        elif self.verbosity >= 2:
            self._line(f"{name}: {stage} ({k + 1}/{n})")

    def done(self, name: str, status: str, error: str | None = None, skipped: bool = False,
             seconds: float = 0.0, warnings: int = 0) -> None:
        self.active.pop(name, None)
        self.finished += 1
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
        self._line(f"tapeid report: {self.total} dataset(s), {self.total - failures} ok, {failures} failed, "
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
            lines.append(f"{name[:24]:<24} {_bar(k, n)} {stage}")
        self.stream.write("\n".join(lines) + "\n")
        self._drawn = len(lines)
        self.stream.flush()


class NullProgress(Progress):
    """Progress that shows nothing (library use)."""

    def __init__(self, total: int = 0):
        super().__init__(total, stream=sys.stderr, verbosity=0, tty=False)

    def _line(self, text: str) -> None:
        pass


def _bar(k: int, n: int) -> str:
    filled = int(round(BAR * k / max(n, 1)))
    return "[" + "#" * filled + "-" * (BAR - filled) + "]"
