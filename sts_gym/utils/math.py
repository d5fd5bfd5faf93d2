"""Batched torch quaternion ops in MuJoCo's (w, x, y, z) convention.

All functions take quaternions of shape ``(..., 4)`` and vectors of shape ``(..., 3)``
with matching (broadcastable) leading dims, and assume unit quaternions unless noted.
A quaternion ``q`` maps body-frame vectors to the world frame (MuJoCo's ``xquat`` /
free-joint ``qpos[3:7]``): ``v_world = quat_rotate(q, v_body)``.
"""

from __future__ import annotations

import math

import torch

__all__ = [
    "normalize",
    "projected_gravity",
    "quat_conjugate",
    "quat_from_axis_angle",
    "quat_from_euler_xyz",
    "quat_mul",
    "quat_rotate",
    "quat_rotate_inverse",
    "quat_to_euler_xyz",
    "roll_pitch_from_quat",
    "tilt_angle",
    "wrap_to_pi",
]


def normalize(x: torch.Tensor, eps: float = 1e-9) -> torch.Tensor:
    """Normalize along the last dim."""
    return x / x.norm(dim=-1, keepdim=True).clamp_min(eps)


def quat_conjugate(q: torch.Tensor) -> torch.Tensor:
    """Conjugate (= inverse for unit quaternions)."""
    return torch.cat((q[..., :1], -q[..., 1:]), dim=-1)


def quat_mul(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Hamilton product ``a * b`` (apply ``b`` first, then ``a``), like ``mju_mulQuat``."""
    aw, ax, ay, az = a.unbind(-1)
    bw, bx, by, bz = b.unbind(-1)
    return torch.stack(
        (
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ),
        dim=-1,
    )


def quat_rotate(q: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
    """Rotate ``v`` by ``q`` (body -> world), like ``mju_rotVecQuat``."""
    u, v = torch.broadcast_tensors(q[..., 1:], v)
    t = 2.0 * torch.linalg.cross(u, v, dim=-1)
    return v + q[..., :1] * t + torch.linalg.cross(u, t, dim=-1)


def quat_rotate_inverse(q: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
    """Rotate ``v`` by the inverse of ``q`` (world -> body)."""
    return quat_rotate(quat_conjugate(q), v)


def quat_from_axis_angle(axis: torch.Tensor, angle: torch.Tensor | float) -> torch.Tensor:
    """Quaternion rotating by ``angle`` (rad) about ``axis`` (normalized internally)."""
    axis = normalize(axis)
    angle = torch.as_tensor(angle, dtype=axis.dtype, device=axis.device)
    axis, half = torch.broadcast_tensors(axis, 0.5 * angle.unsqueeze(-1))
    return torch.cat((torch.cos(half[..., :1]), torch.sin(half) * axis), dim=-1)


def quat_from_euler_xyz(roll: torch.Tensor, pitch: torch.Tensor, yaw: torch.Tensor) -> torch.Tensor:
    """Quaternion of ``Rz(yaw) @ Ry(pitch) @ Rx(roll)`` (inverse of ``quat_to_euler_xyz``)."""
    cr, sr = torch.cos(roll * 0.5), torch.sin(roll * 0.5)
    cp, sp = torch.cos(pitch * 0.5), torch.sin(pitch * 0.5)
    cy, sy = torch.cos(yaw * 0.5), torch.sin(yaw * 0.5)
    return torch.stack(
        (
            cy * cp * cr + sy * sp * sr,
            cy * cp * sr - sy * sp * cr,
            cy * sp * cr + sy * cp * sr,
            sy * cp * cr - cy * sp * sr,
        ),
        dim=-1,
    )


def quat_to_euler_xyz(q: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """``(roll, pitch, yaw)`` with ``R = Rz(yaw) @ Ry(pitch) @ Rx(roll)``, each in ``[-pi, pi]``.

    Same convention as Isaac Gym's ``get_euler_xyz`` but wrapped to ``[-pi, pi]``
    instead of ``[0, 2pi)``; pitch is in ``[-pi/2, pi/2]``.
    """
    w, x, y, z = q.unbind(-1)
    roll = torch.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    pitch = torch.asin((2.0 * (w * y - z * x)).clamp(-1.0, 1.0))
    yaw = torch.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    return roll, pitch, yaw


roll_pitch_from_quat = quat_to_euler_xyz
"""Alias of ``quat_to_euler_xyz`` (returns ``(roll, pitch, yaw)``)."""


def projected_gravity(q: torch.Tensor) -> torch.Tensor:
    """World gravity direction ``(0, 0, -1)`` expressed in the body frame, shape ``(..., 3)``."""
    w, x, y, z = q.unbind(-1)
    # -(third row of R(q)) = R^T @ (0, 0, -1)
    return torch.stack(
        (
            -2.0 * (x * z - w * y),
            -2.0 * (y * z + w * x),
            -(1.0 - 2.0 * (x * x + y * y)),
        ),
        dim=-1,
    )


def tilt_angle(q: torch.Tensor) -> torch.Tensor:
    """Angle (rad, in ``[0, pi]``) between the body z axis and the world z axis."""
    w, x, y, z = q.unbind(-1)
    # Body z axis in world = third column of R(q); atan2 stays accurate near 0 and pi.
    zx = 2.0 * (x * z + w * y)
    zy = 2.0 * (y * z - w * x)
    zz = 1.0 - 2.0 * (x * x + y * y)
    return torch.atan2(torch.sqrt(zx * zx + zy * zy), zz)


def wrap_to_pi(angles: torch.Tensor) -> torch.Tensor:
    """Wrap angles (rad) to ``[-pi, pi)``."""
    return torch.remainder(angles + math.pi, 2.0 * math.pi) - math.pi
