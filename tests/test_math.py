"""Tests for sts_gym.utils.math (quaternions, wxyz, against MuJoCo's own functions)."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from sts_gym.utils import math as qm

# --------------------------------------------------------------------------------------
# Quaternion math
# --------------------------------------------------------------------------------------

S = math.sqrt(0.5)
QX90 = torch.tensor([S, S, 0.0, 0.0])  # +90 deg about x
QY90 = torch.tensor([S, 0.0, S, 0.0])
QZ90 = torch.tensor([S, 0.0, 0.0, S])


def _random_quats(n: int, seed: int = 0) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    return qm.normalize(torch.randn(n, 4, generator=g, dtype=torch.float64))


def test_quat_rotate_hand_cases():
    ex, ey, ez = torch.eye(3)
    torch.testing.assert_close(qm.quat_rotate(QZ90, ex), ey, atol=1e-6, rtol=0)
    torch.testing.assert_close(qm.quat_rotate(QX90, ey), ez, atol=1e-6, rtol=0)
    torch.testing.assert_close(qm.quat_rotate(QY90, ez), ex, atol=1e-6, rtol=0)
    torch.testing.assert_close(qm.quat_rotate_inverse(QZ90, ey), ex, atol=1e-6, rtol=0)
    torch.testing.assert_close(qm.quat_mul(QZ90, QZ90), torch.tensor([0.0, 0.0, 0.0, 1.0]), atol=1e-6, rtol=0)
    # Apply x-rotation first, then z: e_y -> e_z -> e_z
    torch.testing.assert_close(qm.quat_rotate(qm.quat_mul(QZ90, QX90), ey), ez, atol=1e-6, rtol=0)


def test_quat_ops_match_mujoco():
    mujoco = pytest.importorskip("mujoco")
    q = _random_quats(64)
    v = torch.randn(64, 3, generator=torch.Generator().manual_seed(1), dtype=torch.float64)
    q2 = _random_quats(64, seed=2)
    rot, mul = np.zeros(3), np.zeros(4)
    ours_rot, ours_inv, ours_mul = qm.quat_rotate(q, v), qm.quat_rotate_inverse(q, v), qm.quat_mul(q, q2)
    for i in range(64):
        qi, vi = q[i].numpy(), v[i].numpy()
        mujoco.mju_rotVecQuat(rot, vi, qi)
        np.testing.assert_allclose(ours_rot[i].numpy(), rot, atol=1e-12)
        neg = np.zeros(4)
        mujoco.mju_negQuat(neg, qi)
        mujoco.mju_rotVecQuat(rot, vi, neg)
        np.testing.assert_allclose(ours_inv[i].numpy(), rot, atol=1e-12)
        mujoco.mju_mulQuat(mul, qi, q2[i].numpy())
        np.testing.assert_allclose(ours_mul[i].numpy(), mul, atol=1e-12)


def test_batched_leading_dims_and_broadcast():
    q = _random_quats(24).reshape(2, 3, 4, 4)
    v = torch.randn(2, 3, 4, 3, dtype=torch.float64)
    out = qm.quat_rotate(q, v)
    assert out.shape == (2, 3, 4, 3)
    torch.testing.assert_close(out.reshape(-1, 3), qm.quat_rotate(q.reshape(-1, 4), v.reshape(-1, 3)))
    torch.testing.assert_close(qm.quat_rotate_inverse(q, out), v)
    # one vector broadcast against many quaternions
    g = qm.quat_rotate_inverse(q, torch.tensor([0.0, 0.0, -1.0], dtype=torch.float64))
    torch.testing.assert_close(g, qm.projected_gravity(q))
    assert qm.tilt_angle(q).shape == (2, 3, 4)
    assert all(a.shape == (2, 3, 4) for a in qm.quat_to_euler_xyz(q))


def test_projected_gravity_and_tilt():
    ident = torch.tensor([1.0, 0.0, 0.0, 0.0])
    torch.testing.assert_close(qm.projected_gravity(ident), torch.tensor([0.0, 0.0, -1.0]))
    torch.testing.assert_close(
        qm.projected_gravity(QY90), qm.quat_rotate_inverse(QY90, torch.tensor([0.0, 0.0, -1.0])), atol=1e-6, rtol=0
    )
    # +90 deg about y: body x points down, so gravity is +x in the body frame
    torch.testing.assert_close(qm.projected_gravity(QY90), torch.tensor([1.0, 0.0, 0.0]), atol=1e-6, rtol=0)
    torch.testing.assert_close(qm.projected_gravity(QX90), torch.tensor([0.0, -1.0, 0.0]), atol=1e-6, rtol=0)
    assert qm.tilt_angle(ident).item() == 0.0
    assert abs(qm.tilt_angle(QX90).item() - math.pi / 2) < 1e-6
    assert abs(qm.tilt_angle(QZ90).item()) < 1e-6  # yaw does not tilt
    flipped = torch.tensor([0.0, 1.0, 0.0, 0.0])
    assert abs(qm.tilt_angle(flipped).item() - math.pi) < 1e-6
    # tilt = angle between body z (in world) and world z, for random quaternions
    q = _random_quats(100)
    bz = qm.quat_rotate(q, torch.tensor([0.0, 0.0, 1.0], dtype=torch.float64))
    torch.testing.assert_close(qm.tilt_angle(q), torch.acos(bz[:, 2].clamp(-1, 1)))
    # small angles stay accurate (acos would lose them)
    tiny = qm.quat_from_axis_angle(torch.tensor([1.0, 0.0, 0.0], dtype=torch.float64), 1e-7)
    assert abs(qm.tilt_angle(tiny).item() - 1e-7) < 1e-12


def test_euler_roundtrip_and_hand_cases():
    roll, pitch, yaw = qm.quat_to_euler_xyz(QX90)
    assert abs(roll.item() - math.pi / 2) < 1e-6 and abs(pitch.item()) < 1e-6 and abs(yaw.item()) < 1e-6
    roll, pitch, yaw = qm.roll_pitch_from_quat(torch.stack([QY90, QZ90]))
    torch.testing.assert_close(pitch, torch.tensor([math.pi / 2, 0.0]), atol=1e-3, rtol=0)
    torch.testing.assert_close(yaw, torch.tensor([0.0, math.pi / 2]), atol=1e-6, rtol=0)

    g = torch.Generator().manual_seed(3)
    r = (torch.rand(200, generator=g, dtype=torch.float64) * 2 - 1) * math.pi
    p = (torch.rand(200, generator=g, dtype=torch.float64) * 2 - 1) * (math.pi / 2 - 1e-3)
    y = (torch.rand(200, generator=g, dtype=torch.float64) * 2 - 1) * math.pi
    q = qm.quat_from_euler_xyz(r, p, y)
    # R = Rz(yaw) Ry(pitch) Rx(roll)
    qz = qm.quat_from_axis_angle(torch.tensor([0.0, 0.0, 1.0], dtype=torch.float64), y)
    qy = qm.quat_from_axis_angle(torch.tensor([0.0, 1.0, 0.0], dtype=torch.float64), p)
    qx = qm.quat_from_axis_angle(torch.tensor([1.0, 0.0, 0.0], dtype=torch.float64), r)
    torch.testing.assert_close(q, qm.quat_mul(qz, qm.quat_mul(qy, qx)))
    for got, want in zip(qm.quat_to_euler_xyz(q), (r, p, y)):
        torch.testing.assert_close(qm.wrap_to_pi(got - want), torch.zeros_like(want), atol=1e-9, rtol=0)


def test_conjugate_and_wrap_to_pi():
    q = _random_quats(10)
    ident = torch.tensor([1.0, 0.0, 0.0, 0.0], dtype=torch.float64).expand(10, 4)
    torch.testing.assert_close(qm.quat_mul(q, qm.quat_conjugate(q)), ident)
    a = torch.tensor([0.0, math.pi / 2, 3 * math.pi / 2, -3 * math.pi / 2, 7.0, -math.pi])
    w = qm.wrap_to_pi(a)
    assert torch.all(w >= -math.pi) and torch.all(w < math.pi)
    torch.testing.assert_close(torch.cos(w), torch.cos(a))
    torch.testing.assert_close(torch.sin(w), torch.sin(a), atol=1e-6, rtol=0)
    torch.testing.assert_close(w[:4], torch.tensor([0.0, math.pi / 2, -math.pi / 2, math.pi / 2]))
