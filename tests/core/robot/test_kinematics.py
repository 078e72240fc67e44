"""UR5e forward and inverse kinematics: the home pose, FK against a plain DH product, IK round
trips and selection."""

from __future__ import annotations

import math
import time

import numpy as np
import pytest

from core.robot.ik import (
    SOLUTION_BRANCHES,
    IKSolutions,
    JointLimits,
    inverse,
    nearest_solution,
)
from core.robot.kinematics import DH_A, DH_ALPHA, DH_D, forward

TWO_PI = 2.0 * math.pi

# UR's published UR5e DH table, typed in here again so the tests do not trust the module's copy.
UR5E_A = (0.0, -0.425, -0.3922, 0.0, 0.0, 0.0)
UR5E_D = (0.1625, 0.0, 0.0, 0.1333, 0.0997, 0.0996)
UR5E_ALPHA = (math.pi / 2, 0.0, 0.0, math.pi / 2, -math.pi / 2, 0.0)


def dh_product(q: np.ndarray) -> np.ndarray:
    """Reference FK of one joint vector: the plain product of standard DH matrices."""
    t = np.eye(4)
    for theta, d, a, alpha in zip(q, UR5E_D, UR5E_A, UR5E_ALPHA, strict=True):
        ct, st, ca, sa = math.cos(theta), math.sin(theta), math.cos(alpha), math.sin(alpha)
        t = t @ np.array(
            [
                [ct, -st * ca, st * sa, a * ct],
                [st, ct * ca, -ct * sa, a * st],
                [0.0, sa, ca, d],
                [0.0, 0.0, 0.0, 1.0],
            ]
        )
    return t


def pose_error(t1: np.ndarray, t2: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Position distance (m) and angle of R1ᵀR2 (rad), full precision at small angles."""
    dp = np.linalg.norm(t1[..., :3, 3] - t2[..., :3, 3], axis=-1)
    m = np.swapaxes(t1[..., :3, :3], -1, -2) @ t2[..., :3, :3]
    skew = np.stack(
        [m[..., 2, 1] - m[..., 1, 2], m[..., 0, 2] - m[..., 2, 0], m[..., 1, 0] - m[..., 0, 1]],
        axis=-1,
    )
    sin = 0.5 * np.linalg.norm(skew, axis=-1)
    cos = 0.5 * (np.trace(m, axis1=-2, axis2=-1) - 1.0)
    return dp, np.arctan2(sin, cos)


def angle_diff(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """|a − b| modulo 2π, in [0, π]."""
    return np.abs(np.mod(a - b + math.pi, TWO_PI) - math.pi)


def shoulder_offset(q: np.ndarray) -> np.ndarray:
    """Signed distance (m) of the wrist centre from the shoulder-singular plane (x1 coordinate)."""
    q2, q3, q4 = q[..., 1], q[..., 2], q[..., 3]
    return UR5E_A[1] * np.cos(q2) + UR5E_A[2] * np.cos(q2 + q3) + UR5E_D[4] * np.sin(q2 + q3 + q4)


def numerical_jacobian(q: np.ndarray, h: float = 1e-6) -> np.ndarray:
    """6×6 Jacobian (linear; angular in the base frame) by central differences of ``forward``."""
    jac = np.zeros((6, 6))
    r0 = forward(q)[:3, :3]
    for i in range(6):
        e = np.zeros(6)
        e[i] = h
        tp, tm = forward(q + e), forward(q - e)
        jac[:3, i] = (tp[:3, 3] - tm[:3, 3]) / (2 * h)
        w = (tp[:3, :3] - tm[:3, :3]) / (2 * h) @ r0.T
        jac[3:, i] = (w[2, 1], w[0, 2], w[1, 0])
    return jac


@pytest.fixture(scope="module")
def generic() -> tuple[np.ndarray, np.ndarray, IKSolutions]:
    """≥ 2000 reachable poses from seeded random joints, away from wrist and shoulder singular."""
    rng = np.random.default_rng(20240611)
    q = rng.uniform(-math.pi, math.pi, size=(5000, 6))
    keep = (np.abs(np.sin(q[:, 4])) > 0.05) & (np.abs(shoulder_offset(q)) > 0.02)
    q = q[keep][:2500]
    assert len(q) >= 2000
    poses = forward(q)
    return q, poses, inverse(poses)


# --------------------------------------------------------------------------------------------
# forward


def test_published_dh_parameters() -> None:
    assert DH_A == UR5E_A
    assert DH_D == UR5E_D
    assert np.allclose(DH_ALPHA, UR5E_ALPHA)


def test_home_pose_is_the_hand_computed_one() -> None:
    # q = 0: the arm lies along base −x (a2 + a3), the d4 and d6 offsets point along −y and the
    # d5 offset hangs down: flange at (a2 + a3, −(d4 + d6), d1 − d5) with x = base x,
    # y = base z and z = base −y.
    expected = np.array(
        [
            [1.0, 0.0, 0.0, -0.8172],
            [0.0, 0.0, -1.0, -0.2329],
            [0.0, 1.0, 0.0, 0.0628],
            [0.0, 0.0, 0.0, 1.0],
        ]
    )
    np.testing.assert_allclose(forward(np.zeros(6)), expected, atol=1e-12)
    np.testing.assert_allclose(dh_product(np.zeros(6)), expected, atol=1e-12)


def test_forward_matches_the_dh_product() -> None:
    rng = np.random.default_rng(1)
    q = rng.uniform(-TWO_PI, TWO_PI, size=(300, 6))
    expected = np.stack([dh_product(row) for row in q])
    np.testing.assert_allclose(forward(q), expected, atol=1e-12)


def test_forward_keeps_batch_shape() -> None:
    rng = np.random.default_rng(2)
    q = rng.uniform(-math.pi, math.pi, size=(3, 4, 6))
    t = forward(q)
    assert t.shape == (3, 4, 4, 4)
    np.testing.assert_allclose(t[1, 2], dh_product(q[1, 2]), atol=1e-12)
    assert forward(q[0, 0]).shape == (4, 4)
    rot = t[..., :3, :3]
    np.testing.assert_allclose(
        np.swapaxes(rot, -1, -2) @ rot, np.broadcast_to(np.eye(3), rot.shape), atol=1e-12
    )


# --------------------------------------------------------------------------------------------
# inverse


def test_every_valid_solution_reproduces_the_pose(generic) -> None:
    _, poses, sol = generic
    assert sol.q.shape == (len(poses), 8, 6)
    assert sol.valid.shape == (len(poses), 8)
    assert sol.reason.shape == (len(poses),)
    assert np.all(sol.any_valid)
    assert np.all(sol.reason == "")
    dp, dr = pose_error(forward(sol.q), poses[:, None])
    assert dp[sol.valid].max() < 1e-9
    assert dr[sol.valid].max() < 1e-9
    # and the reference FK agrees on a sample of them
    for i in range(0, len(poses), 250):
        for k in np.flatnonzero(sol.valid[i]):
            dp1, dr1 = pose_error(dh_product(sol.q[i, k]), poses[i])
            assert dp1 < 1e-9
            assert dr1 < 1e-9


def test_solutions_are_wrapped(generic) -> None:
    _, _, sol = generic
    assert np.all(sol.q > -math.pi)
    assert np.all(sol.q <= math.pi)


def test_generating_joints_are_among_the_solutions(generic) -> None:
    q, _, sol = generic
    dist = angle_diff(sol.q, q[:, None, :]).max(axis=-1)  # (n, 8)
    best = dist.argmin(axis=-1)
    assert dist.min(axis=-1).max() < 1e-8
    assert np.all(sol.valid[np.arange(len(q)), best])


def test_valid_solutions_are_distinct(generic) -> None:
    _, _, sol = generic
    diff = angle_diff(sol.q[:, :, None, :], sol.q[:, None, :, :]).max(axis=-1)  # (n, 8, 8)
    pair_valid = sol.valid[:, :, None] & sol.valid[:, None, :]
    off_diag = ~np.eye(8, dtype=bool)
    assert diff[pair_valid & off_diag].min() > 1e-6
    all_eight = sol.valid.all(axis=-1)
    assert all_eight.mean() > 0.2  # plenty of poses have all 8 solutions
    assert diff[all_eight][:, off_diag].min() > 1e-6


def test_solution_order_follows_the_branch_table(generic) -> None:
    _, _, sol = generic
    generic_elbow = np.abs(np.sin(sol.q[..., 2])) > 1e-6
    signs = np.array(SOLUTION_BRANCHES)  # (8, 3): shoulder, elbow, wrist
    elbow = np.broadcast_to(signs[:, 1], sol.valid.shape)
    wrist = np.broadcast_to(signs[:, 2], sol.valid.shape)
    sel = sol.valid & generic_elbow
    assert np.all(np.sign(np.sin(sol.q[..., 2]))[sel] == elbow[sel])
    assert np.all(np.sign(np.sin(sol.q[..., 4]))[sol.valid] == wrist[sol.valid])
    # the two shoulder branches give the two q1 values, the same within a branch
    q1 = sol.q[..., 0]
    assert angle_diff(q1[:, :4], q1[:, :1]).max() < 1e-12
    assert angle_diff(q1[:, 4:], q1[:, 4:5]).max() < 1e-12
    assert angle_diff(q1[:, 0], q1[:, 4]).min() > 1e-3


def test_inverse_keeps_batch_shape(generic) -> None:
    _, poses, sol = generic
    sub = poses[:6].reshape(2, 3, 4, 4)
    s = inverse(sub)
    assert s.q.shape == (2, 3, 8, 6)
    assert s.valid.shape == (2, 3, 8)
    assert s.reason.shape == (2, 3)
    np.testing.assert_allclose(s.q.reshape(6, 8, 6), sol.q[:6], atol=1e-12)
    one = inverse(poses[0])
    assert one.q.shape == (8, 6)
    assert one.reason.shape == ()


def test_unreachable_poses_have_no_valid_solution(generic) -> None:
    _, poses, _ = generic
    rng = np.random.default_rng(3)
    far = poses[:200].copy()
    direction = rng.normal(size=(200, 3))
    far[:, :3, 3] = 2.0 * direction / np.linalg.norm(direction, axis=1, keepdims=True)
    sol = inverse(far)
    assert not sol.valid.any()
    assert not sol.reachable.any()
    assert np.all(sol.reason == "out of reach")
    # inside the shoulder-offset cylinder around joint 1 there is no q1 either
    assert inverse(np.eye(4)).reason == "out of reach"


def test_joint_limits_mark_solutions_invalid(generic) -> None:
    q, poses, free = generic
    lower = np.array([-TWO_PI, -TWO_PI, 0.0, -TWO_PI, -TWO_PI, -TWO_PI])
    upper = np.array([TWO_PI, TWO_PI, math.pi, TWO_PI, TWO_PI, TWO_PI])
    sol = inverse(poses, JointLimits(lower, upper))
    np.testing.assert_array_equal(sol.reachable, free.valid)
    assert np.all(sol.q[..., 2][sol.valid] >= 0.0)
    assert np.array_equal(sol.valid, free.valid & (sol.q[..., 2] >= 0.0))
    assert sol.valid.sum() < free.valid.sum()

    # a window of ±1 mrad around the generating joints leaves only that solution
    i = np.arange(20)
    for k in i:
        s = inverse(poses[k], JointLimits(q[k] - 1e-3, q[k] + 1e-3))
        assert s.valid.sum() == 1
        assert angle_diff(s.q[s.valid][0], q[k]).max() < 1e-8

    # limits no solution can meet: the pose is reachable, so the reason is the limits
    pinned = JointLimits(np.full(6, 0.123456), np.full(6, 0.123456))
    s = inverse(poses[:50], pinned)
    assert not s.valid.any()
    assert s.reachable.any(axis=-1).all()
    assert np.all(s.reason == "joint limit")


def test_joint_limits_accept_2pi_equivalents(generic) -> None:
    q, poses, _ = generic
    k = int(np.flatnonzero(q[:, 0] < -0.5)[0])
    # joint 1 limited to [0, 2π]: the generating q1 < 0 is only reachable as q1 + 2π
    lower = np.array([0.0, -TWO_PI, -math.pi, -TWO_PI, -TWO_PI, -TWO_PI])
    upper = np.array([TWO_PI, TWO_PI, math.pi, TWO_PI, TWO_PI, TWO_PI])
    s = inverse(poses[k], JointLimits(lower, upper))
    best = angle_diff(s.q, q[k]).max(axis=-1).argmin()
    assert s.valid[best]


def test_joint_limits_check_their_input() -> None:
    lim = JointLimits()
    np.testing.assert_allclose(lim.upper, [TWO_PI, TWO_PI, math.pi, TWO_PI, TWO_PI, TWO_PI])
    np.testing.assert_allclose(lim.lower, -lim.upper)
    assert lim.contains(np.zeros(6))
    assert not lim.contains([0, 0, 3.5, 0, 0, 0])
    with pytest.raises(ValueError, match=r"\(6,\)"):
        JointLimits(np.zeros(5), np.ones(5))
    with pytest.raises(ValueError, match="lower > upper"):
        JointLimits(np.ones(6), np.zeros(6))


def test_wrist_singularity_picks_q6_zero() -> None:
    for q5 in (0.0, math.pi):
        q = np.array([0.3, -1.0, 1.2, 0.4, q5, 0.7])
        pose = forward(q)
        sol = inverse(pose)
        assert sol.reason == ""
        assert sol.wrist_singular.any()
        assert np.all(sol.q[sol.wrist_singular, 5] == 0.0)
        assert np.all(sol.valid[sol.wrist_singular])
        dp, dr = pose_error(forward(sol.q), pose)
        assert dp[sol.valid].max() < 1e-9
        assert dr[sol.valid].max() < 1e-9
        assert np.all(np.abs(np.sin(sol.q[sol.wrist_singular, 4])) < 1e-12)


def test_near_wrist_singularity_recovers_the_pose() -> None:
    for q5 in (1e-6, 1e-9, 1e-11, math.pi - 1e-8):
        q = np.array([0.3, -1.0, 1.2, 0.4, q5, 0.7])
        pose = forward(q)
        sol = inverse(pose)
        assert sol.valid.sum() == 8
        dp, dr = pose_error(forward(sol.q), pose)
        assert dp.max() < 1e-9
        assert dr.max() < 1e-9


def test_generic_poses_are_not_flagged_singular(generic) -> None:
    _, _, sol = generic
    assert not sol.wrist_singular.any()
    assert not sol.shoulder_singular.any()


def test_shoulder_singularity() -> None:
    # upper arm vertical, then q4 chosen so the wrist centre's x1 coordinate is zero
    q2, q3 = -math.pi / 2, 0.1
    x = UR5E_A[1] * math.cos(q2) + UR5E_A[2] * math.cos(q2 + q3)
    q4 = math.asin(-x / UR5E_D[4]) - q2 - q3
    q = np.array([0.4, q2, q3, q4, 0.8, 0.2])
    assert abs(shoulder_offset(q)) < 1e-15
    # it is a true singularity of the arm
    assert np.linalg.svd(numerical_jacobian(q), compute_uv=False).min() < 1e-6
    assert np.linalg.svd(numerical_jacobian(q + 0.3), compute_uv=False).min() > 1e-2

    pose = forward(q)
    sol = inverse(pose)
    assert sol.shoulder_singular
    assert sol.reason == ""
    dp, dr = pose_error(forward(sol.q), pose)
    assert dp[sol.valid].max() < 1e-9
    assert dr[sol.valid].max() < 1e-9
    # the two shoulder branches merge
    np.testing.assert_allclose(sol.q[:4], sol.q[4:], atol=1e-6)
    assert angle_diff(sol.q, q).max(axis=-1).min() < 1e-6


def test_bad_shapes_raise_naming_the_expected_shape() -> None:
    with pytest.raises(ValueError, match=r"\(\.\.\., 6\)"):
        forward(np.zeros(5))
    with pytest.raises(ValueError, match=r"\(\.\.\., 6\)"):
        forward(0.0)
    with pytest.raises(ValueError, match=r"\(\.\.\., 4, 4\)"):
        inverse(np.eye(3))
    with pytest.raises(ValueError, match=r"\(\.\.\., 4, 4\)"):
        inverse(np.zeros(16))
    sol = inverse(np.stack([forward(np.zeros(6))] * 3))
    with pytest.raises(ValueError, match=r"\(\.\.\., 6\)"):
        nearest_solution(sol, np.zeros(5))
    with pytest.raises(ValueError, match=r"\(\.\.\., 6\)"):
        nearest_solution(sol, np.zeros((2, 6)))
    with pytest.raises(ValueError, match=r"\(6,\)"):
        nearest_solution(sol, np.zeros(6), weights=np.ones(3))
    with pytest.raises(ValueError, match="non-negative"):
        nearest_solution(sol, np.zeros(6), weights=-np.ones(6))


# --------------------------------------------------------------------------------------------
# nearest_solution


def test_nearest_solution_returns_the_current_configuration(generic) -> None:
    q, _, sol = generic
    chosen, index, ok = nearest_solution(sol, q)
    assert chosen.shape == q.shape
    assert index.shape == ok.shape == (len(q),)
    assert ok.all()
    np.testing.assert_allclose(chosen, q, atol=1e-8)
    expected = angle_diff(sol.q, q[:, None, :]).max(axis=-1).argmin(axis=-1)
    np.testing.assert_array_equal(index, expected)


def test_nearest_solution_uses_the_2pi_equivalent(generic) -> None:
    q, _, sol = generic
    rows = np.flatnonzero((q[:, 0] < -0.1) & (q[:, 3] > 0.1))[:50]
    current = q[rows].copy()
    current[:, 0] += TWO_PI  # still within ±2π: the robot is there, one turn round
    current[:, 3] -= TWO_PI
    sub = IKSolutions(
        q=sol.q[rows],
        valid=sol.valid[rows],
        reachable=sol.reachable[rows],
        reason=sol.reason[rows],
        wrist_singular=sol.wrist_singular[rows],
        shoulder_singular=sol.shoulder_singular[rows],
    )
    chosen, _, ok = nearest_solution(sub, current)
    assert ok.all()
    np.testing.assert_allclose(chosen, current, atol=1e-8)

    # the elbow turns only ±π: with the generating solution the only valid one, a current q3
    # one turn away (outside the limits) still gets the in-limit angle
    gen = angle_diff(sol.q[rows], q[rows, None, :]).max(axis=-1).argmin(axis=-1)
    only_gen = np.zeros_like(sub.valid)
    only_gen[np.arange(len(rows)), gen] = True
    sub = IKSolutions(
        q=sub.q,
        valid=only_gen,
        reachable=sub.reachable,
        reason=sub.reason,
        wrist_singular=sub.wrist_singular,
        shoulder_singular=sub.shoulder_singular,
    )
    current = q[rows].copy()
    current[:, 2] = np.where(q[rows, 2] > 0, q[rows, 2] - TWO_PI, q[rows, 2] + TWO_PI)
    chosen, index, ok = nearest_solution(sub, current)
    assert ok.all()
    np.testing.assert_array_equal(index, gen)
    np.testing.assert_allclose(chosen, q[rows], atol=1e-8)


def test_nearest_solution_weights_change_the_choice(generic) -> None:
    q, _, sol = generic
    # from the generating q, move joint 1 to the other shoulder branch's value: unweighted the
    # nearest is then whatever is closest; heavily weighting joint 1 forces that shoulder branch
    k = int(np.flatnonzero(sol.valid.all(axis=-1))[0])
    one = inverse(forward(q[k]))
    gen = int(angle_diff(one.q, q[k]).max(axis=-1).argmin())
    other_shoulder = (gen + 4) % 8
    current = q[k].copy()
    current[0] = one.q[other_shoulder, 0]
    w = np.array([1000.0, 1.0, 1.0, 1.0, 1.0, 1.0])
    _, index, ok = nearest_solution(one, current, weights=w)
    assert ok
    assert SOLUTION_BRANCHES[int(index)][0] == SOLUTION_BRANCHES[other_shoulder][0]
    _, index, ok = nearest_solution(one, q[k], weights=np.zeros(6))
    assert ok  # all-zero weights: every valid solution ties; the first valid one wins
    assert int(index) == int(np.flatnonzero(one.valid)[0])


def test_nearest_solution_without_valid_solution_is_not_ok() -> None:
    pose = forward(np.zeros(6))
    pose[:3, 3] = (2.0, 0.0, 0.0)
    chosen, index, ok = nearest_solution(inverse(pose), np.zeros(6))
    assert not ok
    assert index == -1
    assert np.all(np.isnan(chosen))


def test_inverse_runs_on_ten_thousand_poses() -> None:
    rng = np.random.default_rng(4)
    q = rng.uniform(-math.pi, math.pi, size=(10_000, 6))
    poses = forward(q)
    start = time.perf_counter()
    sol = inverse(poses)
    elapsed = time.perf_counter() - start
    print(f"IK of 10 000 poses: {elapsed * 1e3:.1f} ms ({len(q) / elapsed:,.0f} poses/s)")
    assert sol.q.shape == (10_000, 8, 6)
    assert sol.any_valid.mean() > 0.99
