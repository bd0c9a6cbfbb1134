"""The pipe path (sim.pipe) against the dense direct-Ewald path."""

import math

import numpy as np
import pytest

from sim import SimParams, Simulation, ewald
from sim.hydro import HydroError, terminal_velocities
from sim.pipe import PipeSolver, mean_mode, pipe_table
from sim.placement import random_placement, wall_positions

DENSITY = 0.375  # spheres per unit length, the paper's N / Lz = 30 / 80


def _box(n):
    return (6.0, 2.0, n / DENSITY)


def _pos3(xz):
    return np.column_stack([xz[:, 0], np.zeros(len(xz)), xz[:, 1]])


def _clustered(n, seed):
    """A chain of 6 touching spheres (gap 1e-6) along z, a near-contact pair
    across z = 0 (gap 1e-4), side-by-side pair (gap 1e-6) and random others."""
    box = _box(n)
    g = 1e-6
    chain = np.column_stack([np.full(6, 3.0), 10.0 + (2.0 + g) * np.arange(6)])
    across = np.array([[1.0, 0.5], [1.0, box[2] - 1.5 - 1e-4]])
    side = np.array([[0.5, 40.0], [2.5 + g, 40.0]])
    fixed = np.vstack([chain, across, side])
    rest = random_placement(n - len(fixed), box, seed, wall=fixed)
    return np.vstack([fixed, rest])


def test_mean_mode_closed_form_equals_its_fourier_series():
    # (6 pi / V) sum_{j != 0} cos(k dz) (sin k / k)^2 / k^2, k = 2 pi j / Lz,
    # summed to j = 2e5: the tail, ~ (6 pi / V) (Lz / 2 pi)^4 / (3 j^3), is
    # 2e-11 at Lz = 800 (measured difference 2.1e-11, relative 2e-13)
    for lz in (80.0, 800.0):
        box = (6.0, 2.0, lz)
        dz = np.array([0.0, 0.3, 1.0, 1.99, 2.0, 2.5, 7.0, 33.0, lz / 2])
        k = 2 * np.pi * np.arange(1, 200001) / lz
        w = (np.sin(k) / k) ** 2 / k ** 2
        series = 2 * 6 * np.pi / (6.0 * 2.0 * lz) * np.array([np.sum(np.cos(k * d) * w)
                                                              for d in dz])
        mm = mean_mode(dz, box)
        assert np.max(np.abs(mm - series) / np.abs(mm)) < 1e-12
        # periodic and even
        np.testing.assert_allclose(mean_mode(-dz + 3 * lz, box), mean_mode(dz, box),
                                   rtol=0, atol=1e-12)


def test_mean_mode_is_the_whole_pair_mobility_far_along_the_pipe():
    # direct Ewald sum (tol 1e-13): beyond |dz| = 30 the remainder is below
    # 1e-12 (measured 5.4e-13 at 30), so M_xx = M_yy = m(dz), M_zz = M_xz = 0
    box = (6.0, 2.0, 160.0)
    dz = np.array([30.0, 41.5, 80.0])
    for dx in (0.0, 1.3, 3.0):
        d = np.column_stack([np.full(3, dx), np.zeros(3), dz])
        m = ewald.periodic_pair_tensors(d, box, tol=1e-13)
        mm = mean_mode(dz, box)
        assert np.max(np.abs(m[:, 0, 0] - mm)) < 1e-10
        assert np.max(np.abs(m[:, 1, 1] - mm)) < 1e-10
        assert np.max(np.abs(m[:, 2, 2])) < 1e-10
        assert np.max(np.abs(m[:, 0, 2])) < 1e-10


def test_cut_off_follows_the_tolerance_and_not_the_pipe_length():
    cuts = [pipe_table(6.0, 2.0, tol).z_cut for tol in (1e-8, 1e-10, 1e-12)]
    # the remainder falls by exp(-2 pi / 6) ~ 0.35 per a: ~2.2 a per decade
    assert cuts[0] < cuts[1] < cuts[2]
    assert 3.0 < cuts[1] - cuts[0] < 6.0 and 3.0 < cuts[2] - cuts[1] < 6.0
    t = pipe_table(6.0, 2.0, 1e-10)
    assert t.max_remainder_at_cut <= 1e-10


@pytest.mark.parametrize("n", [30, 120])
def test_pipe_mobility_matrix_matches_the_direct_ewald_sum(n):
    box = _box(n)
    xz = random_placement(n, box, 3)
    from sim.mobility import inplane_from_full
    md = inplane_from_full(ewald.periodic_mobility(_pos3(xz), box, tol=1e-12))
    mp = PipeSolver(box, "sd", n).mobility_matrix(xz)
    # table interpolation at spacing 0.05 (measured 2e-8) plus the dropped
    # remainder beyond z_cut (<= 1e-10 per pair)
    assert np.max(np.abs(mp - md)) < 1e-7


CASES = [(30, "random"), (120, "random"), (300, "random"), (30, "clustered"),
         (120, "clustered"), (300, "clustered"), (30, "wall"), (120, "wall")]


@pytest.mark.parametrize("hydro", ["rpy", "sd"])
@pytest.mark.parametrize("n, kind", CASES)
def test_pipe_terminal_velocities_match_the_dense_direct_ewald_path(n, kind, hydro):
    box = _box(n)
    fixed = np.zeros(n, bool)
    if kind == "random":
        xz = random_placement(n, box, n)
    elif kind == "clustered":
        xz = _clustered(n, n)
    else:
        w = wall_positions(box)
        xz = np.vstack([random_placement(n, box, n, wall=w), w])
        fixed = np.r_[fixed, np.ones(len(w), bool)]
    pos = _pos3(xz)
    v_dense = terminal_velocities(pos, box, hydro, fixed=fixed, method="direct")
    v_pipe = terminal_velocities(pos, box, hydro, fixed=fixed, method="pipe")
    assert np.max(np.abs(v_pipe - v_dense)) < 1e-6
    assert np.all(v_pipe[fixed] == 0.0)


def _plug(n_rows, gap):
    """Hexagonal plug filling the cross-section: rows of 3 touching across x
    (and across the periodic x boundary), rows at surface gap ``gap``."""
    h = math.sqrt((2.0 + gap) ** 2 - 1.0)
    pts = []
    for r in range(n_rows):
        for c in range(3):
            pts.append([(2.0 * c + (r % 2)) % 6.0, 100.0 + r * h])
    return np.array(pts)


@pytest.mark.parametrize("kind", ["chain", "plug"])
def test_tight_clusters_are_solved_and_settle_as_one_body(kind):
    n = 120
    box = _box(n)
    if kind == "chain":
        cl = np.column_stack([np.full(20, 3.0), 50.0 + (2.0 + 1e-6) * np.arange(20)])
    else:
        cl = _plug(17, 1e-6)[:50]
    rest = random_placement(n - len(cl), box, 7, wall=cl + [0.0, 0.0])
    xz = np.vstack([cl, rest])
    ps = PipeSolver(box, "sd", n)
    v = ps.terminal_velocities(xz)
    # measured: the chain to 1e-10; the plug meets the backward-error test
    # first (1.5e-15 at a relative residual of 1.7e-10, 7 applications)
    assert ps.last["residual"] <= 1e-10 or ps.last["backward_error"] <= 1e-14
    assert ps.last["iterations"] >= 1
    assert np.all(np.isfinite(v))
    k = len(cl)
    # the touching spheres move (nearly) rigidly: their z speeds agree to
    # a few gap_min (lubrication ~ 1/gap resists any relative motion)
    assert np.ptp(v[:k, 1]) < 1e-4 * np.max(np.abs(v[:k, 1]))
    v_dense = terminal_velocities(_pos3(xz), box, "sd", method="direct")
    assert np.max(np.abs(v - v_dense[:, [0, 2]])) < 1e-6


def test_a_stiff_plug_below_the_residual_floor_is_accepted_by_its_backward_error():
    # 240 spheres in 80 rows at gap 1e-6: lubrication ~ 1/gap, and the
    # residual of T G = F cannot be computed below ~eps ||L|| ||v||
    n = 300
    box = _box(n)
    cl = _plug(80, 1e-6)
    xz = np.vstack([cl, random_placement(n - len(cl), box, 7, wall=cl)])
    # the relative-residual test alone: GMRES stagnates (measured 1.53e-10
    # after 197 applications, backward error 9.8e-16 all along)
    with pytest.raises(HydroError, match=r"relative residual 1\.\d+e-10 .* backward error"):
        PipeSolver(box, "sd", n, btol=0.0).terminal_velocities(xz)
    ps = PipeSolver(box, "sd", n)
    v = ps.terminal_velocities(xz)
    assert ps.last["stop"] == "backward error" and ps.n_floor == 1
    assert ps.last["backward_error"] <= 1e-14 and 1e-10 < ps.last["residual"] < 1e-8
    assert ps.last["iterations"] < 20  # measured 7
    v_dense = terminal_velocities(_pos3(xz), box, "sd", method="direct")
    assert np.max(np.abs(v - v_dense[:, [0, 2]])) < 1e-6
    # a dilute system: || |T| |G| || ~ ||F||, the residual test decides
    ps = PipeSolver(box, "sd", n)
    ps.terminal_velocities(random_placement(n, box, 3))
    assert ps.last["stop"] == "residual" and ps.last["residual"] <= 1e-10 and ps.n_floor == 0


def test_rpy_settling_kernel_equals_the_mobility_product():
    n = 120
    box = _box(n)
    xz = random_placement(n, box, 11)
    ps = PipeSolver(box, "rpy", n)
    f = np.zeros(2 * n)
    f[1::2] = -1.0
    v = ps.terminal_velocities(xz)
    np.testing.assert_allclose(v.ravel(), ps.mobility_matrix(xz) @ f, rtol=0, atol=1e-12)


def test_a_solve_that_does_not_converge_is_a_hydro_error():
    # a preconditioner without most of the far field, one iteration allowed
    n = 120
    box = _box(n)
    xz = _clustered(n, 1)
    ps = PipeSolver(box, "sd", n, z_precond=3.0, maxiter=1)
    with pytest.raises(HydroError, match="did not converge: relative residual"):
        ps.terminal_velocities(xz)
    # a preconditioner with the pairs within 6 a gets there by GMRES
    # (measured: 40 iterations on this clustered configuration; within 3 a
    # it stagnates at a relative residual of 1.4e-10)
    ps = PipeSolver(box, "sd", n, z_precond=6.0, maxiter=100)
    v = ps.terminal_velocities(xz)
    assert ps.last["residual"] <= 1e-10 and ps.last["iterations"] > 1
    v_exact = PipeSolver(box, "sd", n).terminal_velocities(xz)
    assert np.max(np.abs(v - v_exact)) < 1e-8


def test_bad_input_is_a_one_line_value_error():
    pos = _pos3(random_placement(10, (20.0, 2.0, 200.0), 0))
    with pytest.raises(ValueError, match="too wide for the pipe path.*method='dense'"):
        terminal_velocities(pos, (20.0, 2.0, 200.0), "sd", method="pipe")
    pos = _pos3(random_placement(10, (6.0, 2.0, 40.0), 0))
    with pytest.raises(ValueError, match="shorter than twice.*method='dense'"):
        terminal_velocities(pos, (6.0, 2.0, 40.0), "sd", method="pipe")
    with pytest.raises(ValueError, match="method must be one of"):
        terminal_velocities(pos, (6.0, 2.0, 40.0), "sd", method="sparse")
    with pytest.raises(ValueError, match="hydro_method"):
        SimParams(hydro_method="fast")


def test_simulation_steps_on_the_pipe_path_and_auto_keeps_the_paper_cell_dense():
    assert Simulation(SimParams.preset("b"))._hydro.method == "table"
    n = 120
    p = SimParams(n=n, box=_box(n), hydro="sd", st=10.0, hydro_method="pipe", wall=True)
    s = Simulation(p)
    assert s._hydro.method == "pipe"
    vt = s.terminal_velocities()
    s_dense = Simulation(p.replace(hydro_method="dense"), positions=s.positions)
    assert np.max(np.abs(vt - s_dense.terminal_velocities())) < 1e-6
    s.step(3)
    assert s.step_count == 3 and np.all(np.isfinite(s.positions))


def test_mean_field_equals_the_closed_form_sum_over_every_pair():
    # psi_k = sum_j g_j G(z_k - z_j), G(u) = u^2 / (2 Lz) - |u| / 2 + Lz / 12
    # (module doc, item 1), summed directly; coincident z (side-by-side
    # spheres, h = 0) included
    from sim.pipe import _mean_field
    rng = np.random.default_rng(4)
    lz = 800.0
    z = np.sort(rng.uniform(0.0, lz, 200))
    z[50] = z[49]
    z = np.concatenate([z[37:], z[:37] + lz])  # a z order that starts mid-pipe, as the solver's
    g = rng.normal(size=z.size)
    u = z[:, None] - z[None, :]
    direct = (u * u / (2 * lz) - np.abs(u) / 2 + lz / 12) @ g
    psi = _mean_field(z, lz, g, np.empty(z.size))
    assert np.max(np.abs(psi - direct)) < 1e-11 * np.max(np.abs(direct))


def _preconditioner_system(xz, n_mobile, box, z_precond):
    """The skyline and the sparse (CSR) assembly of one preconditioner, both dense."""
    import scipy.sparse as sp

    from sim import pipe
    ps = PipeSolver(box, "sd", n_mobile)
    order, x, z, pi, pj, mob = ps.pairs(xz)
    lub = np.zeros((len(pi), 6))
    pipe._pair_lubrication(x, z, pi, pj, *box, ps.r_lub, ps.gap_min, lub)
    fixed = order >= n_mobile
    near, lubp, _ = pipe._precondition_pairs(z, pi, pj, lub, z_precond, True)
    cm = 6 * np.pi / (box[0] * box[1])
    t = ps.table
    f, lptr, g, uptr, val = pipe._sky_assemble(z, box[2], cm, fixed, pi, pj, mob, near, lub,
                                               lubp, t.self_xx, t.self_zz, ps.lub_self, True)
    size = len(f)
    sky = np.diag(val[uptr[-1]:].copy())
    for p in range(size):
        sky[p, f[p]:p] = val[lptr[p]:lptr[p + 1]]
        sky[g[p]:p, p] = val[uptr[p]:uptr[p + 1]]
    ip, ix, dv = pipe._assemble_reduced(z, box[2], cm, fixed, pi, pj, mob, near, t.self_xx,
                                        t.self_zz, np.where(lubp[:, None], lub, 0.0),
                                        ps.lub_self, True)
    a = sp.csr_matrix((dv, ix, ip), shape=(size, size)).toarray()
    n4 = size - 1
    rows = [pipe._sky_row(i, n4) for i in range(size)]
    cols = [pipe._sky_col(i, n4) for i in range(size)]
    ref = np.zeros_like(a)
    ref[np.ix_(rows, cols)] = a
    return sky, ref, (f, lptr, g, uptr, val)


@pytest.mark.parametrize("kind", ["random", "clustered", "wall"])
def test_skyline_preconditioner_is_the_sparse_augmented_system_and_its_lu_solves_it(kind):
    n = 60
    box = _box(n)
    if kind == "random":
        xz, nm = random_placement(n, box, 2), n
    elif kind == "clustered":
        xz, nm = _clustered(n, 2), n
    else:
        w = wall_positions(box)
        xz, nm = np.vstack([random_placement(n, box, 2, wall=w), w]), n
    from sim import pipe
    sky, ref, fac = _preconditioner_system(xz, nm, box, 8.0)
    # the same entries (sums of the same products, in another order)
    assert np.max(np.abs(sky - ref)) < 1e-12 * np.max(np.abs(ref))
    assert np.count_nonzero(ref) > 10 * len(ref)
    # LU without pivoting inside the envelope is backward stable here:
    # measured ||A x - b|| / (||A|| ||x||) = 1e-15 (random, wall) and 2e-17
    # (clustered, cond 2.4e7), as LAPACK's partially pivoted solve
    assert pipe._sky_lu(*fac) == -1
    rhs = np.random.default_rng(0).normal(size=len(ref))
    x = pipe._sky_solve(*fac, rhs.copy())
    assert np.linalg.norm(ref @ x - rhs) < 1e-14 * np.linalg.norm(ref, 2) * np.linalg.norm(x)


@pytest.mark.parametrize("kind", ["random", "wall"])
def test_force_balance_operator_equals_the_dense_product(kind):
    # T G: mobile rows G + L v (v = M G, fixed partners' v left out), fixed
    # rows v; against the pipe path's own dense M and the dense lubrication
    # of sim.resistance (which the pipe path's pair lubrication equals)
    from sim import pipe
    from sim.resistance import add_lubrication
    n = 60
    box = _box(n)
    if kind == "random":
        xz, nm = random_placement(n, box, 8), n
    else:
        w = wall_positions(box)
        xz, nm = np.vstack([random_placement(n, box, 8, wall=w), w]), n
    n_all = len(xz)
    ps = PipeSolver(box, "sd", nm)
    m = ps.mobility_matrix(xz)
    lub_dense = np.zeros((2 * n_all, 2 * n_all))
    add_lubrication(lub_dense, xz, box[1], box[0], box[2], ps.r_lub, ps.gap_min)
    mob_rows = np.arange(2 * nm)
    t_dense = m.copy()
    t_dense[mob_rows] = np.eye(2 * n_all)[mob_rows] + lub_dense[np.ix_(mob_rows, mob_rows)] \
        @ m[mob_rows]
    g_in = np.random.default_rng(1).normal(size=2 * n_all)
    order, x, z, pi, pj, mob = ps.pairs(xz)
    lub = np.zeros((len(pi), 6))
    pipe._pair_lubrication(x, z, pi, pj, *box, ps.r_lub, ps.gap_min, lub)
    lq = pipe._precondition_pairs(z, pi, pj, lub, 0.0, True)[2]
    g_sorted = g_in.reshape(-1, 2)[order].ravel()
    t = ps.table
    out = pipe._apply_op(g_sorted, z, box[2], 6 * np.pi / 12, t.self_xx, t.self_zz, pi, pj,
                         mob, lq, lub, ps.lub_self, order >= nm, True, np.empty(n_all),
                         np.empty((n_all, 2)), np.empty(2 * n_all))
    got = np.empty((n_all, 2))
    got[order] = out.reshape(-1, 2)
    want = t_dense @ g_in
    assert np.max(np.abs(got.ravel() - want)) < 1e-10 * np.max(np.abs(want))


def test_the_sparse_lu_fallback_takes_over_when_the_skyline_gmres_falls_short():
    # no far-field pair in the preconditioner: GMRES needs more than the 7
    # applications it gets of 12 (FALLBACK_RESERVE = 5 are kept back), the
    # exact sparse LU then converges in 1-2 (measured: 8 in all)
    n = 120
    box = _box(n)
    xz = _clustered(n, n)
    ps = PipeSolver(box, "sd", n, z_precond=0.0, maxiter=12)
    v = ps.terminal_velocities(xz)
    assert ps.last["lu"] == "fast" and ps.last["residual"] <= 1e-10
    v_dense = terminal_velocities(_pos3(xz), box, "sd", method="direct")
    assert np.max(np.abs(v - v_dense[:, [0, 2]])) < 1e-6


def test_one_sphere_takes_the_fallback_and_two_the_skyline():
    # the skyline order needs two spheres; one is served by the sparse LU
    box = (6.0, 2.0, 80.0)
    for n, served in ((1, "fast"), (2, "skyline")):
        xz = random_placement(n, box, 5)
        ps = PipeSolver(box, "sd", n)
        v = ps.terminal_velocities(xz)
        assert ps.last["lu"] == served
        v_dense = terminal_velocities(_pos3(xz), box, "sd", method="direct")
        assert np.max(np.abs(v - v_dense[:, [0, 2]])) < 1e-6


def test_the_schwarz_patch_at_the_cut_saves_iterations_with_the_wall():
    # the wall column crosses every cut, so its pairs wrap; the patch's
    # exact solve brings GMRES from 9 to 5 applications (measured) and
    # changes nothing beyond the tolerance
    n = 120
    box = _box(n)
    w = wall_positions(box)
    xz = np.vstack([random_placement(n, box, n, wall=w), w])
    with_patch = PipeSolver(box, "sd", n)
    without = PipeSolver(box, "sd", n, patch_reach=0.0)
    v1 = with_patch.terminal_velocities(xz)
    v0 = without.terminal_velocities(xz)
    assert with_patch.last["n_patch"] > 0 and without.last["n_patch"] == 0
    assert with_patch.last["iterations"] < without.last["iterations"]
    assert np.max(np.abs(v1 - v0)) < 1e-8
