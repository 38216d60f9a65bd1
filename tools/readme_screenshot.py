"""Make the README's screenshot of a report's summary (``docs/report-summary.png``).

    tapeid report datasets/paper-fig4 -o reports/
    python tools/readme_screenshot.py reports/paper-fig4/report.html docs/report-summary.png

Headless Chromium (Debian's ``chromium``, or ``$CHROMIUM``) renders the page 1,280 px wide;
the image is cropped to the title and the summary block (the ``#summary`` section's bottom is
found from the page itself by a second, tall screenshot's colours: the summary's border) and
saved as a palette PNG, small enough for the repository.

Beside it, ``docs/report-summary.json`` (`SIDECAR`) keeps what the image shows as text (the title and
the summary block, from the page's HTML) and the image's SHA-256: tests/test_readme.py compares that
text with today's report of the README's Quickstart line, numbers at their printed digit, and the
hash with the shipped image, so a report that no longer looks like the screenshot fails the suite
(regenerate both with the two lines above). In CI (``CI=true``) the test also renders today's report
with this script into ``$TAPEID_ARTEFACTS`` (the CI run's artefacts).
"""

from __future__ import annotations

import hashlib
import json
import os
import re
import shutil
import subprocess
import sys
import tempfile
from html.parser import HTMLParser
from pathlib import Path

WIDTH = 1280


class _Shown(HTMLParser):
    """The text of the page's ``<h1>`` and of its ``<section id="summary">``: what the screenshot shows."""

    def __init__(self):
        super().__init__()
        self.depth, self.in_h1, self.parts = 0, False, []

    def handle_starttag(self, tag, attrs):
        if self.depth:
            self.depth += tag == "section"
        elif tag == "section" and dict(attrs).get("id") == "summary":
            self.depth = 1
        self.in_h1 = self.in_h1 or (tag == "h1" and not self.parts)
        if self.depth and tag in ("h2", "h3", "li"):
            self.parts.append("\n")

    def handle_endtag(self, tag):
        if self.depth and tag == "section":
            self.depth -= 1
        if tag == "h1":
            self.in_h1 = False
            self.parts.append("\n")

    def handle_data(self, data):
        if self.depth or self.in_h1:
            self.parts.append(data)


def shown_text(html: str) -> str:
    """What the README's screenshot shows of a report page, one line per heading and list item."""
    parser = _Shown()
    parser.feed(html)
    lines = (re.sub(r"\s+", " ", ln).strip() for ln in "".join(parser.parts).split("\n"))
    return "\n".join(ln for ln in lines if ln)


SIDECAR = Path(__file__).resolve().parent.parent / "docs" / "report-summary.json"


def sidecar(page: Path, image: Path) -> dict:
    """The text the image of ``page`` shows and the image's SHA-256 (`SIDECAR`'s content)."""
    return {"report": "reports/paper-fig4/report.html", "shown": shown_text(page.read_text(encoding="utf-8")),
            "png_sha256": hashlib.sha256(image.read_bytes()).hexdigest()}


def chromium() -> str:
    for name in (os.environ.get("CHROMIUM", ""), "chromium", "chromium-browser", "google-chrome"):
        if name and shutil.which(name):
            return shutil.which(name)
    sys.exit("readme_screenshot: headless Chromium not found (install Debian's 'chromium' or set $CHROMIUM)")


def main(argv: list[str]) -> int:
    """``PAGE OUT.png [SIDECAR.json]``: the screenshot, and its text beside it (default: next to OUT,
    ``.json`` for ``.png``)."""
    if len(argv) not in (2, 3):
        sys.exit(__doc__)
    page, out = Path(argv[0]).resolve(), Path(argv[1])
    side = Path(argv[2]) if len(argv) == 3 else out.with_suffix(".json")
    if not page.is_file():
        sys.exit(f"readme_screenshot: {page}: no such report (run 'tapeid report datasets/paper-fig4 -o reports/')")
    from PIL import Image

    with tempfile.TemporaryDirectory() as tmp:
        shot = Path(tmp) / "page.png"
        subprocess.run([chromium(), "--headless", "--no-sandbox", "--disable-gpu", "--hide-scrollbars",
                        f"--user-data-dir={tmp}/profile", f"--screenshot={shot}", f"--window-size={WIDTH},1100",
                        page.as_uri()], check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        im = Image.open(shot).convert("RGB")
    # the summary block has a 2 px blue border (#3b6ea8): crop below its last row, beside its sides
    px = im.load()
    rows = [y for y in range(im.height) if any(px[x, y] == (59, 110, 168) for x in range(0, im.width, 4))]
    cols = [x for x in range(im.width) if px[x, rows[len(rows) // 2]] == (59, 110, 168)] if rows else []
    if rows and cols:
        im = im.crop((max(cols[0] - 24, 0), 0, min(cols[-1] + 24, im.width), min(rows[-1] + 16, im.height)))
    out.parent.mkdir(parents=True, exist_ok=True)
    im.quantize(colors=64).save(out, optimize=True)
    side.write_text(json.dumps(sidecar(page, out), indent=1, ensure_ascii=False) + "\n", encoding="utf-8")
    print(f"{out} ({out.stat().st_size // 1024} kB, {im.width} x {im.height} px), {side}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
