"""Outputs that are whole or absent: every file goes through a temp file + rename, and a
run's directory through a temporary sibling directory that replaces it at the end."""

from __future__ import annotations

import json
import os
import re
import secrets
import shutil
import stat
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
    except OSError as e:  # e.g. a write past a size limit: name the file it was for
        if e.filename is None and e.errno is not None:
            raise OSError(e.errno, e.strerror, str(path)) from None
        raise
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
# Each kind of output directory has its own marker file; a command writes only into a new
# or empty directory or one holding its own kind's marker (docs/architecture.md, "Output
# directories").
MARKERS = {"run": MANIFEST, "sweep": ".emrm-sweep.json", "tune": ".emrm-tune.json"}
TEMPORARY_MARK = ".emrm-temporary"  # inside a temporary directory: the directory's name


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


# A temporary's name holds "~", which no scenario name ([A-Za-z0-9_.-]) and no name this
# package writes holds, and a 16-hex-digit token; it is ours only if it also holds
# TEMPORARY_MARK naming it (written when it is made).
def _temporary_name(out: Path, role: str) -> str:
    return f".{out.name}.emrm~{role}-{os.getpid()}-{secrets.token_hex(8)}"


def _owned(path: Path) -> bool:
    """A temporary directory this package made: a real directory whose mark names it."""
    mark = path / TEMPORARY_MARK
    try:
        if not stat.S_ISDIR(os.lstat(path).st_mode) or not stat.S_ISREG(os.lstat(mark).st_mode):
            return False
        return mark.read_text() == path.name
    except (OSError, UnicodeDecodeError):
        return False


def _mark_temporary(path: Path, name: str) -> None:
    fd = os.open(path / TEMPORARY_MARK, os.O_WRONLY | os.O_CREAT | os.O_TRUNC | os.O_NOFOLLOW,
                 0o644)
    with os.fdopen(fd, "w") as f:
        f.write(name)


def _siblings(out: Path, role: str):
    """Temporaries of `out` in role `role` ("partial", "old") whose process is gone."""
    pattern = re.compile(rf"\.{re.escape(out.name)}\.emrm~{role}-(\d+)-[0-9a-f]{{16}}")
    try:
        entries = list(os.scandir(out.parent))
    except (FileNotFoundError, NotADirectoryError):
        return []
    found = []
    for entry in entries:
        m = pattern.fullmatch(entry.name)
        if m and not _pid_alive(int(m.group(1))) and _owned(Path(entry.path)):
            found.append(Path(entry.path))
    return found


# While a run directory is being written, a path under its final location stands for the
# same path under its temporary: a command run inside another (emrm report) is given, and
# prints, the final location and writes to the temporary.
_ACTIVE: list[tuple[tuple[str, ...], Path, Path]] = []  # (final locations, temporary, --out
# as the user typed it: what a message names)


def location(path) -> Path:
    """Where `path` is written now: under the temporary of a run directory being written
    when it lies under that directory's final location, else `path` itself."""
    text = os.path.abspath(path)
    for finals, tmp, _ in reversed(_ACTIVE):
        for final in finals:
            if text == final or text.startswith(final + os.sep):
                return tmp / os.path.relpath(text, final)
    return Path(path)


def shown(path) -> Path:
    """The inverse of `location`: a path under a temporary named by its final location, as
    the --out it stands for was typed (relative stays relative)."""
    text = os.path.abspath(path)
    for _, tmp, given in reversed(_ACTIVE):
        base = os.path.abspath(tmp)
        if text == base or text.startswith(base + os.sep):
            rest = os.path.relpath(text, base)
            return Path(shown(given)) if rest == "." else Path(shown(given)) / rest
    return Path(path)


def resolve_out(out) -> Path:
    """The directory an --out names: its location now (`location`), through a symbolic
    link if it is one (resolved once, here: the link itself is left as it is)."""
    out = location(out)
    return Path(os.path.realpath(out)) if os.path.islink(out) else out


def directory_kinds(path: Path) -> list[str]:
    """The kinds whose marker (a regular file, not a link) `path` holds."""
    kinds = []
    for kind, marker in MARKERS.items():
        try:
            if stat.S_ISREG(os.lstat(Path(path) / marker).st_mode):
                kinds.append(kind)
        except OSError:
            pass
    return kinds


def is_run_directory(path: Path, kind: str = "run") -> bool:
    """An existing directory that output of `kind` may take: empty, or its own earlier."""
    path = Path(path)
    return path.is_dir() and (not any(path.iterdir()) or kind in directory_kinds(path))


def check_output_directory(out, kind: str = "run", *, in_place: bool = False,
                           earlier=None) -> Path:
    """Refuse, before any work, an `out` that output of `kind` could not write or must not
    replace: a file, a directory holding anything but an earlier output of this kind (its
    marker, or `earlier(path)` true), or no writable directory to write in (`out` itself
    when it exists and `in_place`, else its nearest existing ancestor). Returns the
    directory to write (`resolve_out`)."""
    given, out = Path(out), resolve_out(out)
    if out.exists() and not out.is_dir():
        raise OutputError(f"{given} is a file, not a directory")
    if out.is_dir() and not is_run_directory(out, kind) and not (earlier and earlier(out)):
        others = [k for k in directory_kinds(out) if k != kind]
        if others:
            raise OutputError(f"{given} is an emrm {others[0]} directory ({MARKERS[others[0]]}),"
                              f" not an emrm {kind}'s; choose a new or empty directory")
        raise OutputError(f"{given} holds files that are not an emrm {kind} (no "
                          f"{MARKERS[kind]}); choose a new or empty directory")
    ancestor = out if (in_place and out.exists()) else out.parent if out.exists() else out
    while not ancestor.exists():
        ancestor = ancestor.parent
    if not ancestor.is_dir() or not os.access(ancestor, os.W_OK | os.X_OK):
        raise OutputError(f"{given} cannot be written ({shown(ancestor)} is not a writable "
                          "directory)")
    return out


def check_run_directory(out, kind: str = "run") -> Path:
    """`check_output_directory` for a directory replaced whole; returns `out` as given."""
    check_output_directory(out, kind)
    return Path(out)


def _named_finally(e: OSError) -> OSError:
    """`e` with its paths named by their final locations (`shown`)."""
    names = [None if n is None else str(shown(n)) for n in (e.filename, e.filename2)]
    if names == [e.filename, e.filename2] or e.errno is None:
        return e
    return OSError(e.errno, e.strerror, names[0], None, names[1])


def os_error_text(e: OSError) -> str:
    """An error from the outside world (a full disk, a size limit, a permission) in one
    line: the path(s) and the reason."""
    reason = e.strerror or str(e) or type(e).__name__
    names = [str(n) for n in (e.filename, e.filename2) if n is not None]
    return f"{' -> '.join(names)}: {reason}" if names else reason


@contextmanager
def run_directory(out, kind: str = "run"):
    """Yield a new temporary directory beside `out`; on success it becomes `out` whole
    (the previous run's files go with the old directory), on an exception it is removed.
    A run killed at any point leaves `out` as the previous complete run or absent, never a
    mix; the next run removes a killed run's temporaries (and restores a previous run
    caught between the two renames). A manifest listing the run's files, its kind's
    marker, is written last. An `out` that is a symbolic link stands for its target."""
    given = Path(out)
    out = check_output_directory(out, kind)
    for stale in _siblings(out, "partial"):
        shutil.rmtree(stale, ignore_errors=True)
    for stale in _siblings(out, "old"):
        if out.exists():
            shutil.rmtree(stale, ignore_errors=True)
        else:
            os.rename(stale, out)
            os.unlink(out / TEMPORARY_MARK)
    out.parent.mkdir(parents=True, exist_ok=True)
    name = _temporary_name(out, "partial")
    tmp = out.parent / name
    os.mkdir(tmp, 0o777)  # the umask applies
    finals = tuple(dict.fromkeys((os.path.abspath(given), os.path.abspath(out))))
    entry = (finals, tmp, given)
    _ACTIVE.append(entry)
    try:
        _mark_temporary(tmp, name)
        yield tmp
        files = sorted(str(p.relative_to(tmp)) for p in tmp.rglob("*")
                       if p.is_file() and p.name != TEMPORARY_MARK)
        write_json(tmp / MARKERS[kind], {"kind": kind, "files": files})
        if out.exists():
            old_name = _temporary_name(out, "old")
            _mark_temporary(out, old_name)
            old = out.parent / old_name
            os.rename(out, old)
            os.rename(tmp, out)
            shutil.rmtree(old, ignore_errors=True)
        else:
            os.rename(tmp, out)
        os.unlink(out / TEMPORARY_MARK)
    except BaseException as e:
        shutil.rmtree(tmp, ignore_errors=True)
        if isinstance(e, OSError):
            raise _named_finally(e) from None
        raise
    finally:
        _ACTIVE.remove(entry)
