"""Progress of long work, on stderr, for every command that can take more than a moment.

On a terminal a bar drawn by click (already a dependency): the stage's label, units done of
the total, the share done, the time elapsed and, once click can estimate it, the time
remaining. When stderr is not a terminal (a log, a pipe, a script) nothing is drawn: one
line per stage, when it ends, says how many units were done of how many and in what time.
Stdout is never written, so what scripts read of a command is the same either way.
"""

from __future__ import annotations

import sys
import time
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

import click


def _clock(seconds: float) -> str:
    m, s = divmod(int(seconds), 60)
    h, m = divmod(m, 60)
    return f"{h}:{m:02d}:{s:02d}" if h else f"{m}:{s:02d}"


class Stage:
    """One stage of a command: ``update(n)`` when n more units are done."""

    def __init__(self, bar: Any, total: int) -> None:
        self._bar = bar
        self.total = total
        self.done = 0
        self.status = ""

    def update(self, n: int = 1, status: str | None = None) -> None:
        """``n`` more units done; ``status`` (say ``"2 running, 0 failed"``) is shown beside
        the bar from now on."""
        if status is not None:
            self.status = status
        self.done += n
        self._bar.update(n)

    def set_total(self, total: int) -> None:
        """The total, once the work knows it (a sweep learns how many cells are left)."""
        self.total = total
        self._bar.length = max(total, 0)


def is_terminal(stream: Any = None) -> bool:
    stream = sys.stderr if stream is None else stream
    try:
        return bool(stream.isatty())
    except (AttributeError, ValueError):
        return False


@contextmanager
def stage(label: str, total: int, unit: str = "", units: str | None = None) -> Iterator[Stage]:
    """A stage of ``total`` units (trials, folds, files) named ``label``.

    ``unit`` (``units`` if its plural is not ``unit + "s"``) names the units in the line
    written when stderr is not a terminal (``recording: 10 of 10 trials in 6.1 s``).
    """
    t0 = time.monotonic()
    tty = is_terminal()
    st = Stage(None, total)  # its bar is set below; the label shows its status

    def elapsed(_item: Any) -> str:
        text = f"elapsed {_clock(time.monotonic() - t0)}"
        return f"{st.status}, {text}" if st.status else text

    with click.progressbar(
        length=max(total, 0),
        label=label,
        file=sys.stderr,
        hidden=not tty,
        show_pos=True,
        show_percent=True,
        show_eta=True,
        item_show_func=elapsed,
    ) as bar:
        st._bar = bar
        try:
            yield st
        finally:
            if not tty:
                name = unit if st.total == 1 else (units or f"{unit}s")
                what = f" {name}" if unit else ""
                extra = f" ({st.status})" if st.status else ""
                click.echo(
                    f"{label}: {st.done} of {st.total}{what}{extra} "
                    f"in {time.monotonic() - t0:.1f} s",
                    err=True,
                )
