"""``lwa4-avoid gallery``: the paper's scenes recorded for playback, as a static site.

For each scene of :data:`GALLERY_SCENES` (section 6.1, section 6.2, an obstacle approaching
the forearm, feeding) and each method other than the escape velocity, the server's own
stepping core (:class:`app.core.simcore.SimCore`) runs that method on the main arm and the
escape velocity on the translucent ghost arm (compare mode turned around), and the page's own
scene (:class:`app.scene.SceneView`, on a viser server no browser connects to) is recorded
with viser's scene serializer at :data:`FPS` frames per simulated second into a ``.viser``
file. Simulated time, not wall time: a recording plays at real speed whatever the machine.

The site (``static/`` by default, ``--out DIR`` otherwise)::

    index.html            the recordings, per scene, with their key numbers (read from each run)
    gallery.json          the same numbers, machine-readable
    viewer/index.html     viser's playback client (the single-file build shipped in its wheel)
    viewer/recordings/    one .viser file per scene and method

``python -m http.server -d static`` (or any static file host) serves it; each link opens
``viewer/?playbackPath=recordings/<file>.viser`` (with the page's camera as viser's
``initialCamera*`` URL parameters). Baselines use the page's gain rule (equal
escape speed at ``d_ref``), every run the scene's settings and the page's defaults.
"""

from __future__ import annotations

import argparse
import html
import json
import math
import shutil
import time
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

FPS = 20.0
"""Frames per simulated second of a recording (its file size grows with it)."""
INFLUENCE = 0.3
"""Pairs closer than this are drawn [m] (the page's default)."""
GHOST = "escape-velocity"
"""What the ghost arm runs in every recording."""


@dataclass(frozen=True)
class GalleryScene:
    """One scene of the gallery.

    Attributes:
        name: Key (file names, ``--scenes``).
        title: Heading on the index page.
        duration: Simulated time recorded [s].
    """

    name: str
    title: str
    duration: float


GALLERY_SCENES = (
    GalleryScene("paper-6.1", "Section 6.1's two point obstacles, the tip held (the full arm, as on the page)", 4.0),
    GalleryScene("paper-6.2", "Section 6.2: one point obstacle beside the paper's 0.40 m line", 7.0),
    GalleryScene("moving-obstacle", "A point obstacle comes at the forearm at 0.2 m/s, the tip held", 4.0),
    GalleryScene("feeding", "Feeding: the spoon from the plate to a seated patient's mouth, the head moving", 8.0),
)
"""The recorded scenes, in the index page's order."""


def scene_of(name: str) -> Any:
    """The :class:`app.core.scenes.Scene` of a gallery scene.

    ``moving-obstacle`` is the approach run of ``lwa4-avoid run moving-obstacle``: a point
    obstacle from (0.276, 0.30, 0.677) m along -y at 0.2 m/s from t = 0.5 s until it stops on
    the forearm's axis at q0, the tip held (:mod:`app.experiments.moving`).
    """
    from app.core.scenes import SCENES, Obstacle, Scene
    from app.experiments.specs import APPROACH_END, APPROACH_SPEED, APPROACH_START
    from robot.motion import ConstantApproach

    if name == "moving-obstacle":
        motion = ConstantApproach(APPROACH_START, APPROACH_END, APPROACH_SPEED, 0.5)
        return Scene("moving obstacle", (Obstacle(APPROACH_START, 0.0, motion=motion),), "hold")
    return SCENES[name]


def record(scene: GalleryScene, method: str, seconds: float, path: Path, geometry: str = "fitted") -> dict[str, Any]:
    """Record ``method`` (main arm) beside the escape velocity (ghost) on ``scene``.

    Args:
        scene: The gallery scene.
        method: The main arm's method.
        seconds: Simulated time [s].
        path: The ``.viser`` file written.
        geometry: The arm's collision geometry.

    Returns:
        The run's key numbers (the core's summary of both arms) and the file's size.
    """
    import viser

    from app.core.settings import Settings
    from app.core.simcore import SimCore
    from app.scene import SceneView
    from app.sessions import scene_settings
    from app.sim_thread import Status, publish
    from robot import model as robot_model
    from robot.errors import SimulationDiverged

    sc = scene_of(scene.name)
    settings = replace(scene_settings(Settings(), sc), method=method, compare=GHOST)
    robot = robot_model.load(geometry=geometry, tool=sc.setup.tool)
    core = SimCore(robot, settings, sc.obstacles, setup=sc.setup)
    server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    t0 = time.perf_counter()
    failure: str | None = None
    try:
        view = SceneView(server, robot, lambda *_: None, lambda *_: None)
        view.set_props(sc.setup.props)
        uids = list(range(1, len(sc.obstacles) + 1))
        view.sync_obstacles(list(zip(uids, sc.obstacles, strict=True)))
        serializer = server.get_scene_serializer()
        dt = core.main.params.dt
        per_frame = max(round(1.0 / (FPS * dt)), 1)
        status = Status(running=True)
        for _ in range(math.ceil(seconds * FPS)):
            try:
                core.run_steps(per_frame)
            except SimulationDiverged as exc:
                failure = str(exc)
                break
            view.update(publish(core, status), uids, show_capsules=False, influence=INFLUENCE)
            serializer.insert_sleep(per_frame * dt)
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_bytes(serializer.serialize())
    finally:
        server.stop()
    summary = core.summary(time.perf_counter() - t0)
    return {
        "scene": scene.name,
        "method": method,
        "ghost": GHOST,
        "file": path.name,
        "bytes": path.stat().st_size,
        "failure": failure,
        **{k: summary.get(k) for k in KEYS},
    }


KEYS = (
    "sim_time_s",
    "min_clearance_mm",
    "ghost_min_clearance_mm",
    "max_tracking_error_mm",
    "ghost_max_tracking_error_mm",
    "collisions",
    "ghost_collisions",
    "self_collisions",
    "max_torque_step_Nm",
    "wall_s",
)
"""The summary fields each recording keeps (the core's names; distances in mm)."""


def build(
    out: Path,
    scenes: tuple[str, ...] | None = None,
    methods: tuple[str, ...] | None = None,
    seconds: float | None = None,
) -> list[dict[str, Any]]:
    """Record the gallery into ``out`` and write its pages; returns one row per recording.

    Args:
        out: The site's folder (created; its ``viewer/recordings`` are replaced).
        scenes: Gallery scene names (default: all).
        methods: Main-arm methods (default: every method but the escape velocity).
        seconds: Simulated time of every recording [s] (default: each scene's own).
    """
    from app.sessions import VISER_CLIENT
    from robot.errors import InvalidParameter
    from robot.objectives import METHODS

    known = {s.name: s for s in GALLERY_SCENES}
    chosen = [known[n] for n in scenes] if scenes else list(GALLERY_SCENES)
    bad = [m for m in methods or () if m not in METHODS or m == GHOST]
    if bad:
        raise InvalidParameter(f"--methods: {bad} not among {[m for m in METHODS if m != GHOST]}")
    if seconds is not None and not (math.isfinite(seconds) and seconds > 0):
        raise InvalidParameter(f"--seconds must be a positive number of simulated seconds, got {seconds}")
    mains = methods or tuple(m for m in METHODS if m != GHOST)
    viewer = out / "viewer"
    recordings = viewer / "recordings"
    if recordings.exists():
        shutil.rmtree(recordings)
    recordings.mkdir(parents=True)
    shutil.copyfile(VISER_CLIENT, viewer / "index.html")
    rows = []
    for sc in chosen:
        for m in mains:
            row = record(sc, m, seconds or sc.duration, recordings / f"{sc.name}--{m}.viser")
            print(json.dumps(row), flush=True)
            rows.append(row)
    (out / "gallery.json").write_text(json.dumps({"fps": FPS, "ghost": GHOST, "recordings": rows}, indent=1) + "\n")
    (out / "index.html").write_text(index_page(rows, chosen))
    return rows


def player_link(file: str, scene: str) -> str:
    """The viewer's URL of a recording, with the page's camera for the scene (viser's URL parameters)."""
    from app.sessions import CAMERAS

    position, look_at = CAMERAS.get(scene, CAMERAS["default"])

    def vec(v: tuple[float, float, float]) -> str:
        return ",".join(f"{x:g}" for x in v)

    return (
        f"viewer/?playbackPath=recordings/{file}&initialCameraPosition={vec(position)}"
        f"&initialCameraLookAt={vec(look_at)}&initialCameraUp=0,0,1"
    )


def _mm(v: float | None) -> str:
    return "—" if v is None else f"{v:.1f}"


def index_page(rows: list[dict[str, Any]], scenes: list[GalleryScene]) -> str:
    """The site's index: per scene, a table of its recordings with their key numbers."""
    parts = [
        "<!doctype html>",
        '<html lang="en"><head><meta charset="utf-8"><title>lwa4-avoid gallery</title>',
        "<style>body{font-family:sans-serif;max-width:60em;margin:2em auto;padding:0 1em}"
        "table{border-collapse:collapse;margin-bottom:2em}td,th{border:1px solid #bbb;padding:.3em .6em;"
        "text-align:right}td:first-child,th:first-child{text-align:left}</style></head><body>",
        "<h1>lwa4-avoid: recorded scenes</h1>",
        "<p>Each recording runs one method on the arm and the escape velocity on the translucent blue "
        "ghost arm, on the same task and obstacles, with the interactive page's settings (baselines at "
        "equal escape speed at d_ref). It plays in the browser without a server (viser's playback client). "
        "Clearances and tracking errors in mm, each arm's worst over the run (ghost in brackets); "
        "made by <code>lwa4-avoid gallery</code>.</p>",
    ]
    for sc in scenes:
        parts.append(f"<h2>{html.escape(sc.title)}</h2>")
        parts.append(
            "<table><tr><th>method (ghost: escape velocity)</th><th>min clearance</th>"
            "<th>max tracking error</th><th>collisions</th><th>simulated s</th><th></th></tr>"
        )
        for r in (r for r in rows if r["scene"] == sc.name):
            link = player_link(r["file"], sc.name)
            note = f" (stopped: {html.escape(r['failure'])})" if r["failure"] else ""
            parts.append(
                f"<tr><td>{html.escape(r['method'])}{note}</td>"
                f"<td>{_mm(r['min_clearance_mm'])} ({_mm(r['ghost_min_clearance_mm'])})</td>"
                f"<td>{_mm(r['max_tracking_error_mm'])} ({_mm(r['ghost_max_tracking_error_mm'])})</td>"
                f"<td>{r['collisions']} ({r['ghost_collisions']})</td><td>{r['sim_time_s']:.1f}</td>"
                f'<td><a href="{html.escape(link)}">play</a></td></tr>'
            )
        parts.append("</table>")
    parts.append("</body></html>")
    return "\n".join(parts) + "\n"


# ---------------------------------------------------------------------------- CLI
def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``lwa4-avoid gallery`` (light: nothing heavy is imported here)."""
    parser.add_argument("--out", default="static", help="the site's folder (default static/)")
    parser.add_argument(
        "--scenes", nargs="*", choices=[s.name for s in GALLERY_SCENES], default=None, help="default: all"
    )
    parser.add_argument("--methods", nargs="*", default=None, help="main-arm methods (default: all but the ghost's)")
    parser.add_argument("--seconds", type=float, default=None, help="simulated time of every recording [s]")


def main(args: argparse.Namespace) -> int:
    rows = build(Path(args.out), tuple(args.scenes or ()), tuple(args.methods or ()), args.seconds)
    size = sum(r["bytes"] for r in rows)
    print(f"gallery: {len(rows)} recordings ({size / 1e6:.1f} MB) in {args.out}/; open {args.out}/index.html")
    return 0
