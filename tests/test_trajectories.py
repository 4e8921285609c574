"""The synthetic squat family (SPEC §7)."""

import numpy as np

from exo.model.chain import Chain, winter_human
from exo.motion.trajectories import reference, squat_family
from exo.pipeline.load import Trajectories


def test_family_is_seeded_and_sized():
    cfg = Trajectories()
    a, b = squat_family(cfg), squat_family(Trajectories(seed=cfg.seed))
    assert len(a) == cfg.n_train + cfg.n_eval == 30
    assert a == b
    assert squat_family(Trajectories(seed=cfg.seed + 1)) != a
    knees = [s.knee_flexion_deg for s in a]
    assert min(knees) >= 60 and max(knees) <= 125


def test_com_over_the_foot_for_every_body():
    """COM from an independent numpy forward kinematics (Chain.com_x) for three bodies;
    it must lie within the foot support along the whole cycle."""
    cfg = Trajectories()
    heel, toe = cfg.foot_support
    for tid in range(cfg.n_train + cfg.n_eval):
        th, _, _ = reference(cfg, tid, 2.0).evaluate(np.linspace(0, 2.0, 81))
        for mass, height in ((60, 1.55), (80, 1.9), (90, 1.8)):
            chain = Chain(winter_human(mass, height))
            x = np.array([chain.com_x(q) for q in th]) / height
            assert np.all(x >= heel - 1e-9) and np.all(x <= toe + 1e-9), tid


def test_derivatives_match_finite_differences_and_time_scaling():
    """θ̇, θ̈ exact (CasADi) vs central differences on a 0.1 ms grid: O(δ²)·|θ⁗| ≈ 1e-5."""
    cfg = Trajectories()
    r = reference(cfg, 4, 2.0)
    t = np.linspace(0.05, 1.95, 2001)
    d = 1e-4
    th_p, thd_p, _ = r.evaluate(t + d)
    th_m, thd_m, _ = r.evaluate(t - d)
    _, thd, thdd = r.evaluate(t)
    np.testing.assert_allclose((th_p - th_m) / (2 * d), thd, atol=1e-4)
    np.testing.assert_allclose((thd_p - thd_m) / (2 * d), thdd, atol=1e-2)
    # the same path at half the cycle time: same angles at scaled times, 2× velocity
    r2 = reference(cfg, 4, 1.0)
    th2, thd2, thdd2 = r2.evaluate(t / 2)
    th1, thd1, thdd1 = r.evaluate(t)
    np.testing.assert_allclose(th2, th1, atol=1e-12)
    np.testing.assert_allclose(thd2, 2 * thd1, atol=1e-9)
    np.testing.assert_allclose(thdd2, 4 * thdd1, atol=1e-7)
    # starts and ends standing, at rest
    th0, thd0, _ = r.evaluate(np.array([0.0, 2.0]))
    np.testing.assert_allclose(th0, np.radians([[90, 0, 0]] * 2), atol=1e-12)
    np.testing.assert_allclose(thd0, 0, atol=1e-12)


def test_path_table_matches_the_exact_path(paper_cfg):
    """The quintic Hermite table the simulator samples against the exact CasADi path at
    2,000 random phases: angles to 1e-12 rad, dθ/ds to 1e-9, d²θ/ds² to 1e-6 (the
    interpolant's errors scale as h⁶, h⁵, h⁴ with h = 1/2048)."""
    import numpy as np

    from exo.motion.trajectories import path_table, reference

    traj = reference(paper_cfg.trajectories, 7, 2.0)
    s = np.random.default_rng(0).uniform(0, 1, 2000)
    th, d1, d2, _ = traj.joint_path(s)
    ti, d1i, d2i = path_table(traj.shape).evaluate(s)
    assert np.abs(ti - th).max() < 1e-12
    assert np.abs(d1i - d1).max() < 1e-9
    assert np.abs(d2i - d2).max() < 1e-6


def test_the_leaning_family_stands_and_squats_with_its_com_where_drawn():
    """The COM from the independent forward kinematics (Chain.com_x) standing (s = 0) and at
    the bottom (s = 1) equals the drawn standing_com_offset and com_offset × H (closed-form
    hip solution: to rounding), and lies between the two in between; the over_ankle family
    stays the one drawn before the leaning one existed (the same shapes, standing upright)."""
    from exo.motion.trajectories import SquatTrajectory

    cfg = Trajectories(family="leaning", standing_com_offset=(0.02, 0.04), com_offset=(0.02, 0.05))
    old = squat_family(Trajectories())
    for k, shape in enumerate(squat_family(cfg)):
        assert 0.02 <= shape.standing_com_offset <= 0.04
        th = SquatTrajectory(shape, 1.0).joint_path(np.linspace(0, 1, 11))[0]
        chain = Chain(winter_human(75, 1.75))
        x = np.array([chain.com_x(q) for q in th]) / 1.75
        assert abs(x[0] - shape.standing_com_offset) < 1e-9, k
        assert abs(x[-1] - shape.com_offset) < 1e-9, k
        lo, hi = sorted((shape.standing_com_offset, shape.com_offset))
        assert np.all(x >= lo - 1e-9) and np.all(x <= hi + 1e-9)
        assert th[0, 2] < -0.01  # leaning: the trunk forward of the upright standing
    assert all(s.standing_com_offset == 0.0 for s in old)
    th0 = SquatTrajectory(old[0], 1.0).joint_path(np.array([0.0]))[0][0]
    np.testing.assert_allclose(th0, [np.pi / 2, 0, 0], atol=1e-12)
