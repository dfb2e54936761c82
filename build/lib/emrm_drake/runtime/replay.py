"""Meshcat (Drake's built-in) recorded to a self-contained HTML replay, headless.

The server listens on localhost only; Drake picks the first free port from 7000, so two
runs at once do not collide. No browser is needed: `StaticHtml()` inlines the scene, the
recorded animation and meshcat's JavaScript into one file.
"""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np
from pydrake.geometry import (Meshcat, MeshcatParams, MeshcatVisualizer,
                              MeshcatVisualizerParams, Rgba, Role)

from emrm_drake.runtime.files import write_text
from emrm_drake.runtime.simulation import advance

LOCAL_HOST = "127.0.0.1"  # the Meshcat server listens on loopback only

# Drake's default camera shows a 0.4 m arm as a speck.
CAMERA_POSITION = (0.45, -0.45, 0.42)
CAMERA_TARGET = (0.0, 0.0, 0.22)


def make_meshcat(*, quiet: bool = True) -> Meshcat:
    """A Meshcat server on 127.0.0.1 only. `quiet` drops Drake's INFO line
    "Meshcat listening for connections at ...": a run that only records a static replay
    has nothing to connect to; a live viewer passes quiet=False (or prints web_url())."""
    logger = logging.getLogger("drake")
    level = logger.level
    if quiet:
        logger.setLevel(max(level, logging.WARNING))
    try:
        return Meshcat(MeshcatParams(host=LOCAL_HOST, show_stats_plot=False))
    finally:
        logger.setLevel(level)


def add_visualizer(builder, scene_graph, meshcat: Meshcat,
                   publish_period: float = 1 / 30) -> MeshcatVisualizer:
    params = MeshcatVisualizerParams(role=Role.kIllustration, publish_period=publish_period)
    return MeshcatVisualizer.AddToBuilder(builder, scene_graph, meshcat, params)


def draw_path(meshcat: Meshcat, name: str, points: np.ndarray,
              rgba: Rgba = Rgba(0.1, 0.6, 0.1, 1.0), line_width: float = 2.0) -> None:
    """A polyline through `points` (k, 3) in metres, e.g. the planned end-effector path."""
    meshcat.SetLine(f"/paths/{name}", np.asarray(points, dtype=float).T, line_width, rgba)


def record_replay(simulator, visualizer: MeshcatVisualizer, meshcat: Meshcat,
                  duration: float, path: str | Path | None, *, progress: bool = False,
                  camera_position=CAMERA_POSITION, camera_target=CAMERA_TARGET,
                  on_chunk=None) -> Path | None:
    """Advance `simulator` by `duration` s while recording, then write the replay.

    The file appears only when complete (temp file + rename): an exception during the
    simulation leaves no replay behind. `on_chunk(t)` is called after each advance
    (e.g. for a progress display); `progress=True` shows a tqdm bar on stderr. With
    `path=None` the recording is published but not written (add lines, then
    `write_replay`).
    """
    visualizer.StartRecording(set_transforms_while_recording=False)
    try:
        advance(simulator, duration, progress=progress, on_chunk=on_chunk)
    finally:
        visualizer.StopRecording()
    visualizer.PublishRecording()
    meshcat.SetCameraPose(np.asarray(camera_position, float), np.asarray(camera_target, float))
    return None if path is None else write_replay(meshcat, path)


def write_replay(meshcat: Meshcat, path: str | Path) -> Path:
    """The self-contained replay of everything `meshcat` holds, written atomically."""
    return write_text(path, meshcat.StaticHtml())


def embedded_commands(html: str) -> list[bytes]:
    """The msgpack meshcat commands a StaticHtml replay carries (for checks and tests)."""
    import base64
    import re

    return [base64.b64decode(m) for m in
            re.findall(r'fetch\("data:application/octet-binary;base64,([A-Za-z0-9+/=]+)"\)', html)]


def screenshot(html_path: str | Path, png_path: str | Path, *, browser: str = "chromium",
               size=(1000, 800), wait_ms: int = 6000) -> Path:
    """Render a replay in headless Chromium (software GL) to a PNG: the check that a
    replay really shows the arm. Needs Debian's `chromium` package."""
    import shutil
    import subprocess
    import tempfile

    exe = shutil.which(browser)
    if exe is None:
        raise FileNotFoundError(f"{browser} not found: install it (apt-get install chromium)")
    png_path = Path(png_path)
    png_path.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory() as profile:
        cmd = [exe, "--headless", "--no-sandbox", "--use-gl=swiftshader",
               "--enable-unsafe-swiftshader", "--disable-background-networking",
               "--disable-component-update", "--disable-sync", "--no-first-run",
               "--disable-quic", f"--user-data-dir={profile}",
               f"--window-size={size[0]},{size[1]}", f"--virtual-time-budget={wait_ms}",
               f"--screenshot={png_path}", Path(html_path).resolve().as_uri()]
        subprocess.run(cmd, check=True, capture_output=True, timeout=180)
    return png_path
