"""Random car tracks for benchmarks: smooth closed curves and sharp-cornered polylines, as waypoint arrays."""

from __future__ import annotations

import math
import os
import secrets
from pathlib import Path

import numpy as np

KINDS = ("smooth", "polyline")
SMOOTH_FAMILIES = ("fourier", "figure_eight", "wavy", "spiral")
SPACING_PX = 5.0        # waypoints every ~5 px along a track
TRIES = 500             # draws before a set of constraints is declared impossible
_DENSE = 8192           # samples of one period of a smooth curve when measuring it


def curvature_radius(points: np.ndarray) -> np.ndarray:
    """Discrete radius of curvature at the interior points of a path (N - 2 values): the radius of the
    circle through each point and its two neighbours; inf where the three are collinear (or repeat)."""
    pts = np.asarray(points, dtype=float)
    if pts.ndim != 2 or pts.shape[1] != 2:
        raise ValueError(f"points must be an (N, 2) array, got shape {pts.shape}")
    if len(pts) < 3:
        return np.zeros(0)
    a, b, c = pts[:-2], pts[1:-1], pts[2:]
    ab, bc, ca = (np.linalg.norm(b - a, axis=1), np.linalg.norm(c - b, axis=1), np.linalg.norm(a - c, axis=1))
    u, v = b - a, c - a
    twice_area = np.abs(u[:, 0] * v[:, 1] - u[:, 1] * v[:, 0])
    with np.errstate(divide="ignore", invalid="ignore"):
        radius = ab * bc * ca / (2.0 * twice_area)
    # R = abc / (4 * area); a zero area is a straight line (inf), or a point repeated (no turn at all either)
    return np.where(twice_area > 1e-12 * np.maximum(ab * bc, 1e-300), radius, np.inf)


def turning_angles(points: np.ndarray) -> np.ndarray:
    """Heading change in degrees (0..180) at each interior point of a path; 0 where a segment is empty."""
    d = np.diff(np.asarray(points, dtype=float), axis=0)
    a, b = d[:-1], d[1:]
    na, nb = np.linalg.norm(a, axis=1), np.linalg.norm(b, axis=1)
    ok = (na > 0) & (nb > 0)
    cos = np.ones(len(a))
    cos[ok] = np.einsum("ij,ij->i", a[ok], b[ok]) / (na[ok] * nb[ok])
    return np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))


def path_length(points: np.ndarray) -> float:
    return float(np.linalg.norm(np.diff(np.asarray(points, dtype=float), axis=0), axis=1).sum())


def random_track(rng: np.random.Generator, kind: str, *, start: tuple[float, float] = (400.0, 300.0),
                 screen: tuple[float, float] = (800.0, 600.0), length: tuple[float, float] = (1000.0, 3000.0),
                 min_radius: float = 40.0, margin: float = 30.0) -> np.ndarray:
    """Waypoints (N, 2) of a random track that starts at `start`, stays `margin` px inside the screen
    (0..width, 0..height) and is `length` px long (a (low, high) range).

    "smooth": a closed curve (a bent ellipse, a figure eight, a wavy circle or a loop inside a loop,
    each as likely) sampled every ~5 px, ending back at `start`, whose radius of curvature (measured at
    the waypoints, the closing seam included) is at least `min_radius` px everywhere.
    "polyline": straight legs of at least 60 px joined by sharp corners turning by up to 150 degrees
    (at least one by 60 or more), sampled every ~5 px with the corners as waypoints.

    Shapes are redrawn and rescaled until the constraints hold; ValueError if they cannot be met in a
    bounded number of draws (or a parameter makes no sense)."""
    if kind not in KINDS:
        raise ValueError(f"unknown track kind {kind!r} (valid: {', '.join(map(repr, KINDS))})")
    start_xy = np.asarray(start, dtype=float)
    width, height = (float(v) for v in screen)
    low_len, high_len = (float(v) for v in length)
    if not (np.all(np.isfinite(start_xy)) and start_xy.shape == (2,)):
        raise ValueError(f"start must be two finite numbers, got {start!r}")
    if not (0 < low_len <= high_len and math.isfinite(high_len)):
        raise ValueError(f"length must be a range (low, high) with 0 < low <= high, got {length!r}")
    if not (min_radius >= 0 and math.isfinite(min_radius)) or not (margin >= 0 and math.isfinite(margin)):
        raise ValueError(f"min_radius and margin must be finite and >= 0, got {min_radius!r} and {margin!r}")
    box = (np.array([margin, margin]), np.array([width - margin, height - margin]))
    if not (np.all(box[0] <= start_xy) and np.all(start_xy <= box[1])):
        raise ValueError(f"start {tuple(start_xy)} is not inside the screen {width:g}x{height:g} by {margin:g} px")
    if kind == "smooth":
        return _smooth(rng, start_xy, box, (low_len, high_len), float(min_radius))
    return _polyline(rng, start_xy, box, (low_len, high_len))


# -- smooth closed curves ------------------------------------------------------------------------
def _shape(rng: np.random.Generator, family: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A random closed curve of `family` as Fourier terms: (frequencies k, x coefficients (cos, sin),
    y coefficients), so that x(t) = sum cx_k cos(kt) + sx_k sin(kt) over one period t in [0, 2 pi), likewise y."""
    if family == "figure_eight":
        # the Lissajous figure x = sin t, y = b sin 2t, which crosses itself once; other frequency ratios
        # and phases turn too tightly at their extremes (or fold back onto themselves) to fit the screen
        # at radius >= 40, so they are left out
        ks = np.array([1, 2])
        cx, sx = np.zeros(2), np.array([1.0, 0.0])
        cy, sy = np.zeros(2), np.array([0.0, rng.uniform(0.25, 0.5)])
    elif family == "wavy":
        # a circle with k bumps (a hypotrochoid kept short of its cusps, d k^2 < 1): stars, rounded polygons
        k = int(rng.integers(2, 6))
        d = rng.uniform(0.1, 0.6) / k**2
        ks = np.array([1, k])
        cx, sx = np.array([1.0, d]), np.zeros(2)
        cy, sy = np.zeros(2), np.array([1.0, -d])
    elif family == "spiral":
        # a circle run k times whose radius swings by the slower one (x = cos t + d cos kt, same sense,
        # d >= 1): a loop inside a loop that spirals in and back out (a limacon for k = 2)
        k = int(rng.integers(2, 4))
        d = rng.uniform(1.0, 3.0)
        ks = np.array([1, k])
        cx, sx = np.array([1.0, d]), np.zeros(2)
        cy, sy = np.zeros(2), np.array([1.0, d])
    else:
        # a random Fourier curve: an ellipse bent by higher harmonics of decaying size (blobs, kidneys,
        # bean and pear shapes); fully random first harmonics are mostly too flat to bend at radius >= 40
        n = int(rng.integers(2, 5))
        ks = np.arange(1, n + 1)
        scale = rng.uniform(0.1, 0.35) / ks.astype(float) ** 2
        cx, sx, cy, sy = (rng.normal(0.0, 1.0, n) * scale for _ in range(4))
        cx[0], sx[0], cy[0], sy[0] = 1.0, 0.0, 0.0, rng.uniform(0.5, 1.0)
    # a random rotation, so shapes have no preferred axis
    angle = rng.uniform(0, 2 * np.pi)
    c, s = np.cos(angle), np.sin(angle)
    x_coef = np.stack([c * cx - s * cy, c * sx - s * sy])
    y_coef = np.stack([s * cx + c * cy, s * sx + c * sy])
    return ks.astype(float), x_coef, y_coef


def _evaluate(ks: np.ndarray, coef: np.ndarray, t: np.ndarray, order: int) -> np.ndarray:
    """The order-th derivative of sum coef[0] cos(kt) + coef[1] sin(kt) at t."""
    phase = ks[None, :] * t[:, None] + order * np.pi / 2      # d/dt cos(kt) = k cos(kt + pi/2)
    gain = ks[None, :] ** order
    return (gain * (coef[0][None, :] * np.cos(phase) + coef[1][None, :] * np.sin(phase))).sum(axis=1)


def _smooth(rng: np.random.Generator, start: np.ndarray, box: tuple[np.ndarray, np.ndarray],
            length: tuple[float, float], min_radius: float) -> np.ndarray:
    # the family is drawn once and its shapes redrawn: each family is as likely as the others, however
    # often its draws miss the constraints
    family = str(rng.choice(SMOOTH_FAMILIES))
    for _ in range(TRIES):
        ks, xc, yc = _shape(rng, family)
        t0 = rng.uniform(0, 2 * np.pi)                       # where on the shape the track starts
        direction = 1.0 if rng.random() < 0.5 else -1.0      # and which way round it runs
        t = t0 + direction * np.linspace(0.0, 2 * np.pi, _DENSE + 1)
        pos = np.stack([_evaluate(ks, xc, t, 0), _evaluate(ks, yc, t, 0)], axis=1)
        vel = np.stack([_evaluate(ks, xc, t, 1), _evaluate(ks, yc, t, 1)], axis=1)
        acc = np.stack([_evaluate(ks, xc, t, 2), _evaluate(ks, yc, t, 2)], axis=1)
        speed = np.linalg.norm(vel, axis=1)
        cross = np.abs(vel[:, 0] * acc[:, 1] - vel[:, 1] * acc[:, 0])
        with np.errstate(divide="ignore", invalid="ignore"):
            radius = np.where(cross > 0, speed**3 / cross, np.inf)
        unit_len = path_length(pos)
        unit_rmin = float(np.min(radius))
        if not (unit_len > 0 and unit_rmin > 0 and np.isfinite(unit_len)):
            continue
        rel = pos - pos[0]
        # the largest scale that keeps the shape, pinned at the start, inside the box
        with np.errstate(divide="ignore", invalid="ignore"):
            fit = np.concatenate([np.where(rel > 0, (box[1] - start) / rel, np.inf),
                                  np.where(rel < 0, (box[0] - start) / rel, np.inf)]).min()
        # radius and length grow with the scale: aim a little inside each bound, which sampling blurs
        low = max(length[0] * 1.01 / unit_len, min_radius * 1.03 / unit_rmin)
        high = min(length[1] * 0.99 / unit_len, float(fit))
        if not low <= high:
            continue
        scale = float(np.clip(rng.uniform(*length) / unit_len, low, high))
        points = _resample(start + scale * rel, SPACING_PX)
        points[-1] = start                                   # closed: it ends where it started
        if _inside(points, box) and length[0] <= path_length(points) <= length[1] \
                and np.min(_closed_radius(points), initial=np.inf) >= min_radius:
            return points
    raise ValueError(f"no smooth closed track of length {length[0]:g}-{length[1]:g} px with radius >= "
                     f"{min_radius:g} px fits the screen from {tuple(start)} in {TRIES} draws")


def _resample(dense: np.ndarray, spacing: float) -> np.ndarray:
    """Points at equal arc-length steps of about `spacing` along a dense path, both ends kept."""
    arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(dense, axis=0), axis=1))])
    n = max(2, int(np.ceil(arc[-1] / spacing)))
    s = np.linspace(0.0, arc[-1], n + 1)
    return np.stack([np.interp(s, arc, dense[:, 0]), np.interp(s, arc, dense[:, 1])], axis=1)


def _closed_radius(points: np.ndarray) -> np.ndarray:
    """Radius at every waypoint of a closed track, the seam (last = first) included."""
    return curvature_radius(np.vstack([points[-2:-1], points, points[1:2]]))


def _inside(points: np.ndarray, box: tuple[np.ndarray, np.ndarray]) -> bool:
    return bool(np.all(points >= box[0] - 1e-9) and np.all(points <= box[1] + 1e-9))


# -- polylines -----------------------------------------------------------------------------------
MIN_SEGMENT_PX = 60.0
MAX_TURN_DEG = 150.0


def _polyline(rng: np.random.Generator, start: np.ndarray, box: tuple[np.ndarray, np.ndarray],
              length: tuple[float, float]) -> np.ndarray:
    for _ in range(TRIES):
        total = rng.uniform(*length)
        segments: list[float] = []
        while sum(segments) < total:
            segments.append(float(rng.uniform(MIN_SEGMENT_PX, 250.0)))
        segments[-1] -= sum(segments) - total                # end exactly at the drawn length
        if segments[-1] < MIN_SEGMENT_PX and len(segments) > 1:
            last = segments.pop()                            # too short a last leg joins the one before
            segments[-1] += last
        if len(segments) < 2:
            continue                                         # one straight leg has no corner
        vertices = _walk(rng, start, box, segments)
        if vertices is None:
            continue
        if np.max(turning_angles(vertices)) < 60.0:
            continue                                         # every track of this kind has a sharp corner
        return _densify(vertices, SPACING_PX)
    raise ValueError(f"no polyline track of length {length[0]:g}-{length[1]:g} px with legs >= "
                     f"{MIN_SEGMENT_PX:g} px fits the screen from {tuple(start)} in {TRIES} draws")


def _walk(rng: np.random.Generator, start: np.ndarray, box: tuple[np.ndarray, np.ndarray],
          segments: list[float]) -> np.ndarray | None:
    """Corner points of a walk with these leg lengths, each corner a random turn, kept inside the box
    (a few turns are tried at each corner; None if the walk gets stuck)."""
    vertices = [start]
    heading = 0.0
    for k, seg in enumerate(segments):
        for _ in range(20):
            if k == 0:
                h = rng.uniform(0, 2 * np.pi)                # the first leg leaves in any direction
            else:
                h = heading + np.radians(rng.uniform(10.0, MAX_TURN_DEG)) * rng.choice([-1.0, 1.0])
            nxt = vertices[-1] + seg * np.array([np.cos(h), np.sin(h)])
            if _inside(nxt[None, :], box):                   # legs are straight: the box is convex
                vertices.append(nxt)
                heading = h
                break
        else:
            return None
    return np.array(vertices)


def _densify(vertices: np.ndarray, spacing: float) -> np.ndarray:
    """Waypoints every ~`spacing` along each leg, every corner kept exactly."""
    pts = [vertices[:1]]
    for a, b in zip(vertices[:-1], vertices[1:]):
        n = max(1, int(np.ceil(np.linalg.norm(b - a) / spacing)))
        pts.append(a + (b - a) * (np.arange(1, n + 1)[:, None] / n))
    return np.vstack(pts)


# -- files ---------------------------------------------------------------------------------------
def save_track(path: str | Path, points: np.ndarray) -> Path:
    """Write waypoints as a CSV track (header x,y; `ichain_cli.execute.load_track` reads it) atomically:
    a temporary file in the same folder renamed over `path`, so a reader never sees half a track."""
    pts = np.asarray(points, dtype=float)
    if pts.ndim != 2 or pts.shape[1] != 2 or len(pts) == 0 or not np.all(np.isfinite(pts)):
        raise ValueError(f"a track is a non-empty (N, 2) array of finite numbers, got shape {pts.shape}")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    # repr round-trips a float exactly: the track read back is the track drawn
    text = "x,y\n" + "".join(f"{x!r},{y!r}\n" for x, y in pts.tolist())
    # a fresh name in the same folder (so the rename is atomic), opened exclusively with the umask's modes
    tmp = path.with_name(f".{path.name}.{os.getpid()}.{secrets.token_hex(4)}.tmp")
    try:
        with open(tmp, "x", encoding="utf-8", newline="\n") as f:
            f.write(text)
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    return path
