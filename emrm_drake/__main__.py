"""`python -m emrm_drake` and the `emrm` command: `entry` runs `emrm_drake.cli.main`.

Importing the command line takes seconds (pydrake, scipy); a Ctrl-C meanwhile would
surface as a traceback of the import machinery (pybind11 turns it into an ImportError),
so until the import is done SIGINT ends the process at once with the one line that
`main` prints for an interrupt, and exit code 130. Nothing has been written by then.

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


def entry() -> int:
    previous = signal.signal(signal.SIGINT, _exit_interrupted)
    try:
        from emrm_drake.cli import main
    finally:
        signal.signal(signal.SIGINT, previous)
    try:
        return main()
    finally:  # the command is done: a Ctrl-C while the interpreter shuts down changes nothing
        signal.signal(signal.SIGINT, signal.SIG_IGN)


if __name__ == "__main__":
    sys.exit(entry())
