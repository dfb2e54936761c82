"""Holding a Ctrl-C off for a moment: work that must not stop half-way runs with SIGINT
blocked, and a SIGINT that came meanwhile interrupts right after it."""

from __future__ import annotations

import signal
from contextlib import contextmanager


@contextmanager
def sigint_held():
    """Block SIGINT while the body runs; one that came meanwhile interrupts after it.

    Starting or closing a local cluster must not stop half-way: Dask's atexit hook
    (close_clusters) then fails on the half-started workers with a traceback. Nor may
    numba's compiler: a KeyboardInterrupt raised in its callbacks is swallowed, and the
    command runs on. The threads and the worker processes started meanwhile (and Dask's,
    which it starts as it imports) inherit the blocked signal, so a terminal's Ctrl-C
    (sent to the whole process group) stops this process only, which closes them. This
    holds only where every other thread blocks SIGINT too, as `emrm_drake.__main__.entry`
    arranges for the libraries' threads."""
    if not hasattr(signal, "pthread_sigmask"):
        yield
        return
    previous = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, previous)  # a pending SIGINT fires now
