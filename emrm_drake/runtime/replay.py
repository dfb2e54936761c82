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


def _camera_basis(direction) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(forward, right, up) of a camera looking along -`direction` with +z up."""
    forward = -np.asarray(direction, float) / np.linalg.norm(direction)
    right = np.cross(forward, [0.0, 0.0, 1.0])
    right /= np.linalg.norm(right)
    return forward, right, np.cross(right, forward)


def view_extent(camera, target, points) -> np.ndarray:
    """Where `points` (k, 3) lie in the view of a camera at `camera` looking at `target`
    with +z up: (k, 3) of (right, up) as tangents of the angle off the view axis, and the
    depth along it (m). A point is in view when depth > 0 and |up| <= tan(fov / 2),
    |right| <= aspect tan(fov / 2)."""
    camera = np.asarray(camera, float)
    forward, right, up = _camera_basis(camera - np.asarray(target, float))
    rel = np.asarray(points, float).reshape(-1, 3) - camera
    depth = rel @ forward
    return np.column_stack([rel @ right / depth, rel @ up / depth, depth])


def frame_camera(meshcat: Meshcat, points, *, away_from=(0.0, 0.0), elevation_deg=35.0,
                 margin: float = 1.15, aspect: float = 1.0,
                 clear_top: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """Point the camera so that all of `points` (k, 3) are in view, filling it: from the
    side, perpendicular to their main horizontal extent, on the side away from `away_from`
    (the arm's axis, x y) so that what lies between is not behind the arm, `elevation_deg`
    above the horizon; at the least distance at which every point is inside Meshcat's
    field of view (CAMERA_FOV_DEG vertical; horizontal for a window `aspect` wide per unit
    height, 1 by default: any landscape window) shrunk by `margin`, less the top
    `clear_top` of the view's height (kept clear for a caption), and centred in what is
    left. Returns (camera position, target)."""
    p = np.asarray(points, dtype=float).reshape(-1, 3)
    lo, hi = p.min(axis=0), p.max(axis=0)
    target = 0.5 * (lo + hi)
    horizontal = (p - p.mean(axis=0))[:, :2]
    spread = np.linalg.svd(horizontal, full_matrices=False)[2][0] if len(p) > 1 else [1, 0]
    side = np.array([-spread[1], spread[0]])
    offset = target[:2] - np.asarray(away_from, float)
    if side @ offset < 0:
        side = -side
    e = np.radians(elevation_deg)
    direction = np.array([side[0] * np.cos(e), side[1] * np.cos(e), np.sin(e)])
    forward, right, up = _camera_basis(direction)
    half = np.tan(np.radians(CAMERA_FOV_DEG) / 2)
    # the window the points may use, as tangents (right, up) off the view axis
    low = np.array([-aspect * half, -half]) / margin
    high = np.array([aspect * half, half * (1.0 - 2.0 * clear_top)]) / margin
    size = max(float(np.linalg.norm(hi - lo)), 0.02)

    def distance(target):  # the least D with low <= x / (D + a) <= high, a the depth past target
        rel = p - target
        a = rel @ forward
        x = np.column_stack([rel @ right, rel @ up])
        need = np.maximum(x / high, x / low) - a[:, None]
        return max(float(need.max()), float(np.max(-a)) + 0.05 * size)

    for _ in range(40):  # centre the points' angular extent in the window, damped: the
        d = distance(target)  # distance changes with the pan and near points move most
        view = view_extent(target + d * direction, target, p)[:, :2]
        shift = 0.5 * (view.min(axis=0) + view.max(axis=0)) - 0.5 * (low + high)
        if np.abs(shift).max() < 1e-4:
            break
        target = target + 0.5 * d * (shift[0] * right + shift[1] * up)
    camera = target + distance(target) * direction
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


_TIME_READOUT = """<div id="emrm-time" style="position:fixed;left:8px;bottom:8px;padding:4px 8px;\
background:rgba(255,255,255,0.85);font:13px monospace;color:#222;border-radius:4px;z-index:10;\
display:none"></div>
<script>
(function () {  // the simulated time: the recording's clock (1 s of it per simulated second)
  var box = document.getElementById("emrm-time");
  function tick() {
    var a = (typeof viewer !== "undefined") ? viewer.animator : null;
    if (a && a.duration > 0) {
      box.style.display = "block";
      box.textContent = "simulated time t = " + a.time.toFixed(2) + " s of "
        + a.duration.toFixed(2) + " s";
    }
    requestAnimationFrame(tick);
  }
  requestAnimationFrame(tick);
})();
</script>"""


def write_replay(meshcat: Meshcat, path: str | Path, title: str = "", caption: str = "",
                 time_readout: bool = True) -> Path:
    """The self-contained replay of everything `meshcat` holds, written atomically; `title`
    names the page, `caption` (plain text) is shown over the scene's top left corner and,
    with `time_readout`, the recording's simulated time (read from Meshcat's animation
    clock, which the recording runs at one second per simulated second, from t = 0) over
    its bottom left one, wherever the animation is played, paused or scrubbed to."""
    import html as html_lib

    page = meshcat.StaticHtml()
    if title:
        page = _retitle(page, html_lib.escape(title))
    extra = ""
    if caption:
        extra += ('<div style="position:fixed;left:8px;top:8px;max-width:46%;padding:6px 8px;'
                  'background:rgba(255,255,255,0.85);font:13px sans-serif;color:#222;'
                  'border-radius:4px;z-index:10">'
                  + html_lib.escape(caption).replace("\n", "<br>") + "</div>")
    if time_readout:
        extra += _TIME_READOUT
    if extra:
        page = page.replace("</body>", extra + "</body>", 1) if "</body>" in page else page + extra
    return write_text(path, page)


def _retitle(page: str, title: str) -> str:
    import re

    if re.search(r"<title>.*?</title>", page, flags=re.S):
        return re.sub(r"<title>.*?</title>", f"<title>{title}</title>", page, count=1, flags=re.S)
    return page.replace("<head>", f"<head><title>{title}</title>", 1)


# how a StaticHtml replay carries each msgpack meshcat command
_EMBEDDED_COMMAND = r'fetch\("data:application/octet-binary;base64,([A-Za-z0-9+/=]+)"\)'


def embedded_commands(html: str) -> list[bytes]:
    """The msgpack meshcat commands a StaticHtml replay carries (for checks and tests)."""
    import base64
    import re

    return [base64.b64decode(m) for m in re.findall(_EMBEDDED_COMMAND, html)]


def replay_camera(html: str) -> tuple[np.ndarray, np.ndarray]:
    """The camera a StaticHtml replay opens with, (position, target) in the world (m): the
    last camera commands it carries, from Meshcat's y-up frame back to Drake's z-up."""
    import msgpack

    position = target = None
    for c in embedded_commands(html):
        m = msgpack.unpackb(c, raw=False, strict_map_key=False)
        if m.get("type") == "set_target":
            target = np.asarray(m["value"], float)
        elif (m.get("type") == "set_property" and m.get("property") == "position"
              and m.get("path") == "/Cameras/default/rotated/<object>"):
            position = np.asarray(m["value"], float)
    if position is None or target is None:
        raise ValueError("the replay sets no camera")
    y_up_to_z_up = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])
    return y_up_to_z_up @ position, y_up_to_z_up @ target


SCREENSHOT_TIME_LIMIT = 60.0  # s of wall time for one screenshot, Chromium's start included


def _run_headless(browser: str, html_path, *args: str, text: bool = False):
    """Headless Chromium (`browser`) on the page at `html_path` with `args`: software GL, a
    throw-away profile, no network of its own, at most SCREENSHOT_TIME_LIMIT s (then
    killed: TimeoutError). Returns the CompletedProcess."""
    import shutil
    import subprocess
    import tempfile

    exe = shutil.which(browser)
    if exe is None:
        raise FileNotFoundError(f"{browser} not found: install it (apt-get install chromium)")
    with tempfile.TemporaryDirectory() as profile:
        cmd = [exe, "--headless", "--no-sandbox", "--use-gl=swiftshader",
               "--enable-unsafe-swiftshader", "--disable-background-networking",
               "--disable-component-update", "--disable-sync", "--no-first-run",
               "--disable-quic", f"--user-data-dir={profile}", *args,
               Path(html_path).resolve().as_uri()]
        try:
            return subprocess.run(cmd, check=True, capture_output=True, text=text,
                                  timeout=SCREENSHOT_TIME_LIMIT)
        except subprocess.TimeoutExpired:
            raise TimeoutError(f"{browser} took more than {SCREENSHOT_TIME_LIMIT:g} s for "
                               f"{html_path}") from None


def screenshot(html_path: str | Path, png_path: str | Path, *, browser: str = "chromium",
               size=(1280, 800), wait_ms: int = 4000) -> Path:
    """Render a replay in headless Chromium (software GL) to a PNG: the check that a
    replay really shows what it should. Needs Debian's `chromium` package.

    Budget: the page gets `wait_ms` of real time to load and draw (Chromium's --timeout;
    a virtual-time budget never ends on a page that animates), and the whole call at most
    SCREENSHOT_TIME_LIMIT s, after which Chromium is killed and TimeoutError raised."""
    png_path = Path(png_path)
    png_path.parent.mkdir(parents=True, exist_ok=True)
    _run_headless(browser, html_path, f"--window-size={size[0]},{size[1]}",
                  f"--timeout={int(wait_ms)}", f"--screenshot={png_path}")
    if not png_path.is_file():
        raise RuntimeError(f"{browser} wrote no screenshot of {html_path}")
    return png_path


def rendered_dom(html_path: str | Path, *, browser: str = "chromium",
                 virtual_ms: int = 3000) -> str:
    """The replay's page as headless Chromium has it after `virtual_ms` of virtual time
    (its clocks, the animation's included, run on it: the page is as it would be that long
    after loading), serialised: what its scripts wrote, e.g. the time readout's text."""
    return _run_headless(browser, html_path, f"--virtual-time-budget={int(virtual_ms)}",
                         "--dump-dom", text=True).stdout


def paused(html: str) -> str:
    """The replay page with its animation loaded but not playing: it shows the scene as
    recorded at the start, the same picture at every render (a playing page is caught at
    whatever moment the browser got to, which differs from run to run). The page itself
    if msgpack, which reads Meshcat's commands, is not installed."""
    import base64
    import re

    try:
        import msgpack
    except ImportError:
        return html

    def pause(match):
        message = msgpack.unpackb(base64.b64decode(match.group(1)), raw=False,
                                  strict_map_key=False)
        if not (isinstance(message, dict) and message.get("type") == "set_animation"):
            return match.group(0)
        message["options"]["play"] = False
        data = base64.b64encode(msgpack.packb(message, use_bin_type=True)).decode()
        return f'fetch("data:application/octet-binary;base64,{data}")'

    return re.sub(_EMBEDDED_COMMAND, pause, html)


def show_replay(path: str | Path, height: int = 520, still: bool = True, page: bool = True):
    """In a notebook, the replay at `path` inline: the page itself in an iframe (Jupyter
    shows it, interactive, once the notebook is trusted; about 2.5 MB of the notebook,
    Meshcat's viewer included) and, where Chromium is installed, a still of its first
    frame (what a code host's notebook viewer shows; rendered from the `paused` page, so
    a stored notebook does not change when it is run again)."""
    import tempfile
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
            with tempfile.TemporaryDirectory() as tmp:
                page_path = Path(tmp) / "still.html"
                page_path.write_text(paused(path.read_text()))
                png = screenshot(page_path, path.with_suffix(".png"), size=(960, 600))
            display(Image(filename=str(png)))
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
