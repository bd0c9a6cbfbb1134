"""Off-screen rendering: meshes from arrays, local density, and the images.

Images are checked by pixel statistics rather than baseline files: the
checks say where a sphere must appear and which colours it may have, which
is what a wrong camera, orientation or colour mapping would break.
"""

import threading

import numpy as np
import pytest

from granviz.render.particles import (
    ParticleRenderer,
    best_layout,
    column_copies,
    column_layout,
    local_density,
    picture_size,
    render_particles_image,
    sphere_glyphs,
)

BOX = (6.0, 2.0, 80.0)
W, H = 260, 900


def colored(img, spread=30):
    """Mask of pixels with a clear hue (not white, grey or black)."""
    i = img.astype(int)
    return (i.max(-1) - i.min(-1)) > spread


def non_background(img):
    return np.any(img < 250, axis=-1)


def centroid(mask):
    rows, cols = np.nonzero(mask)
    return rows.mean(), cols.mean()


def monolayer(x, z):
    x, z = np.atleast_1d(x).astype(float), np.atleast_1d(z).astype(float)
    return np.c_[x, np.zeros_like(x), z]


@pytest.fixture(scope="module")
def renderer():
    r = ParticleRenderer(BOX, window_size=(W, H), color_by="speed")
    yield r
    r.close()


@pytest.fixture
def random_state():
    rng = np.random.default_rng(1)
    pos = monolayer(rng.uniform(0, 6, 30), rng.uniform(0, 80, 30))
    vel = np.c_[rng.normal(0, 0.2, 30), np.zeros(30), -rng.uniform(0, 1, 30)]
    return pos, vel


def cell_columns(r):
    """Columns strictly inside the cell outline (excludes the scalar bar)."""
    _, c0 = r.world_to_pixel(0.0, 40.0)
    _, c1 = r.world_to_pixel(BOX[0], 40.0)
    return int(np.ceil(c0)) + 2, int(np.floor(c1)) - 1


def in_cell(mask, r):
    """``mask`` with everything outside the cell's columns cleared."""
    c0, c1 = cell_columns(r)
    out = np.zeros_like(mask)
    out[:, c0:c1] = mask[:, c0:c1]
    return out


# -- pure functions ---------------------------------------------------------

def test_sphere_glyphs_points_radius_and_scalars():
    pos = monolayer([2.0, 3.0], [10.0, 50.0])
    mesh = sphere_glyphs(pos, radius=1.5, scalars=[0.25, 0.75], resolution=8)
    per = mesh.n_points // 2
    pts = np.asarray(mesh.points).reshape(2, per, 3)
    r = np.linalg.norm(pts - pos[:, None, :], axis=-1)
    np.testing.assert_allclose(r, 1.5, rtol=1e-6)
    sc = np.asarray(mesh.point_data["scalars"]).reshape(2, per)
    np.testing.assert_array_equal(sc[:, 0], [0.25, 0.75])
    assert np.all(sc == sc[:, :1])


def test_sphere_glyphs_periodic_images_are_clamped_to_cell():
    # x = 0.4 crosses the x = 0 face, z = 79.5 the z = Lz face: the sphere
    # needs images in x, in z and in the corner -> 4 copies.
    mesh = sphere_glyphs(monolayer(0.4, 79.5), resolution=8, box=BOX)
    one = sphere_glyphs(monolayer(3.0, 40.0), resolution=8, box=BOX).n_points
    assert mesh.n_points == 4 * one
    p = np.asarray(mesh.points)
    assert p[:, 0].min() >= 0.0 and p[:, 0].max() <= 6.0
    assert p[:, 2].min() >= 0.0 and p[:, 2].max() <= 80.0
    # the image near x = Lx reaches in to Lx - 0.6, the original out to 1.4
    assert np.isclose(p[p[:, 0] > 3, 0].min(), 6.0 - 0.6, atol=0.05)  # tessellation
    # unwrapped input gives the same mesh as wrapped input
    shifted = sphere_glyphs(monolayer(0.4 + 12.0, 79.5 - 80.0), resolution=8, box=BOX)
    np.testing.assert_allclose(np.asarray(shifted.points), p, atol=1e-9)


def test_sphere_glyphs_bad_input():
    with pytest.raises(ValueError, match="positions"):
        sphere_glyphs(np.zeros((4, 2)))
    with pytest.raises(ValueError, match="scalars"):
        sphere_glyphs(np.zeros((4, 3)), scalars=np.zeros(3))
    with pytest.raises(ValueError, match="radius"):
        sphere_glyphs(np.zeros((4, 3)), radius=-1)
    assert sphere_glyphs(np.zeros((0, 3))).n_points == 0


def test_local_density_hand_made_with_periodic_wrap():
    # Box 6 x 2 x 80, counting radius 4.
    # A (1, 1) and B (1, 78): dz = 3 through the z wrap.
    # C (5.5, 1): dx = -1.5 from A through the x wrap; from B sqrt(1.5^2 + 3^2) = 3.35.
    # D (0.5, 40) and E (4, 40): dx = 3.5 directly AND 2.5 through the wrap,
    # both < 4, so each sees the other twice (radius > Lx / 2).
    # F (3, 60): nearest other centre 20 away.
    pos = monolayer([1.0, 1.0, 5.5, 0.5, 4.0, 3.0], [1.0, 78.0, 1.0, 40.0, 40.0, 60.0])
    dens = local_density(pos, BOX, radius=4.0)
    np.testing.assert_array_equal(dens, [2, 2, 2, 2, 2, 0])
    # y is ignored: the monolayer density does not see y offsets or y-images
    pos_y = pos.copy()
    pos_y[:, 1] = [0.0, 1.0, -0.7, 0.3, 0.0, 0.9]
    np.testing.assert_array_equal(local_density(pos_y, BOX, radius=4.0), dens)
    # a smaller radius drops the pairs at distance > 3 (A-B, B-C, D-E direct)
    np.testing.assert_array_equal(local_density(pos, BOX, radius=3.0),
                                  [1, 0, 1, 1, 1, 0])


def test_local_density_matches_brute_force_image_sum():
    rng = np.random.default_rng(7)
    pos = monolayer(rng.uniform(0, 6, 25), rng.uniform(0, 80, 25))
    fast = local_density(pos, BOX, radius=4.0)
    slow = np.zeros(25)
    for i in range(25):
        for j in range(25):
            for ix in range(-3, 4):
                for iz in range(-2, 3):
                    if i == j and ix == 0 and iz == 0:
                        continue
                    dx = pos[j, 0] + 6 * ix - pos[i, 0]
                    dz = pos[j, 2] + 80 * iz - pos[i, 2]
                    slow[i] += dx * dx + dz * dz < 16.0
    np.testing.assert_array_equal(fast, slow)


def test_local_density_bad_input():
    with pytest.raises(ValueError, match="positions"):
        local_density(np.zeros((3, 3, 1)), BOX)
    with pytest.raises(ValueError, match="box"):
        local_density(np.zeros((3, 3)), (6.0, 80.0))


# -- renderer ---------------------------------------------------------------

def test_image_is_not_blank(renderer, random_state):
    pos, vel = random_state
    img = renderer.render(pos, vel, wall_positions=monolayer(np.zeros(40), 2.0 * np.arange(40)))
    assert img.shape == (H, W, 3) and img.dtype == np.uint8
    assert img.std() > 20
    frac = non_background(img).mean()
    # 30 + 40 spheres of ~11 px radius and the outline in 260 x 900 px:
    # about 10-25 % of the image; well below a flooded frame.
    assert 0.05 < frac < 0.4, frac


@pytest.mark.parametrize("x, z", [(3.0, 75.0), (3.0, 5.0), (1.5, 40.0), (4.5, 40.0)])
def test_sphere_lands_where_the_camera_says(renderer, x, z):
    img = renderer.render(monolayer(x, z), np.array([[0.0, 0.0, -0.5]]))
    row, col = centroid(in_cell(colored(img), renderer))
    exp_row, exp_col = renderer.world_to_pixel(x, z)
    assert abs(row - exp_row) < 3 and abs(col - exp_col) < 3
    # independent of world_to_pixel: z up the image, x to the right
    if z > 70:
        assert row < 0.15 * H
    if z < 10:
        assert row > 0.85 * H
    c0, c1 = cell_columns(renderer)
    mid = 0.5 * (c0 + c1)
    if x < 2:
        assert col < mid - 10
    if x > 4:
        assert col > mid + 10


def test_sphere_size_matches_parallel_projection(renderer):
    img = renderer.render(monolayer(3.0, 40.0), np.array([[0.0, 0.0, -0.5]]))
    r_top, _ = renderer.world_to_pixel(3.0, 41.0)
    r_bot, _ = renderer.world_to_pixel(3.0, 39.0)
    diameter = r_bot - r_top       # pixels per 2a, ~ 900 / 85.2 * 2 = 21
    mask = in_cell(colored(img), renderer)
    extent = np.nonzero(mask.any(axis=1))[0]
    assert abs((extent[-1] - extent[0] + 1) - diameter) <= 3


def test_sphere_crossing_the_bottom_reappears_at_the_top(renderer):
    img = renderer.render(monolayer(3.0, 0.4), np.array([[0.0, 0.0, -0.5]]))
    mask = in_cell(colored(img), renderer)
    rows = np.nonzero(mask.any(axis=1))[0]
    top, _ = renderer.world_to_pixel(3.0, 80.0)
    bottom, _ = renderer.world_to_pixel(3.0, 0.0)
    assert rows.min() < top + 10 and rows.max() > bottom - 10
    # nothing is drawn outside the cell in z
    assert rows.min() >= top - 2 and rows.max() <= bottom + 2


def test_speed_colouring_follows_velocities(renderer):
    pos = monolayer([2.0, 4.0], [30.0, 50.0])
    slow = renderer.render(pos, np.array([[0, 0, -0.05], [0, 0, -0.05]]))
    fast = renderer.render(pos, np.array([[0, 0, -0.95], [0, 0, -0.95]]))
    ms, mf = in_cell(colored(slow), renderer), in_cell(colored(fast), renderer)
    assert abs(ms.sum() - mf.sum()) < 0.2 * ms.sum()    # same spheres
    s = np.median(slow[ms].astype(int), axis=0)
    f = np.median(fast[mf].astype(int), axis=0)
    # viridis: low end purple (B > R, G), high end yellow (R, G >> B)
    assert s[2] > s[0] and s[2] > s[1]
    assert f[0] > f[2] + 80 and f[1] > f[2] + 80
    # the same pixels change colour with the speed
    both = ms & mf
    assert np.abs(slow[both].astype(int) - fast[both].astype(int)).mean() > 60


def test_wall_spheres_are_grey(renderer):
    wall = monolayer(np.full(6, 3.0), 20.0 + 2.0 * np.arange(6))
    img = renderer.render(monolayer(3.0, 60.0), np.array([[0, 0, -0.5]]), wall)
    c0, c1 = cell_columns(renderer)
    r0, _ = renderer.world_to_pixel(3.0, 30.5)
    r1, _ = renderer.world_to_pixel(3.0, 19.5)
    region = img[int(r0) + 2:int(r1) - 2, c0:c1].astype(int)
    drawn = np.any(region < 250, axis=-1)
    assert drawn.mean() > 0.2
    spread = region.max(-1) - region.min(-1)
    assert np.all(spread[drawn] <= 6)
    # the mobile sphere is coloured, not grey
    assert in_cell(colored(img), renderer).sum() > 200
    # no wall given -> the wall actor is hidden again
    img2 = renderer.render(monolayer(3.0, 60.0), np.array([[0, 0, -0.5]]))
    assert not np.any(img2[int(r0) + 2:int(r1) - 2, c0:c1] < 250)


def test_repeated_render_reuses_plotter_and_actors(renderer, random_state):
    pos, vel = random_state
    plotter = renderer.plotter
    renderer.render(pos, vel)
    n_actors = len(plotter.renderer.actors)
    frames = renderer.n_frames
    for k, n in enumerate([30, 15, 0, 30]):
        wall = monolayer(np.zeros(5), 2.0 * np.arange(5)) if k % 2 else None
        renderer.render(pos[:n] + [0, 0, k], vel[:n], wall)
        assert len(plotter.renderer.actors) == n_actors
    assert renderer.plotter is plotter
    assert renderer.n_frames == frames + 4


def test_velocities_none_gives_neutral_colour(renderer):
    img = renderer.render(monolayer(3.0, 40.0))
    m = in_cell(non_background(img), renderer)
    px = np.median(img[m].astype(int), axis=0)
    # blue-grey NaN colour (0.70, 0.76, 0.86), shaded: B > G > R, and far
    # less saturated than any viridis colour (spread of 83 or more)
    assert px[2] > px[1] > px[0] and px[2] - px[0] < 40 and px.min() > 60


def test_render_bad_input(renderer):
    with pytest.raises(ValueError, match="positions"):
        renderer.render(np.zeros((5, 2)))
    with pytest.raises(ValueError, match="velocities"):
        renderer.render(np.zeros((5, 3)), np.zeros((4, 3)))
    with pytest.raises(ValueError, match="wall_positions"):
        renderer.render(np.zeros((5, 3)), None, np.zeros(3))
    with pytest.raises(ValueError, match="positions"):
        renderer.render(np.full((5, 3), np.nan))


def test_constructor_bad_input():
    with pytest.raises(ValueError, match="color_by"):
        ParticleRenderer(BOX, color_by="colour")
    with pytest.raises(ValueError, match="box"):
        ParticleRenderer((6.0, -2.0, 80.0))
    with pytest.raises(ValueError, match="clim"):
        ParticleRenderer(BOX, clim=(1.0, 0.0))
    with pytest.raises(ValueError, match="window_size"):
        ParticleRenderer(BOX, window_size=(260,))
    with pytest.raises(ValueError, match="density_radius"):
        ParticleRenderer(BOX, density_radius=0.0)


def test_other_thread_is_refused(renderer):
    errors = []

    def worker():
        try:
            renderer.render(monolayer(3.0, 40.0))
        except RuntimeError as e:
            errors.append(str(e))

    t = threading.Thread(target=worker)
    t.start()
    t.join()
    assert len(errors) == 1 and "thread" in errors[0]


def test_density_colouring_and_one_shot_image():
    # a tight cluster of 5 around z = 40 and one isolated sphere at z = 10
    pos = monolayer([1.5, 3.5, 1.5, 3.5, 2.5, 3.0], [39.0, 39.0, 41.0, 41.0, 43.0, 10.0])
    img = render_particles_image(pos, BOX, color_by="density", clim=(0.0, 4.0),
                                 window_size=(W, H))
    assert img.shape == (H, W, 3)
    r = ParticleRenderer(BOX, window_size=(W, H), color_by="density", clim=(0.0, 4.0))
    try:
        assert np.array_equal(r.render(pos), img)
        ri, ci = r.world_to_pixel(3.0, 10.0)
        rc, cc = r.world_to_pixel(2.5, 39.0)
    finally:
        r.close()
    iso = img[int(ri) - 3:int(ri) + 4, int(ci) - 3:int(ci) + 4].reshape(-1, 3).astype(int)
    clu = img[int(rc) - 3:int(rc) + 4, int(cc) - 20:int(cc) + 20].reshape(-1, 3).astype(int)
    clu = clu[colored(clu[None])[0]]
    # plasma: 0 neighbours is dark blue, 4 (= clim top) is yellow
    iso_m, clu_m = np.median(iso, axis=0), np.median(clu, axis=0)
    assert iso_m[2] > iso_m[1] and iso_m[0] < 120
    assert clu_m[0] > iso_m[0] + 80
    with pytest.raises(RuntimeError, match="closed"):
        r.render(pos)
    r.close()   # idempotent


# -- long pipes in columns -----------------------------------------------------

LONG = (6.0, 2.0, 1280.0)
#: The dashboard's particle panel: 576 px high, at most 240 px wide (app.widgets).
PANEL_H, PANEL_MAX_W = 576, 240


def test_long_pipes_are_drawn_in_the_columns_that_show_spheres_largest():
    assert best_layout(BOX, (200, PANEL_H)).n_columns == 1          # the paper's cell
    lay = best_layout(LONG, picture_size(LONG, PANEL_H, 200, PANEL_MAX_W))
    assert (lay.n_columns, lay.height, lay.gap, lay.pitch) == (8, 160.0, 3.0, 9.0)
    short = (6.0, 2.0, 320.0)
    lay4 = best_layout(short, picture_size(short, PANEL_H, 200, PANEL_MAX_W))
    assert (lay4.n_columns, lay4.height) == (4, 80.0)
    w, h = picture_size(LONG, PANEL_H, 200, PANEL_MAX_W)
    assert h == PANEL_H and 200 <= w <= PANEL_MAX_W
    # one column asks for nothing wider than it was given
    assert picture_size(BOX, PANEL_H, 200, PANEL_MAX_W) == (200, PANEL_H)
    with pytest.raises(ValueError, match="n_columns"):
        column_layout(LONG, 0)


def test_every_sphere_is_placed_once_in_its_column_at_its_offset():
    lay = column_layout(LONG, 8)
    rng = np.random.default_rng(3)
    x, z = rng.uniform(0, 6, 480), rng.uniform(0, 1280, 480)
    z[:4] = [0.0, 159.999, 160.0, 1279.999]                          # column edges
    # unwrapped input (a few periods off) is placed like the wrapped one
    pos = monolayer(x + 6.0 * rng.integers(-2, 3, 480), z + 1280.0 * rng.integers(-2, 3, 480))
    drawn, col = lay.place(pos)
    assert drawn.shape == (480, 3) and col.shape == (480,)
    for i in range(480):
        # brute force: the one column whose z range holds the sphere
        hits = [k for k in range(8) if k * 160.0 <= z[i] < (k + 1) * 160.0]
        assert hits == [col[i]]
        assert drawn[i, 2] == pytest.approx(z[i] - 160.0 * col[i], abs=1e-9)
        assert drawn[i, 0] == pytest.approx(x[i] + 9.0 * col[i], abs=1e-9)
    assert np.all((drawn[:, 2] >= 0) & (drawn[:, 2] < 160.0))
    assert list(col[:4]) == [0, 0, 1, 7]
    # column_copies starts with exactly these placements, one per sphere, in order
    d2, owner, col2 = column_copies(pos, LONG, 1.0, lay)
    np.testing.assert_allclose(d2[:480], drawn, atol=1e-9)
    assert np.array_equal(owner[:480], np.arange(480)) and np.array_equal(col2[:480], col)
    assert np.all(np.bincount(owner, minlength=480) >= 1)


def test_spheres_at_column_edges_continue_in_the_neighbouring_column():
    lay = column_layout(LONG, 8)
    pos = monolayer([3.0, 3.0, 3.0, 0.4], [80.0, 160.5, 1279.5, 500.0])
    drawn, owner, col = column_copies(pos, LONG, 1.0, lay)
    copies = {i: sorted(zip(col[owner == i].tolist(), np.round(drawn[owner == i], 6)[:, [0, 2]]
                              .tolist())) for i in range(4)}
    # mid-column: drawn once
    assert copies[0] == [(0, [3.0, 80.0])]
    # just above the edge z = 160: column 1 at its bottom, and its lower half
    # at the top of column 0 (to be cut at z' = 160 there)
    assert copies[1] == [(0, [3.0, 160.5]), (1, [12.0, 0.5])]
    # just below Lz: top of the last column, and across the period at the
    # bottom of the first one
    assert copies[2] == [(0, [3.0, -0.5]), (7, [66.0, 159.5])]
    # across the x face: its image on the other side of its own column (3)
    assert copies[3] == [(3, [27.4, 20.0]), (3, [33.4, 20.0])]
    # glyphs: each copy cut to its own column's rectangle
    mesh = sphere_glyphs(pos, resolution=8, box=LONG, layout=lay)
    per = sphere_glyphs(monolayer(3.0, 40.0), resolution=8).n_points
    pts = np.asarray(mesh.points).reshape(len(col), per, 3)
    x0 = 9.0 * col[:, None]
    assert np.all((pts[..., 0] >= x0 - 1e-9) & (pts[..., 0] <= x0 + 6.0 + 1e-9))
    assert np.all((pts[..., 2] >= -1e-9) & (pts[..., 2] <= 160.0 + 1e-9))
    with pytest.raises(ValueError, match="layout"):
        sphere_glyphs(pos, layout=lay)


def test_long_pipe_picture_puts_each_sphere_in_its_column_and_labels_them():
    size = picture_size(LONG, PANEL_H, 200, PANEL_MAX_W)
    r = ParticleRenderer(LONG, window_size=size)
    try:
        assert r.layout.n_columns == 8 and r.resolution == 6      # spheres ~6 px across
        assert r.column_labels[:4] == ["0", "160", "160", "320"]
        assert r.column_labels[-1] == "1280"
        # the columns lie inside the picture, side by side, left to right in z
        _, left = r.world_to_pixel(0.0, 80.0)
        _, right = r.world_to_pixel(6.0, 1200.0)
        assert 0 < left < right < size[0]
        for z in (5.0, 475.0, 1000.0, 1275.0):
            img = r.render(monolayer(3.0, z), np.array([[0.0, 0.0, -0.5]]))
            assert img.shape == (PANEL_H, size[0], 3)
            k = int(z // 160.0)
            row, col = centroid(colored(img[:PANEL_H - 60]))          # above the colour bar
            exp_row, exp_col = r.world_to_pixel(3.0, z)
            assert abs(row - exp_row) < 2 and abs(col - exp_col) < 2
            # independent of world_to_pixel: column k's centre, z' = z - 160 k up from
            # the columns' common bottom
            _, c_left = r.world_to_pixel(0.0, 1.0)
            bottom, _ = r.world_to_pixel(3.0, 0.0)
            s = r.pixels_per_a
            assert abs(col - (c_left + (9.0 * k + 3.0) * s)) < 2
            assert abs(row - (bottom - (z - 160.0 * k) * s)) < 2
    finally:
        r.close()
