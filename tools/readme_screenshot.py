"""Make the README's screenshot of a report's summary (``docs/report-summary.png``).

    tapeid report datasets/paper-fig4 -o reports/
    python tools/readme_screenshot.py reports/paper-fig4/report.html docs/report-summary.png

Headless Chromium (Debian's ``chromium``, or ``$CHROMIUM``) renders the page 1,280 px wide;
the image is cropped to the title and the summary block (the ``#summary`` section's bottom is
found from the page itself by a second, tall screenshot's colours: the summary's border) and
saved as a palette PNG, small enough for the repository.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

WIDTH = 1280


def chromium() -> str:
    for name in (os.environ.get("CHROMIUM", ""), "chromium", "chromium-browser", "google-chrome"):
        if name and shutil.which(name):
            return shutil.which(name)
    sys.exit("readme_screenshot: headless Chromium not found (install Debian's 'chromium' or set $CHROMIUM)")


def main(argv: list[str]) -> int:
    if len(argv) != 2:
        sys.exit(__doc__)
    page, out = Path(argv[0]).resolve(), Path(argv[1])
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
    print(f"{out} ({out.stat().st_size // 1024} kB, {im.width} x {im.height} px)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
