"""Outputs that are whole or absent: every file goes through a temp file + rename, and a
run's directory through a temporary sibling directory that replaces it at the end."""

from __future__ import annotations

import json
import os
import secrets
import shutil
import tempfile
from contextlib import contextmanager
from pathlib import Path

import numpy as np


@contextmanager
def atomic_path(path: str | os.PathLike):
    """Yield a temporary path beside `path`; rename it onto `path` only on success."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.stem}.", suffix=path.suffix + ".tmp",
                               dir=path.parent)
    os.close(fd)
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(tmp, 0o666 & ~umask)  # mkstemp's 0600 would survive the rename
    try:
        yield Path(tmp)
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)


def write_text(path, text: str) -> Path:
    with atomic_path(path) as tmp:
        tmp.write_text(text)
    return Path(path)


def _json_default(o):
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, Path):
        return str(o)
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")


def write_json(path, data) -> Path:
    return write_text(path, json.dumps(data, indent=2, default=_json_default) + "\n")


def save_figure(fig, path, **kwargs) -> Path:
    """Save a matplotlib figure atomically (format from the suffix); a pyplot figure is
    closed (pyplot is never imported here: the library does not choose a backend)."""
    import sys

    path = Path(path)
    kwargs.setdefault("dpi", 120)
    kwargs.setdefault("bbox_inches", "tight")
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format=path.suffix.lstrip(".") or "png", **kwargs)
    if "matplotlib.pyplot" in sys.modules:
        sys.modules["matplotlib.pyplot"].close(fig)
    return path


def save_npz(path, **arrays) -> Path:
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as f:
            np.savez_compressed(f, **arrays)
    return Path(path)


MANIFEST = ".emrm-run.json"  # written last into a run directory: which files belong to it


class OutputError(ValueError):
    """An output directory that cannot take a run; the message is one line."""


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def _siblings(out: Path, kind: str):
    """Temporaries `.NAME.kind-PID-XXXX` of `out` whose process is gone."""
    if not out.parent.is_dir():
        return []
    found = []
    for p in out.parent.glob(f".{out.name}.{kind}-*"):
        try:
            pid = int(p.name[len(f".{out.name}.{kind}-"):].split("-")[0])
        except ValueError:
            continue
        if not _pid_alive(pid):
            found.append(p)
    return found


def is_run_directory(path: Path) -> bool:
    """An existing directory that a run may replace: empty, or a previous run's."""
    path = Path(path)
    return path.is_dir() and (not any(path.iterdir()) or (path / MANIFEST).is_file())


def check_run_directory(out) -> Path:
    """Refuse, before any work, an `out` a run could not write or must not replace: a file,
    a directory holding other things than a previous run, or no writable ancestor."""
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise OutputError(f"{out} is a file, not a directory")
    if out.is_dir() and not is_run_directory(out):
        raise OutputError(f"{out} holds files that are not an emrm run (no {MANIFEST}); "
                          "choose a new or empty directory")
    ancestor = out.parent if out.exists() else out
    while not ancestor.exists():
        ancestor = ancestor.parent
    if not ancestor.is_dir() or not os.access(ancestor, os.W_OK | os.X_OK):
        raise OutputError(f"{out} cannot be written ({ancestor} is not a writable directory)")
    return out


@contextmanager
def run_directory(out):
    """Yield a new temporary directory beside `out`; on success it becomes `out` whole
    (the previous run's files go with the old directory), on an exception it is removed.
    A run killed at any point leaves `out` as the previous complete run or absent, never a
    mix; the next run removes a killed run's temporaries (and restores a previous run
    caught between the two renames). A manifest listing the run's files is written last."""
    out = check_run_directory(out)
    for stale in _siblings(out, "partial"):
        shutil.rmtree(stale, ignore_errors=True)
    for stale in _siblings(out, "old"):
        if out.exists():
            shutil.rmtree(stale, ignore_errors=True)
        else:
            os.rename(stale, out)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.partial-{os.getpid()}-", dir=out.parent))
    os.chmod(tmp, 0o777 & ~_umask())
    try:
        yield tmp
        files = sorted(str(p.relative_to(tmp)) for p in tmp.rglob("*") if p.is_file())
        write_json(tmp / MANIFEST, {"files": files})
        if out.exists():
            old = out.parent / f".{out.name}.old-{os.getpid()}-{secrets.token_hex(4)}"
            os.rename(out, old)
            os.rename(tmp, out)
            shutil.rmtree(old, ignore_errors=True)
        else:
            os.rename(tmp, out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
