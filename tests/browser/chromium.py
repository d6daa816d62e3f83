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

__all__ = ["CHROMIUM", "CHROMIUM_ARGS", "BROWSER_NICE", "unboosted_chromium"]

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


def unboosted_chromium() -> str:
    """Path of an executable that starts :data:`CHROMIUM` at nice + :data:`BROWSER_NICE`
    without CAP_SYS_NICE (Playwright's ``executable_path``)."""
    path = Path(tempfile.gettempdir()) / f"chromium-nice{BROWSER_NICE}-{os.getuid()}.sh"
    text = _WRAPPER.format(nice=BROWSER_NICE, chromium=CHROMIUM)
    if not path.exists() or path.read_text() != text:
        tmp = path.with_suffix(f".{os.getpid()}.tmp")
        tmp.write_text(text)
        tmp.chmod(stat.S_IRWXU)
        os.replace(tmp, path)
    return str(path)
