"""Compiled numeric cores, optional: numba's `njit` where numba is installed (the `fast`
extra, `pip install 'emrm-drake[fast]'`), the plain Python function where it is not.
The systems use the compiled cores wherever numba is installed (`enabled()`), unless
`EMRM_JIT=0`; the numpy implementations stay beside them as the reference, which the
tests check them against, and run where numba is missing. The two agree to rounding,
not bit for bit, and a last-bit change can flip a marginal run (docs/case_study.md,
"Performance", lists what did).

The compiled code is cached (`cache=True`) in a user cache directory, not beside the
installed package, which may be read-only: `$NUMBA_CACHE_DIR` when set, else
`$XDG_CACHE_HOME/emrm_drake/numba` (`~/.cache/emrm_drake/numba`).

A core compiles (or loads from the cache) at its first call with SIGINT held: a Ctrl-C
that lands in numba's compiler callbacks would be swallowed there, and the command would
run on; held, it interrupts right after.
"""

from __future__ import annotations

import os
from functools import wraps
from pathlib import Path

from emrm_drake.runtime.signals import sigint_held

ENABLE_ENV = "EMRM_JIT"


def cache_dir() -> Path:
    """Where numba keeps the compiled cores between processes."""
    if os.environ.get("NUMBA_CACHE_DIR"):
        return Path(os.environ["NUMBA_CACHE_DIR"])
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "emrm_drake" / "numba"


def _numba():
    os.environ.setdefault("NUMBA_CACHE_DIR", str(cache_dir()))  # read at numba's import
    try:
        import numba
    except ImportError:
        return None
    return numba


_NUMBA = _numba()
COMPILED = _NUMBA is not None  # whether `njit` compiles


def enabled() -> bool:
    """Whether the systems use the compiled cores: numba installed and `EMRM_JIT` not 0."""
    return COMPILED and os.environ.get(ENABLE_ENV, "1") != "0"


def njit(fn):
    """`numba.njit(cache=True)(fn)` when numba is there, else `fn` itself."""
    if _NUMBA is None:
        return fn
    dispatcher = _NUMBA.njit(cache=True)(fn)
    compile_for_args = getattr(dispatcher, "_compile_for_args", None)  # numba's, private
    if compile_for_args is None:  # another numba: compiled as it is, SIGINT not held
        return dispatcher

    @wraps(compile_for_args)
    def compile_held(*args, **kws):
        with sigint_held():
            return compile_for_args(*args, **kws)

    dispatcher._compile_for_args = compile_held
    return dispatcher
