"""`python -m emrm_drake` and the `emrm` command: `entry` runs `emrm_drake.cli.main`.

Importing the command line takes seconds (pydrake, scipy); a Ctrl-C meanwhile would
surface as a traceback of the import machinery (pybind11 turns it into an ImportError),
so until the import is done SIGINT ends the process at once with the one line that
`main` prints for an interrupt, and exit code 130. Nothing has been written by then.
SIGINT is blocked while the libraries import, so the threads they start (numpy's, Drake's)
inherit the block and a Ctrl-C always reaches the main thread: only there can a command
hold it off for a moment (`runtime.signals.sigint_held`); a pending one exits at the end
of the import.

A process that multiprocessing spawns from the command (a worker of the local Dask
cluster) imports this module first and ignores SIGINT from then on: a terminal's Ctrl-C
reaches the whole process group, and the command, not each worker, answers it (by
closing the cluster, which stops the workers).
"""

import multiprocessing.process
import os
import signal
import sys

if getattr(multiprocessing.process.current_process(), "_inheriting", False):
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # multiprocessing's own "being spawned"

INTERRUPTED = "emrm: interrupted"
INTERRUPTED_EXIT_CODE = 130  # 128 + SIGINT, what a shell reports for Ctrl-C


def _exit_interrupted(signum=None, frame=None):
    try:
        sys.stderr.write(INTERRUPTED + "\n")
        sys.stderr.flush()
    finally:
        os._exit(INTERRUPTED_EXIT_CODE)


def _forget_nested_interrupt() -> None:
    """Clear CPython's "unhandled KeyboardInterrupt" flag. A KeyboardInterrupt that passes
    through code run by PyRun_String (as C extensions run Python) sets it even when our
    `main` catches it; `python -m` then exits by SIGINT instead of the 130 `main` chose."""
    try:
        import ctypes
        ctypes.c_int.in_dll(ctypes.pythonapi, "_Py_UnhandledKeyboardInterrupt").value = 0
    except (ImportError, ValueError, AttributeError, OSError):  # another interpreter
        pass


def entry() -> int:
    previous = signal.signal(signal.SIGINT, _exit_interrupted)
    blocking = hasattr(signal, "pthread_sigmask")
    if blocking:
        mask = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
    try:
        from emrm_drake.cli import main
    finally:
        if blocking:
            signal.pthread_sigmask(signal.SIG_SETMASK, mask)  # a pending SIGINT exits here
        signal.signal(signal.SIGINT, previous)
    code = None
    try:
        code = main()
        return code
    finally:  # the command is done: a Ctrl-C while the interpreter shuts down changes nothing
        signal.signal(signal.SIGINT, signal.SIG_IGN)
        if code == INTERRUPTED_EXIT_CODE:
            _forget_nested_interrupt()


if __name__ == "__main__":
    sys.exit(entry())
