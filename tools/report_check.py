#!/usr/bin/env python3
"""Render a balbot report in headless Chromium and save a screenshot, as a reader sees it.

Usage: ``python tools/report_check.py [DIR]`` (default ``reports/lab-robot``).  Writes
``DIR/report.png`` and exits non-zero when Chromium is missing, fails, or leaves no
(or an empty) screenshot.  Standard library only; no network, a throw-away profile.
"""

from __future__ import annotations

import argparse
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
CANDIDATES = ("/usr/bin/chromium", "chromium", "chromium-browser", "google-chrome")


def find_chromium() -> str | None:
    for name in CANDIDATES:
        path = name if Path(name).is_file() else shutil.which(name)
        if path:
            return path
    return None


def screenshot(chromium: str, page: Path, png: Path, *, width: int = 1280,
               height: int = 10000, timeout: float = 120.0) -> subprocess.CompletedProcess:
    with tempfile.TemporaryDirectory(prefix="balbot-chromium-") as profile:
        cmd = [chromium, "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic",
               "--no-first-run", "--disable-background-networking",
               "--disable-component-update", "--disable-sync", "--hide-scrollbars",
               f"--user-data-dir={profile}", f"--window-size={width},{height}",
               f"--screenshot={png}", page.resolve().as_uri()]
        return subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, check=False)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("dir", nargs="?", default="reports/lab-robot", type=Path,
                    help="report folder holding report.html (default: reports/lab-robot)")
    ap.add_argument("--height", type=int, default=10000,
                    help="window height [px] (default 10000: the whole lab report)")
    args = ap.parse_args(argv)
    page = args.dir / "report.html"
    if not page.is_file():
        print(f"report_check: {page}: no such file (run `balbot report -o {args.dir}`)",
              file=sys.stderr)
        return 2
    chromium = find_chromium()
    if chromium is None:
        print("report_check: chromium not found; install it with"
              " `apt-get install chromium` (Debian/Ubuntu)", file=sys.stderr)
        return 3
    png = args.dir / "report.png"
    png.unlink(missing_ok=True)
    try:
        proc = screenshot(chromium, page, png, height=args.height)
    except subprocess.TimeoutExpired:
        print("report_check: chromium timed out", file=sys.stderr)
        return 1
    data = png.read_bytes() if png.is_file() else b""
    if not data or not data.startswith(PNG_MAGIC):
        print(f"report_check: no screenshot written (chromium exit {proc.returncode}):\n"
              f"{proc.stderr.strip()[-2000:]}", file=sys.stderr)
        return 1
    print(f"wrote {png} ({len(data)} bytes)", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
