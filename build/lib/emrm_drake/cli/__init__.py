"""The `emrm` command line: `main` is the entry point (`emrm`, `python -m emrm_drake`)."""

from emrm_drake.cli.main import main

__all__ = ["main"]
