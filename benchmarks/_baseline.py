"""The retired fitters as a baseline: tapeid's own tree at the last commit that had them.

`FrequencyDomainFit` and `TimeDomainFit` were retired for the one fitting engine (issue 22 item
4). A benchmark that compares with them runs them from that commit's ``tapeid/``, extracted with
``git archive`` into a temporary folder, in a child process whose working folder it is.
"""

from __future__ import annotations

import contextlib
import io
import subprocess
import tarfile
import tempfile
from collections.abc import Iterator
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
#: The last commit with `FrequencyDomainFit` and `TimeDomainFit`.
BASELINE_COMMIT = "0725c05da72f2608ab4062ee545cbb7630fb8216"


@contextlib.contextmanager
def baseline_tree(commit: str = BASELINE_COMMIT) -> Iterator[Path]:
    """A temporary folder holding ``tapeid/`` as of ``commit`` (a child run there imports it)."""
    with tempfile.TemporaryDirectory(prefix="tapeid-baseline-") as tmp:
        tar = subprocess.run(["git", "-C", str(ROOT), "archive", "--format=tar", commit, "tapeid"],
                             capture_output=True, check=True).stdout
        with tarfile.open(fileobj=io.BytesIO(tar)) as archive:
            archive.extractall(tmp, filter="data")
        yield Path(tmp)
