"""`emrm live`: command the simulated arm from Meshcat's sliders, in real time."""

from __future__ import annotations

import sys
from pathlib import Path

from emrm_drake.cli.args import UsageError, check_out_dir, int_in_range
from emrm_drake.runtime.replay import LOCAL_HOST
from emrm_drake.experiments.scenario import ScenarioError, load_scenario, scenario_path
from emrm_drake.systems.controllers import controller_names




def terminal_line(text: str, final: bool = False, stream=None) -> None:
    """One live line on a terminal (rewritten in place); elsewhere, only final lines."""
    stream = stream or sys.stderr
    if stream.isatty():
        stream.write("\r\x1b[2K" + text + ("\n" if final else ""))
        stream.flush()
    elif final:
        print(text, file=stream, flush=True)


def _live(args) -> int:
    from pydrake.geometry import Meshcat, MeshcatParams

    from emrm_drake.experiments.live import LiveSession

    try:
        scenario = load_scenario(scenario_path(args.scenario))
    except ScenarioError as e:
        raise UsageError(f"{args.scenario}: {e}") from None
    if scenario.joint_sine is not None:
        raise UsageError(f"{args.scenario}: a joint_sine benchmark has no goal to command")
    out = args.out if args.out is not None else Path("runs") / f"{scenario.name}-live"
    check_out_dir(out)
    try:
        meshcat = Meshcat(MeshcatParams(host=args.host, port=args.port, show_stats_plot=False))
    except RuntimeError as e:
        raise UsageError(f"--port {args.port}: Meshcat could not listen there ({e})") from None
    try:
        session = LiveSession(scenario, meshcat, out, controller=args.controller,
                              print_line=terminal_line)
    except ScenarioError as e:
        raise UsageError(f"{args.scenario}: {e}") from None
    try:  # Ctrl-C from here on is the way to stop, not an interruption
        print(f"emrm live: {scenario.name} with {session.scenario.controller}; open "
              f"{meshcat.web_url()} (goal sliders; Stop, Reset, Record buttons; Ctrl-C "
              f"stops). Record writes {out}/replay.html, metrics.json and log.npz",
              file=sys.stderr, flush=True)
        session.run()
    except KeyboardInterrupt:
        terminal_line(session.readout(), True)
    return 0


def register(sub) -> None:
    p = sub.add_parser("live", help="command the arm in real time from Meshcat's sliders")
    p.add_argument("scenario", help="a scenario YAML file, or the name of a committed one; "
                                    "its goal (first task) is where the sliders start")
    p.add_argument("--controller", choices=controller_names(), default=None,
                   help="the controller (default: the scenario's)")
    p.add_argument("--port", type=int_in_range(1024, 65535), default=None, metavar="P",
                   help="Meshcat's port (default: the first free one from 7000)")
    p.add_argument("--host", default=LOCAL_HOST, metavar="ADDR",
                   help="the address Meshcat listens on (default 127.0.0.1, this machine "
                        "only; 0.0.0.0 serves every network the machine is on)")
    p.add_argument("--out", type=Path, default=None, metavar="DIR",
                   help="where Record writes replay.html, metrics.json and log.npz, replaced "
                        "whole (default runs/<scenario name>-live)")
    p.set_defaults(run=_live)
