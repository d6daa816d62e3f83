"""Debian's Chromium (``/usr/bin/chromium``) for the browser tests and the viewer bench,
launched so that it cannot raise its own threads' priority.

Run as root, Chromium sets its main, IO, compositor and display threads to nice -8 (what
it does for "display-critical" threads when it may). With software WebGL (SwiftShader)
drawing viser's canvas every animation frame, those threads then take most of a 2-core
machine and starve the app under test: its plan workers and export children run at nice
+10, and a plan's "finished" reached the page 75 s after the job had ended. Here it runs
without CAP_SYS_NICE, so its threads keep the niceness it was started with
(:data:`BROWSER_NICE`) like any other process of the test: it shares the CPU with the API
and the viewer instead of preempting them. (At +10, the workers' level, it drew at 0.5-2
frames/s while other jobs loaded the machine, and every click waited for frames.)
"""

from __future__ import annotations

import os
import stat
import tempfile
from pathlib import Path

__all__ = [
    "CHROMIUM",
    "CHROMIUM_ARGS",
    "BROWSER_NICE",
    "PAGE_COUNTERS_JS",
    "page_counters_script",
    "unboosted_chromium",
]

CHROMIUM = Path("/usr/bin/chromium")
CHROMIUM_ARGS = [
    "--no-sandbox",
    "--use-gl=angle",
    "--use-angle=swiftshader",
    "--enable-unsafe-swiftshader",
    "--ignore-gpu-blocklist",
]
BROWSER_NICE = 0
"""Niceness added to the browser's (0: the test's own, like the API under test)."""

_WRAPPER = """#!/bin/sh
# Chromium without the right to raise its threads' priority (see tests/browser/chromium.py).
if [ "$(id -u)" = 0 ]; then
    exec /usr/bin/setpriv --inh-caps=-sys_nice --bounding-set=-sys_nice /usr/bin/nice -n {nice} {chromium} "$@"
fi
exec /usr/bin/nice -n {nice} {chromium} "$@"
"""


def unboosted_chromium(nice: int = BROWSER_NICE) -> str:
    """Path of an executable that starts :data:`CHROMIUM` at nice + ``nice`` without
    CAP_SYS_NICE (Playwright's ``executable_path``)."""
    path = Path(tempfile.gettempdir()) / f"chromium-nice{nice}-{os.getuid()}.sh"
    text = _WRAPPER.format(nice=nice, chromium=CHROMIUM)
    if not path.exists() or path.read_text() != text:
        tmp = path.with_suffix(f".{os.getpid()}.tmp")
        tmp.write_text(text)
        tmp.chmod(stat.S_IRWXU)
        os.replace(tmp, path)
    return str(path)


PAGE_COUNTERS_JS = """
(() => {
  // Counters a bench or test reads with page.evaluate("window.__viewerCounters").
  const s = window.__viewerCounters = {messages: 0, bytes: 0, big: 0, frames: 0, shown: 0, links: 0};
  let bigPending = false;
  const tick = () => {
    s.frames++;
    if (bigPending) { s.shown++; bigPending = false; }
    requestAnimationFrame(tick);
  };
  requestAnimationFrame(tick);
  // WebGL program links (three.js compiles a program when a material needs one it lacks).
  for (const C of [window.WebGL2RenderingContext, window.WebGLRenderingContext]) {
    if (!C) continue;
    const link = C.prototype.linkProgram;
    C.prototype.linkProgram = function (p) { s.links++; return link.call(this, p); };
  }
  // viser's websocket lives in a Web Worker that posts each decoded batch of messages to the
  // page: count those batches and the bytes of the arrays they carry.
  const size = (x, depth) => {
    if (x instanceof ArrayBuffer || ArrayBuffer.isView(x)) return x.byteLength;
    if (!x || typeof x !== 'object' || depth > 5) return 0;
    let n = 0;
    for (const k in x) n += size(x[k], depth + 1);
    return n;
  };
  const Worker = window.Worker;
  window.Worker = function (url, opts) {
    const w = new Worker(url, opts);
    w.addEventListener('message', (ev) => {
      const n = size(ev.data, 0);
      s.messages++;
      s.bytes += n;
      if (n >= (window.__bigMessageBytes || Infinity)) { s.big++; bigPending = true; }
    });
    return w;
  };
  window.Worker.prototype = Worker.prototype;
})();
"""
"""Page init script (``page.add_init_script``) that counts, inside the page: animation frames,
WebGL program links, message batches from viser's websocket worker with their array bytes, and
those of at least ``window.__bigMessageBytes`` (set it first) -- ``big`` -- and the frames drawn
after one arrived -- ``shown``."""


def page_counters_script(big_message_bytes: int) -> str:
    """:data:`PAGE_COUNTERS_JS` with the "big message" size (bytes) set."""
    return f"window.__bigMessageBytes = {int(big_message_bytes)};\n" + PAGE_COUNTERS_JS
