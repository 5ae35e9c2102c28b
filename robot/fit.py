"""Collision primitives fitted to the drawn LWA4: capsules and spheres around each link's visual meshes.

The fitting rule, for each URDF link (its light and dark visual meshes, in the link frame):

1. **Parts.** Each visual mesh is one convex part (a module cylinder, a joint housing, a
   flange, a base plate). A link's parts may be covered one primitive each or merged into
   one primitive; every grouping is tried and the one with the least total primitive volume
   kept (volumes summed, overlaps counted twice).
2. **Axis.** For a group of parts the candidate axes are the principal axes of inertia
   (through the centre of mass) of the group and of each part in it; for a solid of
   revolution one of them is its own axis. The candidate giving the least volume wins.
3. **Segment and radius.** Given the axis, the segment end points ``s0 <= s1`` are chosen
   within the vertices' extent along it to minimise the capsule volume
   ``pi r^2 (s1 - s0) + 4/3 pi r^3``, with the radius the least that covers every vertex of
   the group: ``r = max_v dist(v, segment)``. ``s0 = s1`` is a sphere, so a sphere is chosen
   where it is smaller. The search is a 1 mm grid refined to ``RESOLUTION``.
4. **Rounding.** Centre and half-length are rounded to ``RESOLUTION``; the radius is then
   recomputed for the rounded segment and rounded *up*, so every vertex stays inside.

Since every part is convex and all its vertices lie in a convex primitive, the whole drawn
part lies inside it: the union of a link's primitives covers its meshes exactly (up to the
float32 rounding of the STL files). ``python -m robot.meshes --report`` prints the fitted
primitives, the largest vertex excess, the volumes (meshes: exact union via manifold3d;
primitives: seeded Monte Carlo over their bounding box) and the self pairs;
``docs/GEOMETRY.md`` holds that output.
"""

from __future__ import annotations

import math
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
import trimesh
from scipy.spatial import ConvexHull, QhullError

FloatArray = npt.NDArray[np.float64]
LinkMeshes = Mapping[str, Sequence[tuple[str, trimesh.Trimesh]]]
"""``{link: [(part name, mesh in the link frame), ...]}``."""

RESOLUTION = 1e-5
"""Grid of the fitted centres, half-lengths and radii, and the finest step of the segment
end search [m]."""
COARSE_STEP = 1e-3
"""First grid of the segment end search [m]; each refinement divides the step by 10."""
MC_SAMPLES = 200_000
"""Monte Carlo points per link for the volume of the fitted primitives."""
MC_SEED = 0
"""Seed of the volume estimate."""


@dataclass(frozen=True)
class FittedPrimitive:
    """One fitted capsule (``half_length = 0``: a sphere) in its link's frame.

    Attributes:
        link: URDF link it belongs to.
        part: Name of the covered part(s), unique within the link (``module``, ``housing``,
            ``module+flange``, ...).
        centre: Centre in the link frame [m].
        axis: Unit axis in the link frame (largest component positive).
        half_length: Half the segment length [m].
        radius: Radius [m].
    """

    link: str
    part: str
    centre: tuple[float, float, float]
    axis: tuple[float, float, float]
    half_length: float
    radius: float

    @property
    def name(self) -> str:
        """``link.part``: the name self-collision pairs use."""
        return f"{self.link}.{self.part}"

    @property
    def is_sphere(self) -> bool:
        return self.half_length == 0.0

    def ends(self) -> tuple[FloatArray, FloatArray]:
        """Segment end points ``(a, b)``, each ``(3,)`` [m], link frame."""
        c, a = np.asarray(self.centre), np.asarray(self.axis)
        return c - self.half_length * a, c + self.half_length * a

    @property
    def volume(self) -> float:
        """Exact volume of this capsule alone [m^3]."""
        return math.pi * self.radius**2 * 2.0 * self.half_length + 4.0 / 3.0 * math.pi * self.radius**3


def segment_distance(points: FloatArray, a: FloatArray, b: FloatArray) -> FloatArray:
    """Distance of every point ``(n, 3)`` to the segment ``a``-``b`` [m], ``(n,)``."""
    ab = b - a
    L2 = float(ab @ ab)
    t = np.zeros(len(points)) if L2 == 0.0 else np.clip((points - a) @ ab / L2, 0.0, 1.0)
    return np.linalg.norm(points - (a + t[:, None] * ab), axis=1)


def excess(points: FloatArray, prims: Sequence[FittedPrimitive]) -> FloatArray:
    """Signed distance of every point ``(n, 3)`` to the union of ``prims`` [m]: > 0 outside."""
    d = [segment_distance(points, *p.ends()) - p.radius for p in prims]
    return np.min(np.stack(d), axis=0)


def _canonical(axis: FloatArray) -> FloatArray:
    """Unit axis with float noise removed and its largest component positive."""
    a = np.round(np.asarray(axis, dtype=float), 12)
    a /= np.linalg.norm(a)
    return (-a if a[int(np.argmax(np.abs(a)))] < 0.0 else a) + 0.0


def _principal_axes(mesh: trimesh.Trimesh) -> Iterator[tuple[FloatArray, FloatArray]]:
    """The three principal axes of inertia ``(point, axis)`` through the centre of mass."""
    centre = np.asarray(mesh.center_mass, dtype=float)
    for v in np.asarray(mesh.principal_inertia_vectors, dtype=float):
        yield centre, _canonical(v)


def _volumes(r: FloatArray, length: FloatArray) -> FloatArray:
    return math.pi * r**2 * length + 4.0 / 3.0 * math.pi * r**3


def _best_ends(t: FloatArray, rho2: FloatArray, s0s: FloatArray, s1s: FloatArray) -> tuple[float, float, float]:
    """Least-volume ``(volume, s0, s1)`` over the grid ``s0s x s1s`` with ``s0 <= s1``."""
    best = (math.inf, 0.0, 0.0)
    for s0 in s0s:
        s1 = s1s[s1s >= s0 - 1e-15]
        if len(s1) == 0:
            continue
        out = np.maximum(s0 - t, 0.0)[None, :] + np.maximum(t[None, :] - s1[:, None], 0.0)
        r = np.sqrt((rho2[None, :] + out**2).max(axis=1))
        vol = _volumes(r, s1 - s0)
        k = int(np.argmin(vol))
        if vol[k] < best[0]:
            best = (float(vol[k]), float(s0), float(s1[k]))
    return best


def _hull_indices(t: FloatArray, rho: FloatArray) -> npt.NDArray[np.intp]:
    """Indices of the vertices of the 2-D convex hull of the points ``(t, rho)``."""
    pts = np.column_stack([t, rho])
    try:
        return np.asarray(ConvexHull(pts).vertices)
    except QhullError:  # all points on a line: the extremes suffice
        return np.unique([np.argmin(t), np.argmax(t), np.argmin(rho), np.argmax(rho)])


def fit_on_axis(
    vertices: FloatArray, point: FloatArray, axis: FloatArray
) -> tuple[tuple[float, float, float], float, float]:
    """The least-volume capsule on the line ``point + s axis`` that covers ``vertices``.

    Returns:
        ``(centre (3,) [m], half_length [m], radius [m])``, rounded as the module docstring
        says (the radius up, after rounding the segment).
    """
    rel = vertices - point
    t = rel @ axis
    rho = np.sqrt(np.maximum((rel * rel).sum(axis=1) - t * t, 0.0))
    # dist^2 = rho^2 + (distance along the axis beyond the segment)^2 is convex in (t, rho):
    # its maximum over the vertices is reached on their (t, rho) convex hull.
    keep = _hull_indices(t, rho)
    t, rho2 = t[keep], rho[keep] ** 2
    lo, hi = float(t.min()), float(t.max())
    coarse = np.linspace(lo, hi, max(2, math.ceil((hi - lo) / COARSE_STEP) + 1))
    _, s0, s1 = _best_ends(t, rho2, coarse, coarse)
    step = float(coarse[1] - coarse[0])
    while step > RESOLUTION * (1 + 1e-9):
        step /= 10
        around = np.arange(-15, 16) * step
        _, s0, s1 = _best_ends(t, rho2, np.clip(s0 + around, lo, hi), np.clip(s1 + around, lo, hi))
    centre = np.round((point + axis * (s0 + s1) / 2) / RESOLUTION) * RESOLUTION
    centre = np.round(centre, 10) + 0.0
    half = round(round((s1 - s0) / 2 / RESOLUTION) * RESOLUTION, 10)
    a, b = centre - half * axis, centre + half * axis
    d_max = float(segment_distance(vertices, a, b).max())
    # rounded up to the grid (a radius already on it, up to 1e-11 m of float noise, stays)
    radius = round(math.ceil(d_max / RESOLUTION - 1e-6) * RESOLUTION, 10)
    return (float(centre[0]), float(centre[1]), float(centre[2])), half, radius


def fit_group(link: str, parts: Sequence[tuple[str, trimesh.Trimesh]]) -> FittedPrimitive:
    """One primitive around the parts ``[(name, mesh), ...]`` of ``link``: least volume over
    the candidate axes (principal axes of the group and of each part)."""
    meshes = [m for _, m in parts]
    group = meshes[0] if len(meshes) == 1 else trimesh.util.concatenate(meshes)
    vertices = np.vstack([np.asarray(m.vertices, dtype=float) for m in meshes])
    candidates = list(_principal_axes(group))
    if len(meshes) > 1:
        for m in meshes:
            candidates += list(_principal_axes(m))
    best: FittedPrimitive | None = None
    for point, axis in candidates:
        centre, half, radius = fit_on_axis(vertices, point, axis)
        prim = FittedPrimitive(link, "+".join(n for n, _ in parts), centre, tuple(map(float, axis)), half, radius)
        if best is None or prim.volume < best.volume - 1e-15:
            best = prim
    assert best is not None
    return best


def _partitions(items: list[int]) -> Iterator[list[list[int]]]:
    """Every set partition of ``items`` (blocks keep the items' order)."""
    if not items:
        yield []
        return
    first, rest = items[0], items[1:]
    for sub in _partitions(rest):
        yield [[first], *sub]
        for k in range(len(sub)):
            yield [*sub[:k], [first, *sub[k]], *sub[k + 1 :]]


def fit_link(link: str, parts: Sequence[tuple[str, trimesh.Trimesh]]) -> tuple[FittedPrimitive, ...]:
    """The link's primitives: the grouping of its parts with the least total volume."""
    best: tuple[FittedPrimitive, ...] = ()
    best_volume = math.inf
    for partition in _partitions(list(range(len(parts)))):
        prims = tuple(fit_group(link, [parts[i] for i in sorted(block)]) for block in sorted(partition))
        volume = sum(p.volume for p in prims)
        if volume < best_volume - 1e-15:
            best, best_volume = prims, volume
    return best


def fit_all(link_parts: LinkMeshes) -> dict[str, tuple[FittedPrimitive, ...]]:
    """Fitted primitives of every link, in the order of ``link_parts``."""
    return {link: fit_link(link, parts) for link, parts in link_parts.items()}


# --------------------------------------------------------------------------- report
@dataclass(frozen=True)
class LinkReport:
    """How the fitted primitives of one link compare with its meshes.

    Attributes:
        link: URDF link.
        n_vertices: Visual vertices checked.
        max_excess: Largest distance of a vertex outside the primitives [m] (< 0: all inside).
        mesh_volume: Volume of the union of the link's meshes (manifold3d) [m^3].
        fitted_volume: Monte Carlo volume of the union of its primitives [m^3].
        fitted_stderr: Standard error of ``fitted_volume`` [m^3].
        fitted_sum: Sum of the primitives' exact volumes (overlaps counted twice) [m^3].
    """

    link: str
    n_vertices: int
    max_excess: float
    mesh_volume: float
    fitted_volume: float
    fitted_stderr: float
    fitted_sum: float

    @property
    def ratio(self) -> float:
        return self.fitted_volume / self.mesh_volume


def union_volume(
    prims: Sequence[FittedPrimitive], samples: int = MC_SAMPLES, seed: int = MC_SEED
) -> tuple[float, float]:
    """Monte Carlo volume of the union of ``prims`` and its standard error [m^3]."""
    lo = np.min([np.minimum(*p.ends()) - p.radius for p in prims], axis=0)
    hi = np.max([np.maximum(*p.ends()) + p.radius for p in prims], axis=0)
    rng = np.random.default_rng(seed)
    pts = rng.uniform(lo, hi, size=(samples, 3))
    f = float((excess(pts, prims) <= 0.0).mean())
    box = float(np.prod(hi - lo))
    return box * f, box * math.sqrt(f * (1.0 - f) / samples)


def mesh_union_volume(meshes: Sequence[trimesh.Trimesh]) -> float:
    """Exact volume of the union of closed meshes [m^3] (manifold3d boolean)."""
    if len(meshes) == 1:
        return float(meshes[0].volume)
    return float(trimesh.boolean.union(list(meshes), engine="manifold").volume)


def report(link_parts: LinkMeshes, fitted: Mapping[str, Sequence[FittedPrimitive]]) -> list[LinkReport]:
    """Vertex excess and volumes of every link (seeded: the same numbers on every run)."""
    out = []
    for k, (link, parts) in enumerate(link_parts.items()):
        prims = fitted[link]
        vertices = np.vstack([np.asarray(m.vertices, dtype=float) for _, m in parts])
        vol, se = union_volume(prims, seed=MC_SEED + k)
        out.append(
            LinkReport(
                link=link,
                n_vertices=len(vertices),
                max_excess=float(excess(vertices, prims).max()),
                mesh_volume=mesh_union_volume([m for _, m in parts]),
                fitted_volume=vol,
                fitted_stderr=se,
                fitted_sum=sum(p.volume for p in prims),
            )
        )
    return out


def markdown(fitted: Mapping[str, Sequence[FittedPrimitive]], rows: Sequence[LinkReport]) -> str:
    """The fitted primitives and the report as Markdown tables."""
    lines = [
        "| link | primitive | kind | centre [mm] | axis | half-length [mm] | radius [mm] |",
        "|---|---|---|---|---|---|---|",
    ]
    for link, prims in fitted.items():
        for p in prims:
            centre = ", ".join(f"{1000 * c:.2f}" for c in p.centre)
            axis = ", ".join(f"{c:g}" for c in p.axis)
            kind = "sphere" if p.is_sphere else "capsule"
            lines.append(
                f"| {link} | {p.part} | {kind} | ({centre}) | ({axis}) | {1000 * p.half_length:.2f} | {1000 * p.radius:.2f} |"
            )
    lines += [
        "",
        f"Volumes: meshes as the exact union of each link's meshes; primitives as the union, by Monte Carlo "
        f"({MC_SAMPLES} points per link, seed {MC_SEED} + link index, ± one standard error), and as the sum of "
        "their exact volumes (overlaps counted twice).",
        "",
        "| link | vertices | max vertex excess [mm] | mesh [cm³] | primitives [cm³] | ratio | primitives, sum [cm³] |",
        "|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append(
            f"| {r.link} | {r.n_vertices} | {1000 * r.max_excess:.4f} | {1e6 * r.mesh_volume:.1f} | "
            f"{1e6 * r.fitted_volume:.1f} ± {1e6 * r.fitted_stderr:.1f} | {r.ratio:.2f} | {1e6 * r.fitted_sum:.1f} |"
        )
    mesh = sum(r.mesh_volume for r in rows)
    fit = sum(r.fitted_volume for r in rows)
    se = math.sqrt(sum(r.fitted_stderr**2 for r in rows))
    worst = max(r.max_excess for r in rows)
    lines.append(
        f"| all (links summed) | {sum(r.n_vertices for r in rows)} | {1000 * worst:.4f} | {1e6 * mesh:.1f} | "
        f"{1e6 * fit:.1f} ± {1e6 * se:.1f} | {fit / mesh:.2f} | {1e6 * sum(r.fitted_sum for r in rows):.1f} |"
    )
    return "\n".join(lines) + "\n"


SELF_SAMPLES = 5000
"""Random configurations (within the joint limits, seed ``MC_SEED``) over which the report
takes each self pair's least distance."""


def self_pairs_markdown(samples: int = SELF_SAMPLES) -> str:
    """The fitted geometry's self-collision pairs (and the excluded candidates), as loaded
    from the shipped URDF (full model): distance at q0 and least distance over ``samples``
    seeded random configurations within the joint limits (a sample, not a bound), as a
    Markdown table."""
    import pinocchio as pin  # the fit itself needs neither Pinocchio nor the kernels

    from robot import description as desc
    from robot import kernels as K
    from robot import model as robot_model
    from robot.distances import primitive_segments

    rob = robot_model.load(geometry="fitted")
    index = {p.name: k for k, p in enumerate(rob.collision.primitives)}
    named = [(a, b, "pair") for a, b in desc.FITTED_SELF_PAIRS] + [(a, b, "excluded") for a, b in desc.SELF_EXCLUDED]
    pair_index = np.array([(index[a], index[b]) for a, b, _ in named], dtype=float)
    data = rob.model.createData()
    out = np.zeros((len(named), K.SELF_N))

    def distances(q: FloatArray) -> FloatArray:
        pin.forwardKinematics(rob.model, data, q)
        K.self_pairs(primitive_segments(rob, data), rob.collision.geo, pair_index, out)
        return out[:, K.SELF_D].copy()

    at_q0 = distances(desc.Q0)
    rng = np.random.default_rng(MC_SEED)
    lo, hi = rob.model.lowerPositionLimit, rob.model.upperPositionLimit
    least = np.min([distances(rng.uniform(lo, hi)) for _ in range(samples)], axis=0)
    lines = [
        f"| # | distal primitive | proximal primitive | distance at q0 [mm] | least of {samples} random q [mm] |",
        "|---|---|---|---|---|",
    ]
    for s, (a, b, kind) in enumerate(named):
        label = str(s + 1) if kind == "pair" else "excluded"
        lines.append(f"| {label} | {a} | {b} | {1000 * at_q0[s]:.1f} | {1000 * least[s]:.1f} |")
    return "\n".join(lines) + "\n"


# --------------------------------------------------------------------------- any arm's meshes
SPLIT_FRACTIONS = (0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8)
"""Where a link's meshes may be cut in two along each of their principal axes (fractions of
their extent) when :func:`fit_mesh` tries several primitives."""
SPLIT_GAIN = 0.15
"""Least share of volume a split must save to be kept (each primitive costs the step time)."""
MAX_PRIMITIVES = 3
"""Most primitives :func:`fit_mesh` puts on one link."""


def _hull_vertices(points: FloatArray) -> FloatArray:
    """The vertices of the 3-D convex hull of ``points`` (all of them when degenerate):
    a convex primitive covers the points iff it covers these."""
    try:
        return np.asarray(points[ConvexHull(points).vertices], dtype=float)
    except (QhullError, ValueError):
        return np.asarray(points, dtype=float)


def _pca_axes(points: FloatArray) -> list[tuple[FloatArray, FloatArray]]:
    """The principal axes ``(centroid, axis)`` of a point cloud (largest spread first)."""
    centre = points.mean(axis=0)
    _, _, vt = np.linalg.svd(points - centre, full_matrices=False)
    return [(centre, _canonical(v)) for v in vt]


def fit_points(link: str, part: str, points: FloatArray) -> FittedPrimitive:
    """The least-volume capsule (or sphere) over the principal axes of ``points`` ``(n, 3)``
    that covers every point: :func:`fit_on_axis` on each candidate axis."""
    hull = _hull_vertices(points)
    best: FittedPrimitive | None = None
    for point, axis in _pca_axes(hull if len(hull) >= 4 else points):
        centre, half, radius = fit_on_axis(hull, point, axis)
        prim = FittedPrimitive(link, part, centre, tuple(map(float, axis)), half, radius)
        if best is None or prim.volume < best.volume - 1e-15:
            best = prim
    assert best is not None
    return best


QUICK_STEPS = 40
"""Grid points along a piece's extent of the quick volume estimate that ranks the cuts."""


def quick_volume(points: FloatArray) -> float:
    """Estimated least covering-capsule volume of ``points`` [m^3]: the search of
    :func:`fit_on_axis` on a coarse grid (``QUICK_STEPS`` points) without refinement, over the
    principal axes; it ranks the cuts of :func:`fit_mesh` (the kept cut is then fitted in full)."""
    best = math.inf
    for point, axis in _pca_axes(points):
        rel = points - point
        t = rel @ axis
        rho = np.sqrt(np.maximum((rel * rel).sum(axis=1) - t * t, 0.0))
        keep = _hull_indices(t, rho)
        tk, rho2 = t[keep], rho[keep] ** 2
        grid = np.linspace(float(t.min()), float(t.max()), QUICK_STEPS)
        s0, s1 = grid[:, None, None], grid[None, :, None]  # every (s0, s1) pair at once
        out = np.maximum(s0 - tk, 0.0) + np.maximum(tk - s1, 0.0)
        r = np.sqrt((rho2 + out**2).max(axis=2))
        vol = np.where(grid[None, :] >= grid[:, None], _volumes(r, grid[None, :] - grid[:, None]), np.inf)
        best = min(best, float(vol.min()))
    return best


def fit_mesh(
    link: str, vertices: FloatArray, triangles: npt.NDArray[np.intp], max_primitives: int = MAX_PRIMITIVES
) -> tuple[FittedPrimitive, ...]:
    """Primitives around one link's meshes (vertices ``(n, 3)`` in the link's frame [m] and
    triangles ``(m, 3)``), for an arm whose meshes are not one convex part each.

    One capsule first (:func:`fit_points`); then, while fewer than ``max_primitives``, the
    largest primitive's triangles are cut in two at each of ``SPLIT_FRACTIONS`` along each
    principal axis of its vertices; the cut with the least total :func:`quick_volume` is
    fitted in full and kept if it saves at least ``SPLIT_GAIN`` of the volume. Each triangle
    lies wholly in one piece, so the primitives cover every triangle exactly (up to the
    rounding of :func:`fit_on_axis`).
    Parts are named ``hull``, ``hull.0``, ``hull.1``, ...
    """
    pieces: list[tuple[FloatArray, npt.NDArray[np.intp]]] = [(vertices, triangles)]
    prims = [fit_points(link, "hull", vertices[np.unique(triangles)] if len(triangles) else vertices)]
    while len(prims) < max_primitives:
        k = int(np.argmax([p.volume for p in prims]))
        verts, tris = pieces[k]
        if len(tris) < 2:
            break
        # (total quick volume, the two pieces: each triangle whose centroid is below / above the cut)
        best: tuple[float, list[tuple[FloatArray, npt.NDArray[np.intp]]]] | None = None
        used = verts[np.unique(tris)]
        centroids = verts[tris].mean(axis=1)
        for _, axis in _pca_axes(used):
            t, t_c = used @ axis, centroids @ axis
            for f in SPLIT_FRACTIONS:
                cut = float(t.min() + f * (t.max() - t.min()))
                side = t_c < cut
                if side.all() or not side.any():
                    continue
                volume = sum(quick_volume(verts[np.unique(tris[m])]) for m in (side, ~side))
                if best is None or volume < best[0]:
                    best = (volume, [(verts, tris[side]), (verts, tris[~side])])
        if best is None:
            break
        fitted = [fit_points(link, "hull", v[np.unique(t)]) for v, t in best[1]]
        if sum(p.volume for p in fitted) > (1.0 - SPLIT_GAIN) * prims[k].volume:
            break
        prims[k : k + 1] = fitted
        pieces[k : k + 1] = best[1]
    if len(prims) == 1:
        return (prims[0],)
    return tuple(
        FittedPrimitive(link, f"hull.{i}", p.centre, p.axis, p.half_length, p.radius) for i, p in enumerate(prims)
    )
