"""Local worker processes: how every process pool of the package is made.

A worker ignores SIGINT and SIGTERM (the parent decides when to stop, and a worker finishes
the item it has begun), and dies with its parent: killed outright (SIGKILL), the parent
leaves no worker recording on. Every local pool is made by :func:`worker_pool`, so no pool
has its own version of these rules: the engine's (``analysis/engine.py``), the
cross-validation's, the closed-loop study's and the recorder's (``capture/session.py``).
"""

from __future__ import annotations

import os
import signal
from collections.abc import Callable
from typing import Any


def _ignore_signals(
    parent: int | None = None, then: Callable[..., None] | None = None, args: tuple = ()
) -> None:
    """The initializer of every local worker process (see :func:`worker_pool`).

    The parent decides when to stop (SIGINT, SIGTERM), and a worker finishes the item it
    has begun, so it ignores both; so that a parent killed outright (SIGKILL) leaves no
    worker recording on, the worker is killed when its parent ``parent`` (a pid) dies.
    ``then(*args)`` is the pool's own set-up, run last."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    if parent is not None:
        die_with_parent(parent)
    if then is not None:
        then(*args)


_PR_SET_PDEATHSIG = 1  # <linux/prctl.h>


def die_with_parent(parent: int) -> None:
    """Have the kernel send this process SIGKILL when the thread that started it ends
    (Linux; elsewhere nothing is set). If the parent ``parent`` (a pid) is already gone,
    the process exits at once: it died before the request was made."""
    import sys

    if sys.platform.startswith("linux"):
        import ctypes

        try:
            libc = ctypes.CDLL(None, use_errno=True)
            libc.prctl(_PR_SET_PDEATHSIG, signal.SIGKILL, 0, 0, 0)
        except (OSError, AttributeError):  # no prctl here: the check below still runs
            pass
    if os.getppid() != parent:
        os._exit(1)


def worker_pool(workers: int, ctx: Any, then: Callable[..., None] | None = None, args: tuple = ()):  # noqa: ANN201 - a ProcessPoolExecutor
    """The one way a local pool of ``workers`` processes is made (context ``ctx``): every
    worker ignores SIGINT and SIGTERM and dies with this process (:func:`_ignore_signals`),
    then runs ``then(*args)``. Every local process pool of the package is made here."""
    from concurrent.futures import ProcessPoolExecutor

    return ProcessPoolExecutor(
        workers, mp_context=ctx, initializer=_ignore_signals, initargs=(os.getpid(), then, args)
    )
