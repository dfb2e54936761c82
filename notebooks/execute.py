"""Execute the notebooks in place, storing their outputs (what `make notebooks` runs).

Each notebook runs with its full parameters, unattended (EMRM_HEADLESS=1: no live Meshcat
to wait on, the sliders driven by the notebook itself), from the repository's root, so
what it writes lands in runs/ (ignored by git). A notebook that raises is not written
back, and the script exits non-zero after trying the rest.

    python notebooks/execute.py                 # all of them
    python notebooks/execute.py 06_case_study   # the ones whose names start so
"""

from __future__ import annotations

import os
import sys
import tempfile
import time
from pathlib import Path

import nbformat
from nbclient import NotebookClient
from nbclient.exceptions import CellExecutionError

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
TIMEOUT_S = 1800  # per cell


def coalesced(outputs: list) -> list:
    """One stream output per run of prints: how the kernel chunks stdout depends on
    timing, and a stored notebook must not change when it is run again."""
    out = []
    for o in outputs:
        if (o.get("output_type") == "stream" and out and out[-1].get("output_type") == "stream"
                and out[-1].get("name") == o.get("name")):
            out[-1]["text"] = out[-1]["text"] + o["text"]
        else:
            out.append(o)
    return out


def execute(path: Path) -> float:
    """Run one notebook and write it back with its outputs: no timing metadata, and the
    kernel on local IPC sockets, not TCP (no port opened, and no warning about one)."""
    from jupyter_client.manager import KernelManager

    nb = nbformat.read(path, as_version=4)
    start = time.monotonic()
    with tempfile.TemporaryDirectory() as sockets:
        km = KernelManager(kernel_name="python3", transport="ipc",
                           ip=str(Path(sockets) / "kernel"))
        try:
            NotebookClient(nb, km=km, timeout=TIMEOUT_S, record_timing=False,
                           resources={"metadata": {"path": str(ROOT)}}).execute()
        finally:
            if km.has_kernel:
                km.shutdown_kernel(now=True)
    nb.metadata.pop("widgets", None)
    for cell in nb.cells:  # what a run leaves that says nothing of the notebook
        cell.metadata.pop("execution", None)
        if cell.cell_type == "code":
            cell.outputs = coalesced(cell.outputs)
    tmp = path.with_suffix(".ipynb.tmp")
    nbformat.write(nb, tmp)
    os.replace(tmp, path)
    return time.monotonic() - start


def main(prefixes: list[str]) -> int:
    os.environ["EMRM_HEADLESS"] = "1"
    os.environ.pop("EMRM_QUICK", None)
    paths = sorted(p for p in HERE.glob("*.ipynb")
                   if not prefixes or any(p.name.startswith(x) for x in prefixes))
    if not paths:
        print(f"no notebook in {HERE} starts with {' or '.join(prefixes)}", file=sys.stderr)
        return 2
    failed = []
    for path in paths:
        print(f"{path.name} ...", flush=True)
        try:
            print(f"{path.name}: {execute(path):.0f} s", flush=True)
        except CellExecutionError as e:
            failed.append(path.name)
            print(f"{path.name}: FAILED, not written back\n{str(e)[-2000:]}", flush=True)
    if failed:
        print(f"failed: {', '.join(failed)}", file=sys.stderr)
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
