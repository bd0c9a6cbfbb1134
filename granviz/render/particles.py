"""Off-screen PyVista pictures of the monolayer in the periodic pipe.

The cell is drawn as the paper's x-z plane: x horizontal, z vertical (gravity
points down the image), the camera looks along +y with a parallel projection,
so one unit of length is the same number of pixels everywhere. Lengths are in
sphere radii a, velocities in U0.

A pipe taller than :data:`ONE_COLUMN_MAX` is wrapped into columns of
equal height side by side (:class:`ColumnLayout`), left to right from z = 0,
as many as draw the spheres largest in the window (:func:`best_layout`; in
the dashboard's 240 x 576 px at most: Lz = 320 a in 4 columns of 80 a,
1280 a in 8 of 160 a). A sphere falling out of the bottom of one column
enters the top of the column on its left (and the first column's bottom
continues at the last one's top, the period). Each column is labelled with
its z range, its bottom z below it and its top z above it, and the colour
bar lies below the columns.

Two layers, as in pyvista's own examples:

- pure functions that turn arrays into meshes, placements or per-sphere
  values (:func:`column_layout`, :func:`column_copies`, :func:`sphere_glyphs`,
  :func:`local_density`), testable without a window;
- :class:`ParticleRenderer`, which owns one :class:`pyvista.Plotter` and
  updates its actors in place every frame, and the one-shot
  :func:`render_particles_image`.

Rendering is off-screen (``pyvista.OFF_SCREEN``; VTK picks EGL when there is
no X display), so this module works on a headless server.
"""

from __future__ import annotations

import ctypes.util
import math
import os
import threading
from dataclasses import dataclass

import numpy as np

# Without a display VTK first tries X, prints "bad X server connection" and
# then falls back to EGL. Where there is no DISPLAY but an EGL library,
# ask for EGL directly (before VTK loads); elsewhere leave VTK's own order.
if (not os.environ.get("DISPLAY") and "VTK_DEFAULT_OPENGL_WINDOW" not in os.environ
        and ctypes.util.find_library("EGL")):
    os.environ["VTK_DEFAULT_OPENGL_WINDOW"] = "vtkEGLRenderWindow"

import pyvista as pv  # noqa: E402  (after the EGL choice above)

__all__ = [
    "ONE_COLUMN_MAX",
    "ColumnLayout",
    "column_layout",
    "best_layout",
    "column_copies",
    "picture_size",
    "sphere_glyphs",
    "local_density",
    "ParticleRenderer",
    "render_particles_image",
    "SPEED_CMAP",
    "DENSITY_CMAP",
    "WALL_COLOR",
    "BACKGROUND",
]

pv.OFF_SCREEN = True

#: Colormap of the mobile spheres when coloured by speed |v| / U0.
SPEED_CMAP = "viridis"
#: Colormap of the mobile spheres when coloured by local density.
DENSITY_CMAP = "plasma"
#: RGB (0..1) of the fixed wall spheres; grey, so never confused with a
#: colormap colour (neither colormap contains a grey).
WALL_COLOR = (0.62, 0.62, 0.62)
#: RGB (0..1) of the window background.
BACKGROUND = (1.0, 1.0, 1.0)
#: RGB (0..1) of spheres whose scalar is unknown (speed without velocities).
NAN_COLOR = (0.70, 0.76, 0.86)

_DEFAULT_CLIM = {"speed": (0.0, 1.0), "density": (0.0, 8.0)}

#: Pipes up to this height (a) are drawn in one column, as the paper's
#: 80-a cell always was; longer ones in columns (:func:`best_layout`).
ONE_COLUMN_MAX = 160.0
#: Gap between two columns, in units of the cell width Lx: room for a
#: four-digit z label (Lx = 6: 3 a, ~ 9 px at 3 px per a).
COLUMN_GAP = 0.5


# ---------------------------------------------------------------------------
# input checks
# ---------------------------------------------------------------------------

def _as_points(name, arr, allow_none=False, n=None):
    """Return ``arr`` as a float (N, 3) array or raise ValueError naming it."""
    if arr is None:
        if allow_none:
            return None
        raise ValueError(f"{name} must be an (N, 3) array, got None")
    a = np.asarray(arr, dtype=float)
    if a.ndim != 2 or a.shape[1] != 3:
        raise ValueError(f"{name} must have shape (N, 3), got {a.shape}")
    if n is not None and a.shape[0] != n:
        raise ValueError(
            f"{name} must have shape ({n}, 3) to match positions, got {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{name} contains NaN or inf")
    return a


def _as_box(box):
    b = np.asarray(box, dtype=float)
    if b.shape != (3,):
        raise ValueError(f"box must have shape (3,) = (Lx, Ly, Lz), got {b.shape}")
    if not np.all(np.isfinite(b)) or np.any(b <= 0):
        raise ValueError(f"box lengths must be finite and positive, got {b.tolist()}")
    return b


# ---------------------------------------------------------------------------
# the columns of a long pipe
# ---------------------------------------------------------------------------

@dataclass(frozen=True)
class ColumnLayout:
    """The cell's x-z plane cut along z into columns drawn side by side.

    Column k holds the spheres with ``k * height <= z < (k + 1) * height``
    (z wrapped into [0, Lz)); it is drawn with its bottom at z' = 0 and its
    left edge at x' = k * pitch, so a point (x, z) of column k is drawn at
    (x + k * pitch, z - k * height). One column (n_columns = 1) draws the
    cell as it is.

    Attributes
    ----------
    lx, lz : float
        Cell width and height, a.
    n_columns : int
    gap : float
        Space between two columns, a.
    """

    lx: float
    lz: float
    n_columns: int
    gap: float

    @property
    def height(self):
        """Height of one column, a (Lz / n_columns)."""
        return self.lz / self.n_columns

    @property
    def pitch(self):
        """Distance between the left edges of two neighbouring columns, a."""
        return self.lx + self.gap

    @property
    def width(self):
        """Width of all columns with the gaps between them, a."""
        return self.n_columns * self.lx + (self.n_columns - 1) * self.gap

    def z_range(self, k):
        """(bottom, top) z of column ``k`` in the cell, a."""
        return k * self.height, (k + 1) * self.height

    def column_of(self, z):
        """Column of each height ``z`` (a, any real number: wrapped into [0, Lz))."""
        zw = np.mod(np.asarray(z, dtype=float), self.lz)
        k = np.floor(zw / self.height).astype(np.int64)
        return np.clip(k, 0, self.n_columns - 1)

    def place(self, positions):
        """Where each sphere centre is drawn, once per sphere.

        Parameters
        ----------
        positions : array_like, shape (N, 3)
            Centres, a (wrapped into the cell here).

        Returns
        -------
        drawn : numpy.ndarray, shape (N, 3)
            (x', y, z') in the picture's plane: x' = x + k * pitch,
            z' = z - k * height with 0 <= z' < height.
        column : numpy.ndarray, shape (N,), int
            The column k of each sphere.
        """
        pos = _as_points("positions", positions)
        out = pos.copy()
        out[:, 0] = np.mod(pos[:, 0], self.lx)
        out[:, 2] = np.mod(pos[:, 2], self.lz)
        k = self.column_of(out[:, 2])
        out[:, 0] += k * self.pitch
        out[:, 2] -= k * self.height
        return out, k


def column_layout(box, n_columns=1, gap=COLUMN_GAP):
    """The :class:`ColumnLayout` of ``n_columns`` equal columns of the cell ``box``.

    ``gap * Lx`` between two columns (none with one column).
    """
    b = _as_box(box)
    if isinstance(n_columns, bool) or int(n_columns) != n_columns or n_columns < 1:
        raise ValueError(f"n_columns must be an integer >= 1, got {n_columns!r}")
    g = float(gap)
    if not (math.isfinite(g) and g >= 0):
        raise ValueError(f"gap must be a finite number >= 0, got {gap!r}")
    n = int(n_columns)
    return ColumnLayout(float(b[0]), float(b[2]), n, 0.0 if n == 1 else g * float(b[0]))


def _column_scale(layout, height, width=None):
    """Pixels per a of a multi-column picture ``height`` (and ``width``) px large."""
    s = (height - _TOP_PX - _LABEL_PX - _BAR_PX) / layout.height
    if width is not None:
        s = min(s, (width - 2 * _SIDE_PX) / layout.width)
    return s


def best_layout(box, window_size):
    """The columns that draw the cell ``box`` largest in ``window_size`` (w, h) px.

    One column for a pipe up to :data:`ONE_COLUMN_MAX`; else the number of
    columns (2 or more, the fewest of equals) whose picture has the most
    pixels per a, the columns filling the height between the label and
    colour-bar bands and all of them fitting the width.
    """
    b = _as_box(box)
    if b[2] <= ONE_COLUMN_MAX:
        return column_layout(b, 1)
    w, h = window_size
    best, best_s = None, -math.inf
    for n in range(2, math.ceil(b[2] / 2.0) + 1):  # columns at least 2 a tall
        lay = column_layout(b, n)
        sc = _column_scale(lay, h, w)
        if sc > best_s * (1 + 1e-12):
            best, best_s = lay, sc
        if (w - 2 * _SIDE_PX) / lay.width < best_s:  # more columns only get narrower
            break
    return best


def column_copies(positions, box, radius=1.0, layout=None):
    """Every drawn copy of every sphere: periodic images and column neighbours.

    A sphere within ``radius`` of an x or z face of the cell gets its
    periodic image on the other side (as in a one-column picture), and a
    copy (original or image) within ``radius`` of a column's bottom or top
    is drawn in each column it reaches, cut at that column's edges by the
    caller (:func:`sphere_glyphs` clamps each copy to its column).

    Parameters
    ----------
    positions : array_like, shape (N, 3)
        Centres, a.
    box : array_like, shape (3,)
        Cell (Lx, Ly, Lz), a.
    radius : float
        Sphere radius, a.
    layout : ColumnLayout, optional
        Default: one column (the cell as it is).

    Returns
    -------
    drawn : numpy.ndarray, shape (M, 3)
        Centres in the picture's plane (see :meth:`ColumnLayout.place`).
    owner : numpy.ndarray, shape (M,), int
        The sphere each copy belongs to.
    column : numpy.ndarray, shape (M,), int
        The column each copy is drawn (and cut) in.

    The first N rows are :meth:`ColumnLayout.place` of the spheres
    themselves (owner ``0 .. N-1``, in order).
    """
    pos = _as_points("positions", positions)
    b = _as_box(box)
    lay = column_layout(b, 1) if layout is None else layout
    if not (np.isclose(lay.lx, b[0]) and np.isclose(lay.lz, b[2])):
        raise ValueError(f"layout is for a cell of {lay.lx:g} x {lay.lz:g}, "
                         f"box is {b[0]:g} x {b[2]:g}")
    n = len(pos)
    if n == 0:
        return np.zeros((0, 3)), np.zeros(0, np.int64), np.zeros(0, np.int64)
    centres, owner = _periodic_copies(pos, b, radius)  # unwrapped: -r <= z <= Lz + r
    h = lay.height
    m = len(centres)
    k_lo = np.clip(np.floor((centres[:, 2] - radius) / h), 0, lay.n_columns - 1).astype(np.int64)
    k_hi = np.clip(np.floor((centres[:, 2] + radius) / h), 0, lay.n_columns - 1).astype(np.int64)
    own = np.full(m, -1, np.int64)
    own[:n] = lay.column_of(centres[:n, 2])  # the originals, wrapped: 0 <= z < Lz
    src, cols = [np.arange(n)], [own[:n]]
    # then every copy in every other column its disc reaches
    for dk in range(int((k_hi - k_lo).max()) + 1):
        k = k_lo + dk
        sel = (k <= k_hi) & (k != own)
        src.append(np.nonzero(sel)[0])
        cols.append(k[sel])
    src = np.concatenate(src)
    column = np.concatenate(cols)
    drawn = centres[src].copy()
    drawn[:, 0] += column * lay.pitch
    drawn[:, 2] -= column * h
    return drawn, owner[src], column


def picture_size(box, height, min_width=16, max_width=None):
    """Window size (width, height) px of the cell ``box`` drawn ``height`` px high.

    One column (:func:`best_layout`): ``(min_width, height)``, as asked.
    Several: the number of columns whose spheres are drawn largest within
    ``max_width`` (default ``min_width``), and the width they need, at
    least ``min_width``. :class:`ParticleRenderer` in that window chooses
    the same columns.
    """
    h = int(height)
    lo = int(min_width)
    hi = lo if max_width is None else max(lo, int(max_width))
    lay = best_layout(box, (hi, h))
    if lay.n_columns == 1:
        return lo, h
    need = lay.width * _column_scale(lay, h, hi) + 2 * _SIDE_PX
    return max(lo, min(hi, math.ceil(need - 1e-9))), h


#: Multi-column picture, px: label bands above and below the columns, the
#: colour bar's band below them, the least margin left and right.
_TOP_PX, _LABEL_PX, _BAR_PX, _SIDE_PX = 16, 16, 52, 8
#: Spheres drawn smaller than this (px across) get a coarser tessellation.
_SMALL_SPHERE_PX = 10.0


# ---------------------------------------------------------------------------
# pure mesh / value builders
# ---------------------------------------------------------------------------

_TEMPLATES = {}


def _sphere_template(resolution):
    """Unit sphere points, normals and triangle connectivity (cached)."""
    if resolution not in _TEMPLATES:
        s = pv.Sphere(radius=1.0, theta_resolution=resolution,
                      phi_resolution=resolution)
        tri = s.faces.reshape(-1, 4)[:, 1:].copy()
        _TEMPLATES[resolution] = (np.asarray(s.points, dtype=float),
                                  np.asarray(s.point_data["Normals"], dtype=float),
                                  tri)
    return _TEMPLATES[resolution]


_FACES = {}


def _faces(resolution, m):
    """VTK face array of ``m`` copies of the sphere template (cached, grown as needed)."""
    f = _FACES.get(resolution)
    if f is None or f.shape[0] < m:
        tpts, _, ttri = _sphere_template(resolution)
        k = len(tpts)
        cap = max(m, 64 if f is None else 2 * f.shape[0])
        tri = ttri[None, :, :] + k * np.arange(cap)[:, None, None]
        f = np.concatenate([np.full(tri.shape[:2] + (1,), 3), tri], axis=2)
        _FACES[resolution] = f
    return f[:m].ravel()


def _periodic_copies(centres, box, radius):
    """Centres plus the x/z periodic images of spheres that cross a face.

    Returns the (M, 3) centres and the (M,) index of the sphere each copy
    belongs to. A sphere whose centre lies within ``radius`` of an x or z face
    gets an image on the other side, so that a sphere leaving through the
    bottom is seen re-entering at the top.
    """
    lx, lz = box[0], box[2]
    c = centres.copy()
    c[:, 0] = np.mod(c[:, 0], lx)
    c[:, 2] = np.mod(c[:, 2], lz)
    out, idx = [c], [np.arange(len(c))]
    sx = np.where(c[:, 0] < radius, lx, np.where(c[:, 0] > lx - radius, -lx, 0.0))
    sz = np.where(c[:, 2] < radius, lz, np.where(c[:, 2] > lz - radius, -lz, 0.0))
    for use_x, use_z in ((True, False), (False, True), (True, True)):
        mask = np.ones(len(c), bool)
        shift = np.zeros_like(c)
        if use_x:
            mask &= sx != 0
            shift[:, 0] = sx
        if use_z:
            mask &= sz != 0
            shift[:, 2] = sz
        if np.any(mask):
            out.append(c[mask] + shift[mask])
            idx.append(np.nonzero(mask)[0])
    return np.concatenate(out), np.concatenate(idx)


def sphere_glyphs(positions, radius=1.0, scalars=None, resolution=16, box=None, layout=None):
    """Triangulated spheres at the given centres, as one PolyData.

    Parameters
    ----------
    positions : array_like, shape (N, 3)
        Sphere centres, in a.
    radius : float
        Sphere radius, in a (1 for the model's spheres).
    scalars : array_like, shape (N,), optional
        One value per sphere, stored as the active point array ``"scalars"``
        (repeated on every vertex of that sphere and of its images).
    resolution : int
        Theta and phi resolution of each sphere (>= 4).
    box : array_like, shape (3,), optional
        Periodic cell (Lx, Ly, Lz). When given, centres are wrapped into the
        cell, spheres that cross an x or z face get their periodic image, and
        all vertices are clamped to 0 <= x <= Lx, 0 <= z <= Lz. Seen along y
        with a parallel projection the clamped surface looks exactly like the
        sphere cut at the face, without a clipping filter per frame.
    layout : ColumnLayout, optional
        With ``box``: draw the cell in these columns (:func:`column_copies`),
        each copy clamped to its own column. Default: one column.

    Returns
    -------
    pyvista.PolyData
        ``N_copies * n_template`` points; empty (0 points) when N = 0.
    """
    pos = _as_points("positions", positions)
    if not (np.isfinite(radius) and radius > 0):
        raise ValueError(f"radius must be a positive number, got {radius!r}")
    if int(resolution) != resolution or resolution < 4:
        raise ValueError(f"resolution must be an integer >= 4, got {resolution!r}")
    resolution = int(resolution)
    sc = None
    if scalars is not None:
        sc = np.asarray(scalars, dtype=float)
        if sc.shape != (len(pos),):
            raise ValueError(
                f"scalars must have shape ({len(pos)},) to match positions, got {sc.shape}")
    b = None if box is None else _as_box(box)
    if layout is not None and b is None:
        raise ValueError("layout needs the box it was made for")

    column = None
    if b is not None and len(pos):
        centres, owner, column = column_copies(pos, b, radius, layout)
        lay = column_layout(b, 1) if layout is None else layout
    else:
        centres, owner = pos, np.arange(len(pos))

    tpts, tnorm, _ = _sphere_template(resolution)
    m, k = len(centres), len(tpts)
    pts = centres[:, None, :] + radius * tpts[None, :, :]
    if column is not None:
        x0 = (column * lay.pitch)[:, None]
        np.clip(pts[:, :, 0], x0, x0 + lay.lx, out=pts[:, :, 0])
        np.clip(pts[:, :, 2], 0.0, lay.height, out=pts[:, :, 2])
    pts = pts.reshape(-1, 3)
    faces = _faces(resolution, m)
    mesh = pv.PolyData(pts, faces=faces) if m else pv.PolyData()
    if m:
        mesh.point_data["Normals"] = np.tile(tnorm, (m, 1))
        mesh.point_data.active_normals_name = "Normals"
        if sc is not None:
            mesh.point_data["scalars"] = np.repeat(sc[owner], k)
            mesh.point_data.active_scalars_name = "scalars"
    return mesh


def local_density(positions, box, radius=4.0):
    """Number of other sphere centres within ``radius`` of each sphere.

    Distances are measured in the x-z plane of the monolayer (y is ignored,
    so a sphere's own y-images are not counted) and every periodic x/z image
    within ``radius`` counts once; ``radius`` may exceed half the cell width
    (Lx = 6 < 2 * 4), which a minimum-image count would get wrong.

    Parameters
    ----------
    positions : array_like, shape (N, 3)
        Sphere centres, in a.
    box : array_like, shape (3,)
        Periodic cell (Lx, Ly, Lz), in a.
    radius : float
        Counting radius, in a (default 4 a, the lubrication cut-off).

    Returns
    -------
    numpy.ndarray, shape (N,)
        Neighbour counts as floats (dimensionless).
    """
    pos = _as_points("positions", positions)
    b = _as_box(box)
    if not (np.isfinite(radius) and radius > 0):
        raise ValueError(f"radius must be a positive number, got {radius!r}")
    n = len(pos)
    if n == 0:
        return np.zeros(0)
    lx, lz = b[0], b[2]
    d = pos[:, None, [0, 2]] - pos[None, :, [0, 2]]          # (N, N, 2)
    d[..., 0] -= lx * np.round(d[..., 0] / lx)
    d[..., 1] -= lz * np.round(d[..., 1] / lz)
    kx = int(np.ceil(radius / lx)) + 1
    # after the minimum image |dz| <= Lz / 2, so a further z image lies at
    # least Lz / 2 >= radius away: in a pipe that long only iz = 0 counts
    kz = 0 if lz >= 2.0 * radius else int(np.ceil(radius / lz)) + 1
    counts = np.zeros(n)
    r2 = radius * radius
    for ix in range(-kx, kx + 1):
        for iz in range(-kz, kz + 1):
            dd = (d[..., 0] + ix * lx) ** 2 + (d[..., 1] + iz * lz) ** 2
            hit = dd < r2
            if ix == 0 and iz == 0:
                np.fill_diagonal(hit, False)
            counts += hit.sum(axis=1)
    return counts


def _outline_mesh(layout, y):
    """One closed rectangle per column, x' in [k pitch, k pitch + Lx], z' in
    [0, height], at height y (line cells)."""
    pts, lines = [], []
    for k in range(layout.n_columns):
        x0, x1 = k * layout.pitch, k * layout.pitch + layout.lx
        pts += [[x0, y, 0], [x1, y, 0], [x1, y, layout.height], [x0, y, layout.height]]
        lines += [5, 4 * k, 4 * k + 1, 4 * k + 2, 4 * k + 3, 4 * k]
    return pv.PolyData(np.array(pts, float), lines=np.array(lines))


# ---------------------------------------------------------------------------
# the renderer
# ---------------------------------------------------------------------------

class ParticleRenderer:
    """One off-screen window that draws successive frames of the cell.

    The plotter, its actors and its OpenGL (EGL) context are created in the
    constructor, on the calling thread. **Call every method from that same
    thread**: an OpenGL context is current on one thread only, and VTK may
    crash if it is used from another; a call from another thread raises
    RuntimeError instead.

    Each :meth:`render` replaces the points and scalars of the existing sphere
    meshes in place; the plotter and its actors are never rebuilt.

    Parameters
    ----------
    box : array_like, shape (3,)
        Periodic cell (Lx, Ly, Lz), in a.
    window_size : (int, int)
        Image width and height in pixels.
    color_by : {"speed", "density"}
        Mobile spheres are coloured by |v| (in U0) or by :func:`local_density`.
    clim : (float, float), optional
        Fixed colour limits; default (0, 1) for speed and (0, 8) for density.
        Fixed limits keep one colour meaning one value across frames.
    radius : float
        Sphere radius in a.
    resolution : int, optional
        Sphere tessellation. Default: 16, or 6 where a sphere is drawn less
        than :data:`_SMALL_SPHERE_PX` across (the long pipe's columns, where
        spheres 6 px across look the same at 6 as at 16: at 480 spheres a
        frame took Mesa's software rasteriser 96 ms at 16, 28-32 ms at 8 and
        20 ms at 6, measured in one run).
    density_radius : float
        Counting radius of :func:`local_density`, in a.
    multi_samples : int
        MSAA samples of the window. 0 (default) is about twice as fast with
        Mesa's software rasteriser; 4 or 8 gives smoother edges for stills.
    layout : ColumnLayout, optional
        The columns (default: :func:`best_layout` for this window; give it
        the width :func:`picture_size` says). ``column_layout(box, 1)``
        draws a long pipe in one column.

    Attributes
    ----------
    layout : ColumnLayout
    pixels_per_a : float
        Scale of the picture, px per a.
    """

    def __init__(self, box, window_size=(260, 900), color_by="speed", clim=None,
                 radius=1.0, resolution=None, density_radius=4.0, multi_samples=0,
                 layout=None):
        self.box = _as_box(box)
        ws = tuple(window_size) if np.ndim(window_size) == 1 else ()
        if len(ws) != 2 or any(int(v) != v or v < 16 for v in ws):
            raise ValueError(f"window_size must be two integers >= 16, got {window_size!r}")
        self.window_size = (int(ws[0]), int(ws[1]))
        self.layout = best_layout(self.box, self.window_size) if layout is None else layout
        if not isinstance(self.layout, ColumnLayout) or not (
                np.isclose(self.layout.lx, self.box[0]) and np.isclose(self.layout.lz,
                                                                         self.box[2])):
            raise ValueError(f"layout must be a ColumnLayout of this box, got {layout!r}")
        self.radius = float(radius)
        self.pixels_per_a = self._scale()
        if color_by not in _DEFAULT_CLIM:
            raise ValueError(f"color_by must be 'speed' or 'density', got {color_by!r}")
        self.color_by = color_by
        clim = _DEFAULT_CLIM[color_by] if clim is None else clim
        clim = tuple(float(c) for c in clim)
        if len(clim) != 2 or not clim[0] < clim[1]:
            raise ValueError(f"clim must be (low, high) with low < high, got {clim!r}")
        self.clim = clim
        if resolution is None:
            resolution = 16 if 2 * self.radius * self.pixels_per_a >= _SMALL_SPHERE_PX else 6
        self.resolution = int(resolution)
        self.density_radius = float(density_radius)
        if not (np.isfinite(self.density_radius) and self.density_radius > 0):
            raise ValueError(f"density_radius must be a positive number, got {density_radius!r}")
        self._thread = threading.get_ident()

        # One white headlight: the default light kit has tinted lights, which
        # would tint the grey wall and shift the colormap colours.
        p = pv.Plotter(off_screen=True, window_size=self.window_size, lighting="none")
        p.add_light(pv.Light(light_type="headlight", intensity=1.0))
        p.set_background(BACKGROUND)
        p.ren_win.SetMultiSamples(int(multi_samples))
        self._plotter = p

        # A placeholder sphere outside the cell gives the actors a valid
        # scalar array; render() overwrites these meshes in place.
        seed = np.array([[-100.0, 0.0, -100.0]])
        self._mobile = sphere_glyphs(seed, self.radius, np.zeros(1), self.resolution)
        self._wall = sphere_glyphs(seed, self.radius, None, self.resolution)
        cmap = SPEED_CMAP if color_by == "speed" else DENSITY_CMAP
        self._mobile_actor = p.add_mesh(
            self._mobile, scalars="scalars", cmap=cmap, clim=self.clim,
            nan_color=NAN_COLOR, ambient=0.25, diffuse=0.8, specular=0.3,
            reset_camera=False, show_scalar_bar=False, name="mobile")
        title = ("speed / U0" if color_by == "speed" else
                 f"neighbours\nwithin {self.density_radius:g}a")
        if self.layout.n_columns == 1:
            p.add_scalar_bar(
                title=title, mapper=self._mobile_actor.mapper, vertical=True, n_labels=5,
                position_x=0.70, position_y=0.30, width=0.14, height=0.40,
                color="black", fmt="%.2g", title_font_size=14, label_font_size=12)
        else:
            # below the columns, across the picture
            h = self.window_size[1]
            bar = p.add_scalar_bar(
                title=title.replace("\n", " "), mapper=self._mobile_actor.mapper,
                vertical=False, n_labels=5, position_x=0.1, position_y=2.0 / h,
                width=0.8, height=(_BAR_PX - 4.0) / h, color="black", fmt="%.2g",
                title_font_size=12, label_font_size=11)
            bar.SetTextPositionToPrecedeScalarBar()
        self._wall_actor = p.add_mesh(
            self._wall, color=WALL_COLOR, ambient=0.25, diffuse=0.8,
            specular=0.1, reset_camera=False, name="wall")
        self._wall_actor.visibility = False
        # Smooth shading from the template's exact sphere normals, which the
        # meshes carry; pyvista's smooth_shading=True would instead insert a
        # normals filter that recomputes them every frame.
        for actor in (self._mobile_actor, self._wall_actor):
            actor.prop.interpolation = "gouraud"
        # The outline lies in front of the spheres (towards the camera) so a
        # sphere touching a face never hides it.
        self._outline_actor = p.add_mesh(
            _outline_mesh(self.layout, -(self.radius + 0.05)), color="black",
            line_width=2 if self.layout.n_columns == 1 else 1, reset_camera=False,
            name="outline")
        self._labels = self._add_column_labels() if self.layout.n_columns > 1 else []
        self._set_camera()
        self.n_frames = 0

    def _add_column_labels(self):
        """Each column's z range: its bottom z below it, its top z above it."""
        from vtkmodules.vtkRenderingCore import vtkTextActor

        lay, out = self.layout, []
        y = -(self.radius + 0.1)
        for k in range(lay.n_columns):
            lo, hi = lay.z_range(k)
            xc = k * lay.pitch + 0.5 * lay.lx
            for text, z, below in ((f"{lo:g}", 0.0, True), (f"{hi:g}", lay.height, False)):
                a = vtkTextActor()
                a.SetInput(text)
                tp = a.GetTextProperty()
                tp.SetFontSize(11)
                tp.SetColor(0.0, 0.0, 0.0)
                tp.SetJustificationToCentered()
                if below:
                    tp.SetVerticalJustificationToTop()
                else:
                    tp.SetVerticalJustificationToBottom()
                c = a.GetPositionCoordinate()
                c.SetCoordinateSystemToWorld()
                # 2 px off the column's edge
                dz = (-2.0 if below else 2.0) / self.pixels_per_a
                c.SetValue(xc, y, z + dz)
                self._plotter.renderer.AddViewProp(a)
                out.append(a)
        return out

    @property
    def column_labels(self):
        """The texts of the column labels, bottom and top of each column (none for one)."""
        return [a.GetInput() for a in self._labels]

    # -- camera -------------------------------------------------------------

    def _one_column_half_height(self):
        lx, _, lz = self.box
        w, h = self.window_size
        margin = 0.03 * lz + self.radius * 0.2
        return max(0.5 * lz + margin, 0.5 * (lx + 2 * margin) / 0.45 * h / w)

    def _scale(self):
        """Pixels per a of this window and layout (see :meth:`_set_camera`)."""
        if self.layout.n_columns == 1:
            return self.window_size[1] / (2.0 * self._one_column_half_height())
        return _column_scale(self.layout, *self.window_size[::-1])

    def _set_camera(self):
        """Parallel projection looking along +y, z up.

        One column: the cell plus a 3 % margin fills the height; if the
        window is too wide for that, the cell fills 45 % of the width
        instead. The cell centre is placed at 35 % of the width so the
        scalar bar fits on its right. Several columns: they fill the height
        between the label bands and the colour bar's band below, centred
        across the width.
        """
        lx, ly, lz = self.box
        w, h = self.window_size
        if self.layout.n_columns == 1:
            half_h = self._one_column_half_height()
            visible_w = 2 * half_h * w / h
            fx = 0.5 * lx + (0.5 - 0.35) * visible_w
            fz = 0.5 * lz
        else:
            s = self.pixels_per_a
            half_h = 0.5 * h / s
            fx = 0.5 * self.layout.width
            # the columns' bottom z' = 0 lies above the bar's and the labels' bands
            fz = half_h - (_BAR_PX + _LABEL_PX) / s
        cam = self._plotter.camera
        cam.focal_point = (fx, 0.0, fz)
        cam.position = (fx, -10.0 * (lz + ly), fz)
        cam.up = (0.0, 0.0, 1.0)
        cam.parallel_projection = True
        cam.parallel_scale = half_h
        cam.clipping_range = (1.0, 20.0 * (lz + ly))

    def world_to_pixel(self, x, z):
        """Image (row, column) of the point (x, 0, z), row 0 at the top.

        Parameters
        ----------
        x, z : float
            Point in the cell, in a (wrapped into it, then into its column).

        Returns
        -------
        (float, float)
            Row and column in pixels of the image :meth:`render` returns.
        """
        self._check_thread()
        if self.layout.n_columns == 1:
            xd, zd = float(x), float(z)
        else:
            d, _ = self.layout.place(np.array([[x, 0.0, z]], float))
            xd, zd = d[0, 0], d[0, 2]
        ren = self._plotter.renderer
        ren.SetWorldPoint(xd, 0.0, zd, 1.0)
        ren.WorldToDisplay()
        dx, dy, _ = ren.GetDisplayPoint()
        return self.window_size[1] - 1 - dy, dx

    # -- frames ---------------------------------------------------------------

    @property
    def plotter(self):
        """The owned :class:`pyvista.Plotter` (use from the owning thread)."""
        return self._plotter

    def _check_thread(self):
        if self._plotter is None:
            raise RuntimeError("ParticleRenderer is closed")
        if threading.get_ident() != self._thread:
            raise RuntimeError(
                "ParticleRenderer used from a thread other than the one that "
                "created it; its OpenGL context belongs to that thread")

    def _scalars(self, pos, vel):
        if self.color_by == "speed":
            if vel is None:
                return np.full(len(pos), np.nan)
            return np.linalg.norm(vel, axis=1)
        return local_density(pos, self.box, self.density_radius)

    def render(self, positions, velocities=None, wall_positions=None):
        """Draw one frame and return it.

        Parameters
        ----------
        positions : array_like, shape (N, 3)
            Mobile sphere centres, in a (wrapped into the cell here).
        velocities : array_like, shape (N, 3), optional
            Velocities in U0; without them and ``color_by="speed"`` the
            spheres are drawn in a neutral colour.
        wall_positions : array_like, shape (M, 3), optional
            Fixed wall sphere centres, drawn grey; None or M = 0 hides them.

        Returns
        -------
        numpy.ndarray, shape (H, W, 3), dtype uint8
            The RGB image, row 0 at the top.
        """
        self._check_thread()
        pos = _as_points("positions", positions)
        vel = _as_points("velocities", velocities, allow_none=True, n=len(pos))
        wall = _as_points("wall_positions", wall_positions, allow_none=True)

        new = sphere_glyphs(pos, self.radius, self._scalars(pos, vel),
                            self.resolution, box=self.box, layout=self.layout)
        self._mobile.copy_from(new, deep=False)
        if wall is not None and len(wall):
            self._wall.copy_from(sphere_glyphs(wall, self.radius, None,
                                               self.resolution, box=self.box,
                                               layout=self.layout),
                                 deep=False)
            self._wall_actor.visibility = True
        else:
            self._wall_actor.visibility = False
        # copy_from does not reset the mapper's range: keep the fixed clim.
        self._mobile_actor.mapper.scalar_range = self.clim
        self._plotter.render()
        img = self._plotter.screenshot(return_img=True)
        self.n_frames += 1
        return np.ascontiguousarray(img[..., :3], dtype=np.uint8)

    def close(self):
        """Release the window and its OpenGL context (idempotent)."""
        if self._plotter is not None:
            self._check_thread()
            self._plotter.close()
            self._plotter = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
        return False


def render_particles_image(positions, box, velocities=None, wall_positions=None, **kw):
    """Render one frame with a temporary :class:`ParticleRenderer`.

    Parameters
    ----------
    positions : array_like, shape (N, 3)
        Mobile sphere centres, in a.
    box : array_like, shape (3,)
        Periodic cell (Lx, Ly, Lz), in a.
    velocities : array_like, shape (N, 3), optional
        Velocities in U0.
    wall_positions : array_like, shape (M, 3), optional
        Fixed wall sphere centres, in a.
    **kw
        Passed to :class:`ParticleRenderer` (window_size, color_by, clim, ...).

    Returns
    -------
    numpy.ndarray, shape (H, W, 3), dtype uint8
    """
    with ParticleRenderer(box, **kw) as r:
        return r.render(positions, velocities, wall_positions)
