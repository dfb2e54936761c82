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

from emrm_drake.runtime.drake_log import drake_log_level
from emrm_drake.runtime.files import write_text
from emrm_drake.runtime.simulation import advance

LOCAL_HOST = "127.0.0.1"  # the Meshcat server listens on loopback only

# Drake's default camera shows a 0.4 m arm as a speck; this view frames the whole arm.
CAMERA_POSITION = (0.45, -0.45, 0.42)
CAMERA_TARGET = (0.0, 0.0, 0.22)
CAMERA_FOV_DEG = 75.0  # meshcat's default vertical field of view
REPLAY_REPETITIONS = 1000  # the recording loops (as good as forever)


def make_meshcat(*, quiet: bool = True) -> Meshcat:
    """A Meshcat server on 127.0.0.1 only. `quiet` drops Drake's INFO line
    "Meshcat listening for connections at ...": a run that only records a static replay
    has nothing to connect to; a live viewer passes quiet=False (or prints web_url())."""
    with drake_log_level(logging.WARNING if quiet else logging.NOTSET):
        return Meshcat(MeshcatParams(host=LOCAL_HOST, show_stats_plot=False))


def add_visualizer(builder, scene_graph, meshcat: Meshcat,
                   publish_period: float = 1 / 30) -> MeshcatVisualizer:
    params = MeshcatVisualizerParams(role=Role.kIllustration, publish_period=publish_period)
    return MeshcatVisualizer.AddToBuilder(builder, scene_graph, meshcat, params)


def _tube(points: np.ndarray, radius: float, sides: int = 8):
    """Vertices (3, k sides) and faces of a tube of `radius` along `points` (k, 3)."""
    p = np.asarray(points, dtype=float)
    tangent = np.gradient(p, axis=0)
    tangent /= np.maximum(np.linalg.norm(tangent, axis=1, keepdims=True), 1e-12)
    helper = np.where(np.abs(tangent[:, 2:3]) < 0.9, [[0.0, 0.0, 1.0]], [[1.0, 0.0, 0.0]])
    n1 = np.cross(tangent, helper)
    n1 /= np.linalg.norm(n1, axis=1, keepdims=True)
    n2 = np.cross(tangent, n1)
    angles = 2 * np.pi * np.arange(sides) / sides
    ring = (np.cos(angles)[None, :, None] * n1[:, None] + np.sin(angles)[None, :, None]
            * n2[:, None])
    vertices = (p[:, None] + radius * ring).reshape(-1, 3)
    faces = []
    for i in range(len(p) - 1):
        for j in range(sides):
            a, b = i * sides + j, i * sides + (j + 1) % sides
            c, d = a + sides, b + sides
            faces += [(a, b, d), (a, d, c)]
    return vertices.T, np.array(faces, dtype=np.int32).T


def draw_path(meshcat: Meshcat, name: str, points: np.ndarray,
              rgba: Rgba = Rgba(0.1, 0.6, 0.1, 1.0), radius: float = 0.0006,
              max_samples: int = 400) -> None:
    """A tube of `radius` (m) through `points` (k, 3) in metres, e.g. the planned path:
    WebGL draws lines one pixel wide whatever their width, a tube is seen at any zoom."""
    p = np.asarray(points, dtype=float)
    keep = np.unique(np.linspace(0, len(p) - 1, min(len(p), max_samples)).round().astype(int))
    p = p[keep]
    p = p[np.r_[True, np.linalg.norm(np.diff(p, axis=0), axis=1) > 1e-9]]  # no zero steps
    if len(p) < 2:
        return
    vertices, faces = _tube(p, radius)
    meshcat.SetTriangleMesh(f"/paths/{name}", vertices, faces, rgba)


def frame_camera(meshcat: Meshcat, points, *, away_from=(0.0, 0.0), elevation_deg=35.0,
                 margin: float = 1.7) -> tuple[np.ndarray, np.ndarray]:
    """Point the camera at the bounding sphere of `points` (k, 3) so they fill the view,
    from the side: perpendicular to their main horizontal extent, on the side away from
    `away_from` (the arm's axis, x y) so that what lies between is not behind the arm.
    Returns (camera position, target)."""
    p = np.asarray(points, dtype=float).reshape(-1, 3)
    lo, hi = p.min(axis=0), p.max(axis=0)
    target = 0.5 * (lo + hi)
    radius = max(0.5 * float(np.linalg.norm(hi - lo)), 0.02)
    horizontal = (p - p.mean(axis=0))[:, :2]
    spread = np.linalg.svd(horizontal, full_matrices=False)[2][0] if len(p) > 1 else [1, 0]
    side = np.array([-spread[1], spread[0]])
    offset = target[:2] - np.asarray(away_from, float)
    if side @ offset < 0:
        side = -side
    e = np.radians(elevation_deg)
    direction = np.array([side[0] * np.cos(e), side[1] * np.cos(e), np.sin(e)])
    distance = margin * radius / np.tan(np.radians(CAMERA_FOV_DEG) / 2)
    camera = target + distance * direction
    meshcat.SetCameraPose(camera, target)
    return camera, target


def record_replay(simulator, visualizer: MeshcatVisualizer, meshcat: Meshcat,
                  duration: float, path: str | Path | None, *, progress=False,
                  camera_position=CAMERA_POSITION, camera_target=CAMERA_TARGET,
                  on_chunk=None) -> Path | None:
    """Advance `simulator` by `duration` s while recording, then write the replay.

    The file appears only when complete (temp file + rename): an exception during the
    simulation leaves no replay behind. `on_chunk(t)` is called after each advance
    (e.g. for a progress display); `progress=True` shows a tqdm bar on stderr. With
    `path=None` the recording is published but not written (add paths, frame the camera,
    then `write_replay`). The recording loops, from t = 0.
    """
    visualizer.StartRecording(set_transforms_while_recording=False)
    try:
        advance(simulator, duration, progress=progress, on_chunk=on_chunk)
    finally:
        visualizer.StopRecording()
    animation = visualizer.get_mutable_recording()
    animation.set_loop_mode(animation.LoopMode.kLoopRepeat)
    animation.set_repetitions(REPLAY_REPETITIONS)
    animation.set_autoplay(True)
    visualizer.PublishRecording()
    meshcat.SetProperty("/Axes", "visible", False)  # its lines would go unexplained
    meshcat.SetCameraPose(np.asarray(camera_position, float), np.asarray(camera_target, float))
    return None if path is None else write_replay(meshcat, path)


def write_replay(meshcat: Meshcat, path: str | Path, title: str = "", caption: str = "") -> Path:
    """The self-contained replay of everything `meshcat` holds, written atomically; `title`
    names the page, `caption` (plain text) is shown over the scene's top left corner."""
    import html as html_lib

    page = meshcat.StaticHtml()
    if title:
        page = _retitle(page, html_lib.escape(title))
    if caption:
        box = ('<div style="position:fixed;left:8px;top:8px;max-width:46%;padding:6px 8px;'
               'background:rgba(255,255,255,0.85);font:13px sans-serif;color:#222;'
               'border-radius:4px;z-index:10">' + html_lib.escape(caption).replace("\n", "<br>")
               + "</div>")
        page = page.replace("</body>", box + "</body>", 1) if "</body>" in page else page + box
    return write_text(path, page)


def _retitle(page: str, title: str) -> str:
    import re

    if re.search(r"<title>.*?</title>", page, flags=re.S):
        return re.sub(r"<title>.*?</title>", f"<title>{title}</title>", page, count=1, flags=re.S)
    return page.replace("<head>", f"<head><title>{title}</title>", 1)


def embedded_commands(html: str) -> list[bytes]:
    """The msgpack meshcat commands a StaticHtml replay carries (for checks and tests)."""
    import base64
    import re

    return [base64.b64decode(m) for m in
            re.findall(r'fetch\("data:application/octet-binary;base64,([A-Za-z0-9+/=]+)"\)', html)]


SCREENSHOT_TIME_LIMIT = 60.0  # s of wall time for one screenshot, Chromium's start included


def screenshot(html_path: str | Path, png_path: str | Path, *, browser: str = "chromium",
               size=(1280, 800), wait_ms: int = 4000) -> Path:
    """Render a replay in headless Chromium (software GL) to a PNG: the check that a
    replay really shows what it should. Needs Debian's `chromium` package.

    Budget: the page gets `wait_ms` of real time to load and draw (Chromium's --timeout;
    a virtual-time budget never ends on a page that animates), and the whole call at most
    SCREENSHOT_TIME_LIMIT s, after which Chromium is killed and TimeoutError raised."""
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
               f"--window-size={size[0]},{size[1]}", f"--timeout={int(wait_ms)}",
               f"--screenshot={png_path}", Path(html_path).resolve().as_uri()]
        try:
            subprocess.run(cmd, check=True, capture_output=True, timeout=SCREENSHOT_TIME_LIMIT)
        except subprocess.TimeoutExpired:
            raise TimeoutError(f"{browser} took more than {SCREENSHOT_TIME_LIMIT:g} s for "
                               f"{html_path}") from None
    if not png_path.is_file():
        raise RuntimeError(f"{browser} wrote no screenshot of {html_path}")
    return png_path


def show_replay(path: str | Path, height: int = 520, still: bool = True, page: bool = True):
    """In a notebook, the replay at `path` inline: the page itself in an iframe (Jupyter
    shows it, interactive, once the notebook is trusted; about 2.5 MB of the notebook,
    Meshcat's viewer included) and, where Chromium is installed, a still of its first
    frames (what a code host's notebook viewer shows)."""
    import html as html_lib
    import shutil
    import warnings

    from IPython.display import HTML, Image, display

    path = Path(path)
    if page:
        with warnings.catch_warnings():  # IPython suggests IFrame, which cannot take srcdoc
            warnings.simplefilter("ignore", UserWarning)
            display(HTML(f'<iframe srcdoc="{html_lib.escape(path.read_text(), quote=True)}" '
                         f'width="100%" height="{int(height)}" '
                         'style="border:1px solid #ccc"></iframe>'))
    if still and shutil.which("chromium"):
        try:
            display(Image(filename=str(screenshot(path, path.with_suffix(".png"),
                                                  size=(960, 600)))))
        except (TimeoutError, RuntimeError, OSError) as e:
            print(f"no still of the replay: {e}")


def live_meshcat(interactive: bool):
    """A Meshcat server for a notebook run by a person (its URL printed), or None when the
    notebook is executed unattended (make notebooks, the tests): nobody would look."""
    if not interactive:
        return None
    meshcat = make_meshcat(quiet=False)
    print(f"Meshcat: {meshcat.web_url()} (open it to watch the arm)")
    return meshcat
