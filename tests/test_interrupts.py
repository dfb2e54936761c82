"""Ctrl-C at any moment of a command (importing pydrake, starting the local Dask cluster,
running, tearing down) ends it with one line, `emrm: interrupted`, exit code 130, and no
process of it left behind: SIGINT sent to `python -m emrm_drake`, and to the whole process
group of the `emrm` command, as a terminal's Ctrl-C does (the local cluster's workers
included)."""

import os
import signal
import subprocess
import sys
import threading
import time

import pytest

WAIT = 60.0  # s: the longest a command may take to start, or to stop after SIGINT

COMMANDS = {
    "sweep": ["sweep", "case_study", "--vary", "controller=smc", "--seeds", "1-30",
              "--workers", "1", "--duration", "0.2"],
    # long enough that the last SIGINT (4 s) lands while it runs on a fast, idle machine
    "simulate": ["simulate", "case_study", "--duration", "60", "--no-replay"],
}
OWN_PROGRESS = ("sweep: ",)  # the lines a command prints before its work starts


def _group_alive(pgid: int) -> bool:
    try:
        os.killpg(pgid, 0)
    except ProcessLookupError:
        return False
    return True


EMRM = os.path.join(os.path.dirname(sys.executable), "emrm")  # the console script


def _default_sigint():
    """In the child before it starts: SIGINT's default action. A shell that starts pytest
    in the background (`make test &` in a script) has it ignored, and the command, which
    keeps an inherited SIG_IGN as a background job should, would never see the test's."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def interrupt(args, delay, after_line=None, group=False):
    """Run `python -m emrm_drake ARGS` (`emrm ARGS` if `group`), send SIGINT `delay` s after
    its start (or after it printed a line starting with `after_line`) to it (to its process
    group if `group`); return its exit code, its stderr lines, and whether a process of its
    group outlived it by 10 s."""
    program = [EMRM] if group else [sys.executable, "-m", "emrm_drake"]
    proc = subprocess.Popen([*program, *args],
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
                            start_new_session=True, preexec_fn=_default_sigint)
    lines, seen = [], threading.Event()

    def read():
        for line in proc.stderr:
            lines.append(line.rstrip("\n"))
            if after_line is not None and line.startswith(after_line):
                seen.set()

    reader = threading.Thread(target=read, daemon=True)
    reader.start()
    try:
        if after_line is not None:
            assert seen.wait(WAIT), lines
        time.sleep(delay)
        assert proc.poll() is None, f"finished before SIGINT: {lines}"
        if group:
            os.killpg(proc.pid, signal.SIGINT)
        else:
            proc.send_signal(signal.SIGINT)
        proc.wait(timeout=WAIT)
        reader.join(WAIT)
        deadline = time.monotonic() + 10
        while _group_alive(proc.pid) and time.monotonic() < deadline:
            time.sleep(0.1)
        left = _group_alive(proc.pid)
    finally:
        if _group_alive(proc.pid):
            os.killpg(proc.pid, signal.SIGKILL)
        proc.wait(timeout=WAIT)
    return proc.returncode, lines, left


def assert_one_line(code, lines, left):
    assert code == 130 and lines and lines[-1] == "emrm: interrupted", "\n".join(lines[-60:])
    assert all(line.startswith(OWN_PROGRESS) for line in lines[:-1]), "\n".join(lines[-60:])
    assert not left


@pytest.mark.parametrize("delay", [0.3, 1.0, 2.0, 4.0])
@pytest.mark.parametrize("command", sorted(COMMANDS))
def test_sigint_at_any_moment_is_one_line_and_exit_130(command, delay, tmp_path):
    assert_one_line(*interrupt(COMMANDS[command] + ["--out", str(tmp_path / "o")], delay))


@pytest.mark.parametrize("delay", [0.0, 0.5, 1.0])
@pytest.mark.parametrize("group", [False, True], ids=["process", "group"])
def test_sigint_while_the_local_cluster_starts_is_one_line(group, delay, tmp_path):
    """The sweep prints its first line just before it starts the cluster."""
    args = COMMANDS["sweep"] + ["--out", str(tmp_path / "o")]
    assert_one_line(*interrupt(args, delay, after_line="sweep: ", group=group))


@pytest.mark.parametrize("delay", [1.0, 4.0])
def test_ctrl_c_to_the_process_group_is_one_line(delay, tmp_path):
    args = COMMANDS["sweep"] + ["--out", str(tmp_path / "o")]
    assert_one_line(*interrupt(args, delay, group=True))
