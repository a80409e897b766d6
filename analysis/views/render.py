"""Screenshots of the rerun viewer without a screen: the viewer under Xvfb, drawn by Mesa's
Vulkan driver (llvmpipe, on the CPU).

``rerun FILE.rrd --renderer vulkan --window-size WxH --screenshot-to PNG`` opens the viewer,
waits for the recording to load, writes one screenshot and quits. This module finds what that
needs (:func:`missing`), starts a private X server (:class:`Xvfb`) and runs the viewer
bounded in time (:func:`screenshot`). The viewer's gRPC server binds to 127.0.0.1 on a free
port, and its usage analytics are switched off for the run.

Used by ``tools/screenshots.py`` (the README's pictures) and by the test that renders a view.
"""

from __future__ import annotations

import contextlib
import glob
import os
import select
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from ...schemas.errors import DynswitchError

VULKAN_ICDS = ("/usr/share/vulkan/icd.d", "/etc/vulkan/icd.d")
"""Where Vulkan drivers announce themselves; Mesa's software driver is ``lvp_icd.*.json``."""
WINDOW = (1800, 1000)
"""Viewer window, logical points (the PNG has twice as many pixels each way)."""


def viewer() -> str | None:
    """The ``rerun`` viewer beside this interpreter (a virtual environment's), else on PATH."""
    beside = shutil.which("rerun", path=str(Path(sys.executable).parent))
    return beside or shutil.which("rerun")


def software_vulkan() -> str | None:
    """Mesa's software Vulkan driver (llvmpipe), if installed: its ICD file."""
    for d in VULKAN_ICDS:
        found = sorted(glob.glob(os.path.join(d, "lvp_icd*.json")))
        if found:
            return found[0]
    return None


def missing() -> str | None:
    """Why a screenshot cannot be taken here, or None when everything it needs is present."""
    if shutil.which("Xvfb") is None:
        return "Xvfb is not installed (apt-get install xvfb)"
    if software_vulkan() is None:
        return "Mesa's Vulkan driver is not installed (apt-get install mesa-vulkan-drivers)"
    if viewer() is None:
        return "the rerun viewer is not installed (pip install rerun-sdk)"
    return None


SCREEN = (2 * WINDOW[0] + 240, WINDOW[1] + 200)
"""The virtual screen: the pointer starts at its centre, which then lies right of a window
of up to :data:`WINDOW` placed at the top left, so that no plot is hovered (a hovered
plot draws a tooltip and a thicker line)."""


class Xvfb:
    """A private virtual X server on a display it picks itself (``-displayfd``: no race with
    other servers for a number), stopped on exit."""

    def __init__(self, size: tuple[int, int] = SCREEN, wait_s: float = 30.0) -> None:
        self.size = size
        self.wait_s = wait_s
        self.display: str | None = None
        self.proc: subprocess.Popen | None = None

    def __enter__(self) -> Xvfb:
        exe = shutil.which("Xvfb")
        if exe is None:
            raise DynswitchError("Xvfb is not installed (apt-get install xvfb)")
        r, w = os.pipe()
        try:
            self.proc = subprocess.Popen(
                [
                    exe,
                    "-displayfd",
                    str(w),
                    "-screen",
                    "0",
                    f"{self.size[0]}x{self.size[1]}x24",
                    "-nolisten",
                    "tcp",
                ],  # fmt: skip
                stdout=subprocess.DEVNULL,
                stderr=subprocess.DEVNULL,
                pass_fds=(w,),
                start_new_session=True,
            )
            os.close(w)
            w = -1
            got = b""
            deadline = time.monotonic() + self.wait_s
            while not got.endswith(b"\n") and time.monotonic() < deadline:
                ready, _, _ = select.select([r], [], [], 0.2)
                if ready:
                    chunk = os.read(r, 64)
                    if not chunk:
                        break
                    got += chunk
        finally:
            if w >= 0:
                os.close(w)
            os.close(r)
        if not got.strip().isdigit():
            self._stop()
            raise DynswitchError("Xvfb did not start")
        self.display = f":{int(got)}"
        return self

    def _stop(self) -> None:
        if self.proc is not None and self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(timeout=10)
        self.proc = None

    def __exit__(self, *exc: object) -> None:
        self._stop()


def screenshot(
    rrd: Path,
    png: Path,
    display: str,
    window: tuple[int, int] = WINDOW,
    timeout_s: float = 180.0,
) -> Path:
    """Open ``rrd`` in the viewer on X ``display`` and write its screenshot to ``png``. What
    is shown is the recording's default blueprint (the viewer starts with no stored state):
    a view written with ``tab=`` and ``collapse_panels=True`` shows that tab alone.

    The viewer runs in a process group of its own, ended if it is not done in
    ``timeout_s``; it gets a private runtime and configuration directory with analytics off.
    """
    exe = viewer()
    if exe is None:
        raise DynswitchError("the rerun viewer is not installed (pip install rerun-sdk)")
    png = Path(png)
    with tempfile.TemporaryDirectory(prefix="dynswitch-render-") as home:
        env = dict(os.environ)
        env.update(
            DISPLAY=display,
            XDG_RUNTIME_DIR=home,
            XDG_CONFIG_HOME=home,
            XDG_DATA_HOME=home,
            XDG_CACHE_HOME=home,
            RERUN_ANALYTICS="0",
        )
        env.pop("WAYLAND_DISPLAY", None)
        subprocess.run(
            [exe, "analytics", "disable"], env=env, capture_output=True, timeout=60, check=False
        )
        args = [exe, str(rrd)]
        args += ["--bind", "127.0.0.1", "--port", "auto", "--renderer", "vulkan"]
        args += ["--window-size", f"{window[0]}x{window[1]}", "--screenshot-to", str(png)]
        proc = subprocess.Popen(
            args,
            env=env,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.PIPE,
            start_new_session=True,
        )
        try:
            _, err = proc.communicate(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(proc.pid, signal.SIGKILL)
            proc.communicate()
            raise DynswitchError(f"the viewer took more than {timeout_s:.0f} s") from None
    if proc.returncode != 0 or not png.exists():
        tail = err.decode(errors="replace").strip().splitlines()[-1:] or ["no output"]
        raise DynswitchError(f"the viewer failed (exit {proc.returncode}): {tail[0]}")
    return png


def shrink(png: Path, out: Path, width: int = 1800, colours: int = 128) -> Path:
    """``png`` scaled to ``width`` pixels and reduced to a palette of ``colours`` (a
    screenshot of dark plots keeps its lines and text and takes a fifth of the bytes)."""
    from PIL import Image

    with Image.open(png) as im:
        rgb = im.convert("RGB")
        h = round(rgb.height * width / rgb.width)
        small = rgb.resize((width, h), Image.Resampling.LANCZOS)
        few = small.quantize(
            colors=colours, method=Image.Quantize.MEDIANCUT, dither=Image.Dither.NONE
        )
        few.save(out, optimize=True)
    return Path(out)
