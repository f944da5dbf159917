"""Look at a report as a reader does: a headless Chromium screenshot of its first screen.

    python benchmarks/report_screenshot.py RESULTS/report.html [shot.png] [--size 1280x900]

Writes the PNG (default: ``report_first_screen.png`` beside the report) of what a browser
window of that size shows when the page opens, and prints its path. A report is readable when
that first screen holds the finding: the headline figures with their intervals, the lost
samples and the certified steps (`experiments.make_report` puts them first and the
configuration last, collapsed). Needs Chromium (``apt-get install chromium`` on Debian /
Ubuntu); exits 3 when none is installed.
"""

from __future__ import annotations

import argparse
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

BROWSERS = ("chromium", "chromium-browser", "google-chrome", "google-chrome-stable")


def find_browser() -> str | None:
    return next((p for p in map(shutil.which, BROWSERS) if p), None)


def screenshot(page: Path, out: Path, size: tuple[int, int] = (1280, 900)) -> Path:
    """Render ``page`` in headless Chromium at ``size`` (width, height px) into ``out``."""
    browser = find_browser()
    if browser is None:
        raise FileNotFoundError(f"no Chromium found (looked for {', '.join(BROWSERS)})")
    out = Path(out).resolve()
    with tempfile.TemporaryDirectory() as profile:
        cmd = [
            browser,
            "--headless",
            "--no-sandbox",
            "--disable-gpu",
            "--hide-scrollbars",
            "--no-first-run",
            f"--user-data-dir={profile}",
            f"--window-size={size[0]},{size[1]}",
            f"--screenshot={out}",
            Path(page).resolve().as_uri(),
        ]
        done = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    if done.returncode != 0 or not out.is_file():
        raise RuntimeError(f"{browser} failed ({done.returncode}): {done.stderr[-2000:]}")
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("page", type=Path, help="report.html")
    parser.add_argument("out", type=Path, nargs="?", help="PNG to write")
    parser.add_argument("--size", default="1280x900", help="window WIDTHxHEIGHT in px")
    args = parser.parse_args(argv)
    width, height = (int(x) for x in args.size.lower().split("x"))
    out = args.out or args.page.with_name("report_first_screen.png")
    try:
        print(screenshot(args.page, out, (width, height)))
    except FileNotFoundError as exc:
        print(exc, file=sys.stderr)
        return 3
    return 0


if __name__ == "__main__":
    sys.exit(main())
