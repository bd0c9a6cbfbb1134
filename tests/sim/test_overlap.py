"""The paper's own stepping, ``SimParams(contact="paper")`` (sim.overlap)."""

import math

import numpy as np
import pytest

from sim import SimParams, Simulation
from sim.lubrication import lub_correction
from sim.overlap import (
    N_OVERLAP_BINS,
    OVERLAP_EDGES,
    PAPER_GAP,
    advance_paper,
    overlap_median,
    overlap_sweep,
)

NO_WALL = np.zeros((0, 2))


def _with_state(params, xz, v):
    """A Simulation at in-plane positions xz and velocities v (overlap allowed)."""
    s = Simulation(params)
    st = s.get_state()
    st["xz"] = np.asarray(xz, dtype=float)
    st["v"] = np.asarray(v, dtype=float)
    return Simulation.from_state(params, st)


def _same_run(a, b):
    sa, sb = a.get_state(), b.get_state()
    assert sa.keys() == sb.keys()
    for k in sa:
        assert np.array_equal(np.asarray(sa[k]), np.asarray(sb[k])), k


# ---------------------------------------------------------------------------
# parameters

def test_contact_defaults_to_exact_and_sets_the_gap_floor():
    assert SimParams().contact == "exact" and SimParams().gap_min == 1e-6
    p = SimParams(contact="paper")
    assert p.gap_min == PAPER_GAP == 1e-10  # the author's max(r, 2.0000000001)
    assert SimParams(contact="paper", gap_min=1e-6).gap_min == 1e-6  # given: kept
    assert SimParams.from_dict(p.to_dict()) == p
    # a change of mode moves a default floor along, and keeps a chosen one
    assert SimParams().replace(contact="paper") == p
    assert p.replace(contact="exact") == SimParams()
    assert SimParams(gap_min=1e-8).replace(contact="paper").gap_min == 1e-8
    old = {k: v for k, v in SimParams().to_dict().items() if k != "contact"}
    assert SimParams.from_dict(old) == SimParams()  # stored before the field existed


def test_bad_contact_is_one_line_naming_the_field():
    for bad in ("soft", 1, None):
        with pytest.raises(ValueError, match=r"^SimParams.contact must be one of "
                                             r"\('exact', 'paper'\), got") as exc:
            SimParams(contact=bad)
        assert "\n" not in str(exc.value)


# ---------------------------------------------------------------------------
# the default is today's model, bitwise

@pytest.mark.parametrize("preset", ["a", "b"])
def test_exact_contact_is_the_default_bitwise(preset):
    runs = [Simulation(SimParams.preset(preset, **kw)) for kw in ({}, {"contact": "exact"})]
    batches = [s.step_sampled(20, 3) for s in runs]
    for f in ("positions", "velocities", "n_collisions"):
        assert np.array_equal(getattr(batches[0], f), getattr(batches[1], f)), f
    _same_run(*runs)
    assert not runs[0].overlap_counts.any()  # exact mode records no overlap histogram


# ---------------------------------------------------------------------------
# St' = 0: forward Euler, no contact handling

def test_st0_sphere_pressed_onto_the_wall_overlaps_by_the_analytic_depth():
    # one sphere at x = 1.9 falls (v_t = -e_z, no hydrodynamics) past the wall
    # column at x = 0 (spheres at z = 1, 3, ..., 19); after 4 steps of 0.25 it is
    # level with the wall sphere at z = 5: depth 2 - 1.9 = 0.1
    kw = {"n": 1, "box": (6.0, 2.0, 20.0), "wall": True, "hydro": "none", "st": 0.0, "dt": 0.25}
    paper = Simulation(SimParams(contact="paper", **kw), positions=[[1.9, 0.0, 6.0]])
    paper.step(4)
    assert paper.positions[0, 0] == 1.9 and paper.positions[0, 2] == 5.0  # x += v_t dt
    assert paper.max_overlap == pytest.approx(0.1, abs=1e-14)
    assert paper.min_gap() == pytest.approx(-0.1, abs=1e-14)
    assert paper.overlap_counts.sum() >= 1 and paper.n_collisions == 0  # no impulses at St' = 0
    exact = Simulation(SimParams(**kw), positions=[[1.9, 0.0, 6.0]])
    exact.step(4)
    assert exact.min_gap() > -1e-9  # the exact model's contact constraint


def test_st0_paper_stepping_of_run_a_overlaps_where_the_exact_model_does_not():
    # run (a) (St' = 0, N = 30, Stokesian dynamics) at dt = 1: the Euler steps
    # drive lubricated pairs through contact (measured: depth 0.085 by step 158)
    p = SimParams.preset("a", dt=1.0, seed=4)
    paper = Simulation(p.replace(contact="paper"))
    paper.step(158)
    assert paper.max_overlap > 1e-3 and paper.overlap_median > 0.0
    assert paper.min_gap() < 0.0 and paper.n_collisions == 0
    exact = Simulation(p)
    exact.step(158)
    assert exact.min_gap() > -1e-9 and exact.max_overlap <= 1e-9


def _pair_distances(s):
    from sim.cell import minimum_image_array
    xz = s.positions[:, [0, 2]]
    d = minimum_image_array(xz[:, None] - xz[None], (s.box[0], s.box[2]))
    return np.hypot(d[..., 0], d[..., 1])[np.triu_indices(s.n, 1)]


def test_overlaps_of_euler_steps_do_not_relax():
    # the clamp: an overlapping pair is evaluated as touching at gap PAPER_GAP,
    # whose lubrication resists any normal relative motion
    assert lub_correction(1.9, PAPER_GAP) == lub_correction(2.0, PAPER_GAP)  # both at gap 1e-10
    p = SimParams.preset("a", dt=1.0, seed=4, contact="paper")
    s = Simulation(p)
    s.step(158)  # measured: 8 overlapping pairs, depths 1.8e-4 to 0.065
    r0 = _pair_distances(s)
    over = r0 < 2.0
    assert over.sum() >= 3
    fine = Simulation.from_state(p.replace(dt=0.05), s.get_state())
    fine.step(200)  # 10 a/U0 at a small step
    r1 = _pair_distances(fine)
    assert np.all(r1[over] < 2.0)
    # measured: depths changed by at most 3.4e-5 (free spheres move ~1 a here)
    assert np.max(np.abs(r1[over] - r0[over])) < 1e-3
    assert np.all(np.isfinite(fine.terminal_velocities()))


# ---------------------------------------------------------------------------
# St' > 0: relaxation, then impulses on overlapping approaching pairs

@pytest.mark.parametrize("st", [10.0, math.inf])
@pytest.mark.parametrize("restitution", ["elastic", "wet"])
def test_approaching_overlap_gets_the_impulse_separating_one_does_not(st, restitution):
    p = SimParams(n=2, box=(6.0, 2.0, 20.0), hydro="none", st=st, dt=0.01, contact="paper",
                  restitution=restitution)
    xz = np.array([[3.0, 10.0], [3.6, 11.8]])  # r = 1.897: overlapping
    v_in = np.array([[0.2, 0.7], [-0.1, -0.9]])  # approaching
    s = _with_state(p, xz, v_in)
    s.step(1)
    # expected: the exact relaxation towards v_t = -e_z over dt, then the impulse
    # with the new normal (n from sphere 1 to sphere 0)
    vt = np.array([[0.0, -1.0], [0.0, -1.0]])
    decay = 1.0 if math.isinf(st) else math.exp(-p.dt / st)
    v = vt + (v_in - vt) * decay
    g = p.dt if math.isinf(st) else st * (1.0 - decay)
    x = xz + vt * p.dt + (v_in - vt) * g if not math.isinf(st) else xz + v_in * p.dt
    d = x[0] - x[1]
    n = d / np.linalg.norm(d)
    un = (v[0] - v[1]) @ n
    assert un < 0  # still approaching after the relaxation
    e = 1.0 if restitution == "elastic" or math.isinf(st) else math.exp(-35.0 / (st * -un))
    w = s.velocities[0, [0, 2]] - s.velocities[1, [0, 2]]
    assert w @ n == pytest.approx(-e * un, rel=1e-12)  # normal relative velocity reversed
    t = np.array([-n[1], n[0]])
    assert w @ t == pytest.approx((v[0] - v[1]) @ t, rel=1e-12)  # tangential part kept
    assert s.velocities[:, [0, 2]].sum(axis=0) == pytest.approx(v.sum(axis=0), abs=1e-15)
    np.testing.assert_array_equal(s.positions[:, [0, 2]], x)  # positions not corrected
    assert s.n_collisions == 1
    # the same pair moving apart: left alone
    s = _with_state(p, xz, -v_in)
    s.step(1)
    v_sep = vt + (-v_in - vt) * decay
    np.testing.assert_allclose(s.velocities[:, [0, 2]], v_sep, rtol=0, atol=1e-15)
    assert s.n_collisions == 0 and 0.0 < s.max_overlap < 2.0 - 1.897  # moved apart, still in


def test_st0_paper_stepping_gives_no_impulse():
    p = SimParams(n=2, box=(6.0, 2.0, 20.0), hydro="none", st=0.0, dt=0.01, contact="paper")
    s = _with_state(p, [[3.0, 10.0], [3.6, 11.8]], np.zeros((2, 2)))
    s.step(3)
    assert s.n_collisions == 0
    np.testing.assert_array_equal(s.velocities[:, 2], [-1.0, -1.0])


def test_ballistic_gas_conserves_momentum_and_energy_in_paper_mode():
    p = SimParams(hydro="none", st=math.inf, n=30, dt=0.1, seed=4, contact="paper")
    rng = np.random.default_rng(11)
    s = _with_state(p, Simulation(p).get_state()["xz"], rng.normal(size=(30, 2)))
    p0 = s.velocities.sum(axis=0)
    ke0 = 0.5 * np.sum(s.velocities ** 2)
    s.step(2000)
    assert s.n_collisions > 1000 and s.max_overlap > 0.01  # overlaps happen and stay
    # pairwise equal and opposite impulses: round-off only (30 unit-size velocities)
    assert np.max(np.abs(s.velocities.sum(axis=0) - p0)) < 1e-11
    assert abs(0.5 * np.sum(s.velocities ** 2) / ke0 - 1.0) < 1e-11  # elastic


def test_no_floor_at_z0():
    # the author's code reflects spheres at z = 0 when St' > 0; here z is periodic
    p = SimParams(n=1, box=(6.0, 2.0, 20.0), hydro="none", st=math.inf, dt=0.5, contact="paper")
    s = _with_state(p, [[3.0, 0.75]], [[0.0, -1.0]])
    s.step(2)
    assert s.positions[0, 2] == pytest.approx(19.75, abs=1e-12)
    assert s.velocities[0, 2] == -1.0


# ---------------------------------------------------------------------------
# the kernel: cell list against all pairs, the histogram and its median

def _dense_overlapping(n, box, seed):
    rng = np.random.default_rng(seed)
    return np.column_stack([rng.uniform(0, box[0], n), rng.uniform(0, box[2], n)])


@pytest.mark.parametrize("box, wall", [((6.0, 2.0, 40.0), False), ((6.0, 2.0, 40.0), True),
                                        ((3.0, 2.0, 5.0), False)])
def test_cell_list_sweep_is_bitwise_the_all_pairs_sweep(box, wall):
    from sim.placement import wall_positions
    w = wall_positions(box) if wall else NO_WALL
    for seed in range(5):
        xz = _dense_overlapping(40, box, seed)
        v = np.random.default_rng(seed + 100).normal(size=xz.shape)
        res, vs, cs = [], [], []
        for cells in (True, False):
            vv, c = v.copy(), np.zeros(N_OVERLAP_BINS, np.int64)
            res.append(overlap_sweep(xz, vv, w, box[0], box[2], 10.0, False, True, c, cells))
            vs.append(vv)
            cs.append(c)
        assert res[0] == res[1] and res[0][1] > 10
        assert np.array_equal(vs[0], vs[1]) and np.array_equal(cs[0], cs[1])


def test_sweep_counts_every_overlapping_pair_image():
    # plain reference: every pair and every image within one cell side
    box = (3.0, 2.0, 5.0)  # small: a pair can overlap through two images
    xz = _dense_overlapping(12, box, 3)
    depths = []
    for i in range(len(xz)):
        for j in range(i + 1, len(xz)):
            for sx in range(-2, 3):
                for sz in range(-2, 3):
                    d = xz[i] - xz[j] + (sx * box[0], sz * box[2])
                    r = np.hypot(*d)
                    if r < 2.0:
                        depths.append(2.0 - r)
    counts = np.zeros(N_OVERLAP_BINS, np.int64)
    n_kick, n_ov, deepest = overlap_sweep(xz, np.zeros_like(xz), NO_WALL, box[0], box[2], 0.0,
                                          False, False, counts)
    assert n_kick == 0 and n_ov == len(depths) and deepest == pytest.approx(max(depths))
    np.testing.assert_array_equal(counts, np.histogram(depths, OVERLAP_EDGES)[0])


def test_overlap_median_is_within_a_bin_of_the_exact_median():
    rng = np.random.default_rng(0)
    d = 10.0 ** rng.uniform(-9, -1, 1001)
    counts = np.histogram(d, OVERLAP_EDGES)[0]
    ratio = overlap_median(counts) / np.median(d)
    assert 10 ** -0.05 <= ratio <= 10 ** 0.05  # one bin is a tenth of a decade
    assert overlap_median(np.zeros(N_OVERLAP_BINS)) == 0.0
    with pytest.raises(ValueError, match="edges must have"):
        overlap_median([1, 2], [0.0, 1.0])


def test_advance_paper_wraps_into_the_cell():
    xz = np.array([[5.9, 0.05]])
    v = np.array([[1.0, -1.0]])
    advance_paper(xz, v, v.copy(), NO_WALL, 6.0, 20.0, math.inf, 0.1, False,
                  np.zeros(N_OVERLAP_BINS, np.int64))
    np.testing.assert_allclose(xz, [[0.0, 19.95]], atol=1e-12)


# ---------------------------------------------------------------------------
# both stepping paths, checkpoints

@pytest.mark.parametrize("kw", [{"st": 0.0, "dt": 1.0}, {"st": 10.0, "dt": 1.0},
                                {"st": 10.0, "dt": 0.3, "wall": True, "restitution": "wet"},
                                {"st": math.inf, "dt": 0.3}],
                         ids=["st0", "st10", "st10-wall-wet", "inf"])
def test_compiled_paper_stepping_is_bitwise_the_profiled_path(kw):
    p = SimParams(n=30, seed=4, contact="paper", **kw)
    fast, slow = Simulation(p), Simulation(p)
    slow.profile = True
    for n in (1, 7, 150):
        fast.step(n)
        slow.step(n)
    _same_run(fast, slow)
    assert fast.max_overlap == slow.max_overlap > 0.0
    if kw["st"] > 0:
        assert fast.n_collisions == slow.n_collisions > 0


def test_resume_of_a_paper_run_is_bitwise_the_uninterrupted_one():
    p = SimParams.preset("b", dt=1.0, seed=4, contact="paper")
    whole = Simulation(p)
    whole.step(200)
    part = Simulation(p)
    part.step(80)
    resumed = Simulation.from_state(p, part.get_state())
    resumed.step(120)
    _same_run(whole, resumed)
    assert resumed.overlap_counts.sum() > 0 and resumed.max_overlap == whole.max_overlap
    st = part.get_state()
    st["overlap_counts"] = st["overlap_counts"][:-1]
    with pytest.raises(ValueError, match="overlap bins"):
        Simulation.from_state(p, st)
