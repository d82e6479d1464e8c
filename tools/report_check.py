#!/usr/bin/env python3
"""Render a balbot report in headless Chromium, check every section, save the whole page.

Usage: ``python tools/report_check.py [DIR]`` (default ``reports/lab-robot``).

Chromium is driven over the DevTools protocol on a pipe (``--remote-debugging-pipe``: no
port, no network, a throw-away profile; standard library only).  Once the page and its
images have loaded, the page's DOM is asked, and the check fails unless

- every ``<h2>`` of ``report.html`` is on the page with a non-zero size,
- every ``<figure>`` holds an image that loaded (``naturalWidth > 0``) and is drawn with a
  non-zero width and height, and every ``<img>``/inline ``<svg>`` has a non-zero size,
- nothing sticks out of the page's text column (a table, a figure, a ``<pre>`` whose text
  runs past its box) unless it sits in a box that scrolls or clips it.

Then the whole page is saved, top to bottom, as ``DIR/report-01.png``, ``report-02.png``, ...
(tiles of ``--tile`` px; together exactly the page's height).  Exit status: 0 all well,
1 a check failed or Chromium failed, 2 no ``report.html``, 3 no Chromium.
"""

from __future__ import annotations

import argparse
import base64
import fcntl
import json
import os
import select
import shutil
import struct
import subprocess
import sys
import tempfile
import time
from html.parser import HTMLParser
from pathlib import Path
from typing import Any

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
CANDIDATES = ("/usr/bin/chromium", "chromium", "chromium-browser", "google-chrome")
WIDTH = 1280
TILE = 4000

#: Measured in the page once it has loaded: sections, figures, images, inline SVGs,
#: the page's size and what sticks out of the text column.
_MEASURE_JS = r"""
(() => {
  const box = (e) => { const r = e.getBoundingClientRect();
    return {w: r.width, h: r.height, top: r.top + window.scrollY, right: r.right}; };
  const name = (e) => e.tagName.toLowerCase() + (e.id ? "#" + e.id : "")
    + (e.className && typeof e.className === "string" ? "." + e.className.split(" ")[0] : "");
  const body = document.body;
  const bs = getComputedStyle(body);
  const column = body.getBoundingClientRect().right - parseFloat(bs.paddingRight);
  const clips = (e) => { for (let p = e.parentElement; p && p !== body; p = p.parentElement) {
      const o = getComputedStyle(p).overflowX;
      if (o !== "visible") return true; }
    return false; };
  const overflow = [];
  for (const e of body.querySelectorAll("*")) {
    if (clips(e)) continue;
    const r = e.getBoundingClientRect();
    const ox = getComputedStyle(e).overflowX;
    if (r.width > 0 && r.right > column + 1)
      overflow.push({el: name(e), by: r.right - column, text: e.textContent.slice(0, 60)});
    else if (ox === "visible" && e.clientWidth > 0 && e.scrollWidth > e.clientWidth + 1)
      overflow.push({el: name(e), by: e.scrollWidth - e.clientWidth,
                     text: e.textContent.slice(0, 60)});
  }
  return JSON.stringify({
    sections: [...document.querySelectorAll("h2")].map(h => ({id: h.id,
      text: h.textContent.trim(), ...box(h)})),
    figures: [...document.querySelectorAll("figure")].map(f => {
      const i = f.querySelector("img, svg");
      return {caption: (f.querySelector("figcaption") || {textContent: ""}).textContent
                .slice(0, 60), has: !!i, ...box(f)}; }),
    images: [...document.images].map(i => ({src: i.getAttribute("src"), complete: i.complete,
      natural: i.naturalWidth, ...box(i)})),
    svgs: [...document.querySelectorAll("svg")].map(s => ({...box(s)})),
    height: Math.ceil(document.documentElement.scrollHeight),
    overflow: overflow,
  });
})()
"""

_LOADED_JS = r"""
Promise.all([document.fonts.ready, ...[...document.images].map(i => i.complete ? 0 :
  new Promise(r => { i.addEventListener("load", r); i.addEventListener("error", r); }))])
  .then(() => document.images.length)
"""


class _Source(HTMLParser):
    """What report.html promises: its h2 sections, figures and image sources."""

    def __init__(self) -> None:
        super().__init__(convert_charrefs=True)
        self.sections: list[str] = []
        self.figures = 0
        self.images: list[str] = []

    def handle_starttag(self, tag: str, attrs: list[tuple[str, str | None]]) -> None:
        a = dict(attrs)
        if tag == "h2":
            self.sections.append(a.get("id") or "")
        elif tag == "figure":
            self.figures += 1
        elif tag == "img":
            self.images.append(a.get("src") or "")


class ChromiumError(RuntimeError):
    """Chromium failed, closed the pipe or did not answer in time."""


class _Cdp:
    """A minimal DevTools-protocol client over ``--remote-debugging-pipe`` (fds 3 and 4)."""

    def __init__(self, chromium: str, profile: str, *, timeout: float) -> None:
        to_child, self._w = os.pipe()
        self._r, from_child = os.pipe()
        # out of the way of 3 and 4 before the child moves them there
        a = fcntl.fcntl(to_child, fcntl.F_DUPFD, 10)
        b = fcntl.fcntl(from_child, fcntl.F_DUPFD, 10)
        os.close(to_child)
        os.close(from_child)

        def fds() -> None:
            os.dup2(a, 3)
            os.dup2(b, 4)

        cmd = [chromium, "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic",
               "--no-first-run", "--disable-background-networking",
               "--disable-component-update", "--disable-sync", "--hide-scrollbars",
               "--remote-debugging-pipe", f"--user-data-dir={profile}", "about:blank"]
        try:
            self.proc = subprocess.Popen(cmd, stdin=subprocess.DEVNULL,
                                         stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                                         pass_fds=(3, 4), preexec_fn=fds)
        finally:
            os.close(a)
            os.close(b)
        self._deadline = time.monotonic() + timeout
        self._buf = b""
        self._id = 0
        self._events: list[dict[str, Any]] = []

    def close(self) -> str:
        """Ends Chromium; returns the tail of its stderr."""
        for fd in (self._w, self._r):
            try:
                os.close(fd)
            except OSError:
                pass
        if self.proc.poll() is None:
            self.proc.terminate()
        try:
            _, err = self.proc.communicate(timeout=10)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            _, err = self.proc.communicate()
        return (err or b"").decode("utf-8", "replace").strip()[-2000:]

    def _message(self) -> dict[str, Any]:
        while b"\0" not in self._buf:
            left = self._deadline - time.monotonic()
            if left <= 0:
                raise ChromiumError("chromium timed out")
            ready, _, _ = select.select([self._r], [], [], left)
            if not ready:
                continue
            chunk = os.read(self._r, 1 << 20)
            if not chunk:
                raise ChromiumError(f"chromium closed the pipe (exit {self.proc.poll()})")
            self._buf += chunk
        raw, self._buf = self._buf.split(b"\0", 1)
        return json.loads(raw)

    def send(self, method: str, params: dict[str, Any] | None = None, *,
             session: str | None = None) -> dict[str, Any]:
        self._id += 1
        msg: dict[str, Any] = {"id": self._id, "method": method, "params": params or {}}
        if session:
            msg["sessionId"] = session
        data = json.dumps(msg).encode() + b"\0"
        while data:
            data = data[os.write(self._w, data):]
        while True:
            m = self._message()
            if m.get("id") == self._id:
                if "error" in m:
                    raise ChromiumError(f"{method}: {m['error'].get('message', m['error'])}")
                return m.get("result", {})
            self._events.append(m)

    def wait_event(self, method: str, session: str) -> None:
        while True:
            for i, m in enumerate(self._events):
                if m.get("method") == method and m.get("sessionId") == session:
                    del self._events[i]
                    return
            self._events.append(self._message())

    def evaluate(self, expression: str, session: str) -> Any:
        res = self.send("Runtime.evaluate", {"expression": expression, "returnByValue": True,
                                             "awaitPromise": True}, session=session)
        if "exceptionDetails" in res:
            raise ChromiumError(f"page script failed: {res['exceptionDetails'].get('text')}")
        return res["result"].get("value")


def read_source(page: Path) -> _Source:
    """The sections, figures and images ``page`` (report.html) holds."""
    source = _Source()
    source.feed(page.read_text("utf-8"))
    source.close()
    return source


def find_chromium() -> str | None:
    for name in CANDIDATES:
        path = name if Path(name).is_file() else shutil.which(name)
        if path:
            return path
    return None


def _png_size(data: bytes) -> tuple[int, int]:
    """(width, height) from a PNG's IHDR chunk."""
    if not data.startswith(PNG_MAGIC) or data[12:16] != b"IHDR":
        return (0, 0)
    w, h = struct.unpack(">II", data[16:24])
    return (int(w), int(h))


def inspect(chromium: str, page: Path, *, width: int = WIDTH, tile: int = TILE,
            screenshots: bool = True, timeout: float = 120.0
            ) -> tuple[dict[str, Any], list[bytes]]:
    """Load ``page`` and return (the DOM measurements, the PNG tiles top to bottom; none
    without ``screenshots``)."""
    with tempfile.TemporaryDirectory(prefix="balbot-chromium-") as profile:
        cdp = _Cdp(chromium, profile, timeout=timeout)
        try:
            target = cdp.send("Target.createTarget", {"url": "about:blank"})["targetId"]
            sid = cdp.send("Target.attachToTarget", {"targetId": target,
                                                     "flatten": True})["sessionId"]
            cdp.send("Page.enable", session=sid)
            cdp.send("Emulation.setDeviceMetricsOverride",
                     {"width": width, "height": 1000, "deviceScaleFactor": 1,
                      "mobile": False}, session=sid)
            cdp.send("Page.navigate", {"url": page.resolve().as_uri()}, session=sid)
            cdp.wait_event("Page.loadEventFired", sid)
            cdp.evaluate(_LOADED_JS, sid)
            dom = json.loads(cdp.evaluate(_MEASURE_JS, sid))
            tiles = []
            for y in range(0, dom["height"] if screenshots else 0, tile):
                h = min(tile, dom["height"] - y)
                shot = cdp.send("Page.captureScreenshot", {
                    "format": "png", "captureBeyondViewport": True, "fromSurface": True,
                    "clip": {"x": 0, "y": y, "width": width, "height": h, "scale": 1}},
                    session=sid)
                tiles.append(base64.b64decode(shot["data"]))
        except ChromiumError as exc:
            err = cdp.close()
            raise ChromiumError(f"{exc}\n{err}".strip()) from None
        cdp.close()
    return dom, tiles


def problems(source: _Source, dom: dict[str, Any], tiles: list[bytes] | None, *,
             width: int = WIDTH) -> list[str]:
    """What is wrong with the rendered page (empty: nothing); ``tiles=None``: the page
    only, not its screenshots."""
    out = []
    drawn = {s["id"]: s for s in dom["sections"]}
    for sid in source.sections:
        s = drawn.get(sid)
        if s is None:
            out.append(f"section <h2 id={sid!r}> is not on the page")
        elif not (s["w"] > 0 and s["h"] > 0):
            out.append(f"section {s['text']!r} has no size ({s['w']} x {s['h']} px)")
    if len(dom["figures"]) != source.figures:
        out.append(f"{source.figures} figures in report.html, {len(dom['figures'])} on the page")
    for f in dom["figures"]:
        if not f["has"]:
            out.append(f"figure {f['caption']!r} holds no image")
    if sorted(i["src"] for i in dom["images"]) != sorted(source.images):
        out.append("the page's images are not report.html's")
    for i in dom["images"]:
        if not (i["complete"] and i["natural"] > 0):
            out.append(f"image {i['src']} did not load")
        elif not (i["w"] > 0 and i["h"] > 0):
            out.append(f"image {i['src']} is drawn with no size ({i['w']} x {i['h']} px)")
    for k, s in enumerate(dom["svgs"]):
        if not (s["w"] > 0 and s["h"] > 0):
            out.append(f"inline svg {k + 1} has no size")
    for o in dom["overflow"]:
        out.append(f"{o['el']} sticks out of the text column by {o['by']:.0f} px"
                   f" ({o['text'].strip()[:40]!r})")
    if tiles is None:
        return out
    sizes = [_png_size(t) for t in tiles]
    if not tiles or any(w != width or h <= 0 for w, h in sizes):
        out.append(f"bad screenshot tiles: {sizes}")
    elif sum(h for _, h in sizes) != dom["height"]:
        out.append(f"the tiles cover {sum(h for _, h in sizes)} px of a {dom['height']} px page")
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("dir", nargs="?", default="reports/lab-robot", type=Path,
                    help="report folder holding report.html (default: reports/lab-robot)")
    ap.add_argument("--tile", type=int, default=TILE,
                    help=f"height of one screenshot [px] (default {TILE})")
    args = ap.parse_args(argv)
    page = args.dir / "report.html"
    if not page.is_file():
        print(f"report_check: {page}: no such file (run `balbot report -o {args.dir}`)",
              file=sys.stderr)
        return 2
    if args.tile < 100:
        print("report_check: --tile: expected at least 100 px", file=sys.stderr)
        return 2
    chromium = find_chromium()
    if chromium is None:
        print("report_check: chromium not found; install it with"
              " `apt-get install chromium` (Debian/Ubuntu)", file=sys.stderr)
        return 3
    source = read_source(page)
    for old in [*args.dir.glob("report-*.png"), args.dir / "report.png"]:
        old.unlink(missing_ok=True)
    try:
        dom, tiles = inspect(chromium, page, tile=args.tile)
    except ChromiumError as exc:
        print(f"report_check: {exc}", file=sys.stderr)
        return 1
    for k, data in enumerate(tiles, 1):
        (args.dir / f"report-{k:02d}.png").write_bytes(data)
    bad = problems(source, dom, tiles)
    print(f"report_check: {len(source.sections)} sections, {source.figures} figures,"
          f" {dom['height']} px page in {len(tiles)} screenshots"
          f" ({args.dir}/report-01.png ..)", file=sys.stderr)
    for p in bad:
        print(f"report_check: {p}", file=sys.stderr)
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
