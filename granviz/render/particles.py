"""Off-screen PyVista pictures of the monolayer in the periodic pipe.

The cell is drawn as the paper's x-z plane: x horizontal, z vertical (gravity
points down the image), the camera looks along +y with a parallel projection,
so one unit of length is the same number of pixels everywhere. Lengths are in
sphere radii a, velocities in U0.

Two layers, as in pyvista's own examples:

- pure functions that turn arrays into meshes or per-sphere values
  (:func:`sphere_glyphs`, :func:`local_density`), testable without a window;
- :class:`ParticleRenderer`, which owns one :class:`pyvista.Plotter` and
  updates its actors in place every frame, and the one-shot
  :func:`render_particles_image`.

Rendering is off-screen (``pyvista.OFF_SCREEN``; VTK picks EGL when there is
no X display), so this module works on a headless server.
"""

from __future__ import annotations

import ctypes.util
import os
import threading

import numpy as np

# Without a display VTK first tries X, prints "bad X server connection" and
# then falls back to EGL. Where there is no DISPLAY but an EGL library,
# ask for EGL directly (before VTK loads); elsewhere leave VTK's own order.
if (not os.environ.get("DISPLAY") and "VTK_DEFAULT_OPENGL_WINDOW" not in os.environ
        and ctypes.util.find_library("EGL")):
    os.environ["VTK_DEFAULT_OPENGL_WINDOW"] = "vtkEGLRenderWindow"

import pyvista as pv  # noqa: E402  (after the EGL choice above)

__all__ = [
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


def sphere_glyphs(positions, radius=1.0, scalars=None, resolution=16, box=None):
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

    if b is not None and len(pos):
        centres, owner = _periodic_copies(pos, b, radius)
    else:
        centres, owner = pos, np.arange(len(pos))

    tpts, tnorm, ttri = _sphere_template(resolution)
    m, k = len(centres), len(tpts)
    pts = (centres[:, None, :] + radius * tpts[None, :, :]).reshape(-1, 3)
    if b is not None:
        np.clip(pts[:, 0], 0.0, b[0], out=pts[:, 0])
        np.clip(pts[:, 2], 0.0, b[2], out=pts[:, 2])
    tri = (ttri[None, :, :] + k * np.arange(m)[:, None, None]).reshape(-1, 3)
    faces = np.hstack([np.full((len(tri), 1), 3), tri]).ravel()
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
    kz = int(np.ceil(radius / lz)) + 1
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


def _outline_mesh(box, y):
    """Closed rectangle x in [0, Lx], z in [0, Lz] at height y (line cells)."""
    lx, lz = box[0], box[2]
    pts = np.array([[0, y, 0], [lx, y, 0], [lx, y, lz], [0, y, lz]], float)
    return pv.PolyData(pts, lines=np.array([5, 0, 1, 2, 3, 0]))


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
    resolution : int
        Sphere tessellation.
    density_radius : float
        Counting radius of :func:`local_density`, in a.
    multi_samples : int
        MSAA samples of the window. 0 (default) is about twice as fast with
        Mesa's software rasteriser; 4 or 8 gives smoother edges for stills.
    """

    def __init__(self, box, window_size=(260, 900), color_by="speed", clim=None,
                 radius=1.0, resolution=16, density_radius=4.0, multi_samples=0):
        self.box = _as_box(box)
        ws = tuple(window_size) if np.ndim(window_size) == 1 else ()
        if len(ws) != 2 or any(int(v) != v or v < 16 for v in ws):
            raise ValueError(f"window_size must be two integers >= 16, got {window_size!r}")
        self.window_size = (int(ws[0]), int(ws[1]))
        if color_by not in _DEFAULT_CLIM:
            raise ValueError(f"color_by must be 'speed' or 'density', got {color_by!r}")
        self.color_by = color_by
        clim = _DEFAULT_CLIM[color_by] if clim is None else clim
        clim = tuple(float(c) for c in clim)
        if len(clim) != 2 or not clim[0] < clim[1]:
            raise ValueError(f"clim must be (low, high) with low < high, got {clim!r}")
        self.clim = clim
        self.radius = float(radius)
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
        p.add_scalar_bar(
            title="speed / U0" if color_by == "speed" else
            f"neighbours\nwithin {self.density_radius:g}a",
            mapper=self._mobile_actor.mapper, vertical=True, n_labels=5,
            position_x=0.70, position_y=0.30, width=0.14, height=0.40,
            color="black", fmt="%.2g", title_font_size=14, label_font_size=12)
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
            _outline_mesh(self.box, -(self.radius + 0.05)), color="black",
            line_width=2, reset_camera=False, name="outline")
        self._set_camera()
        self.n_frames = 0

    # -- camera -------------------------------------------------------------

    def _set_camera(self):
        """Parallel projection looking along +y, z up, cell in the left part.

        The cell plus a 3 % margin fills the height; if the window is too wide
        for that, the cell fills 45 % of the width instead. The cell centre is
        placed at 35 % of the width so the scalar bar fits on its right.
        """
        lx, ly, lz = self.box
        w, h = self.window_size
        margin = 0.03 * lz + self.radius * 0.2
        half_h = 0.5 * lz + margin
        half_h = max(half_h, 0.5 * (lx + 2 * margin) / 0.45 * h / w)
        visible_w = 2 * half_h * w / h
        fx = 0.5 * lx + (0.5 - 0.35) * visible_w
        fz = 0.5 * lz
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
            Point in the cell, in a.

        Returns
        -------
        (float, float)
            Row and column in pixels of the image :meth:`render` returns.
        """
        self._check_thread()
        ren = self._plotter.renderer
        ren.SetWorldPoint(float(x), 0.0, float(z), 1.0)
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
                            self.resolution, box=self.box)
        self._mobile.copy_from(new, deep=False)
        if wall is not None and len(wall):
            self._wall.copy_from(sphere_glyphs(wall, self.radius, None,
                                               self.resolution, box=self.box),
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
