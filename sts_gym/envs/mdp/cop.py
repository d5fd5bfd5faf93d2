"""Centre of pressure, foot support hull and capture point (batched, sync-free).

All functions take a leading env dimension ``N`` and run on any device without
host synchronisation, so they are safe to call inside the env step.
"""

from __future__ import annotations

import torch
from torch import Tensor

__all__ = [
    "FOOT_CONTACT_FORCE",
    "capture_point",
    "centre_of_pressure",
    "point_in_support_polygon",
    "support_hull",
    "support_hull_area_centroid",
    "support_hull_centroid",
    "support_hull_polygon",
]

FOOT_CONTACT_FORCE = 1.0  # N: a sole corner counts as in contact (a support polygon vertex) above this


def centre_of_pressure(forces: Tensor, points: Tensor, fallback: Tensor, eps: float = 1e-3) -> Tensor:
    """Force-weighted mean of the sensor points; ``fallback`` where total force < ``eps``.

    Args:
        forces: (N, S) normal forces of the touch sensors (negative values are clamped to 0).
        points: (N, S, 3) world positions of the sensors.
        fallback: (N, 3) point used in flight (the caller passes the feet midpoint).
    Returns:
        (N, 3) centre of pressure.
    """
    f = forces.clamp_min(0.0)
    total = f.sum(dim=-1, keepdim=True)
    cop = (f.unsqueeze(-1) * points).sum(dim=-2) / total.clamp_min(eps)
    return torch.where(total >= eps, cop, fallback.expand_as(cop))


def _cross2(a: Tensor, b: Tensor) -> Tensor:
    return a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]


def support_hull(points_xy: Tensor, in_contact: Tensor, tol: float = 1e-5) -> Tensor:
    """Directed edges of the convex hull of the contacting points.

    ``edges[n, i, j]`` is True iff ``i -> j`` is a counter-clockwise hull edge: both points
    are contacting, distinct, every contacting point lies on the left of (or within ``tol``
    of) the line ``i -> j``, and no contacting point lies strictly inside the segment, so a
    collinear chain ``a, b, c`` yields ``a->b, b->c`` but not ``a->c``. Duplicated points
    (within ``tol``) are represented by their lowest index only.

    For fewer than 3 non-collinear contacts the edge set is degenerate (empty, or both
    directions of a segment chain) and encloses zero area.

    Args:
        points_xy: (N, K, 2) planar points (e.g. the 8 foot corners).
        in_contact: (N, K) bool.
        tol: positional tolerance in the units of ``points_xy``.
    Returns:
        (N, K, K) bool edge mask.
    """
    k = points_xy.shape[1]
    c = in_contact.bool()
    # Work relative to the contact mean to limit cancellation in float32.
    p = points_xy - _masked_mean(points_xy, c)[:, None, :]
    x, y = p[..., 0], p[..., 1]
    dx = x[:, None, :] - x[:, :, None]  # dx[n, i, j] = x_j - x_i
    dy = y[:, None, :] - y[:, :, None]
    len2 = dx * dx + dy * dy
    length = len2.sqrt()
    pair_c = c[:, :, None] & c[:, None, :]

    idx = torch.arange(k, device=p.device)
    lower = idx[None, :] < idx[:, None]  # lower[i, j] = j < i
    dup_of_earlier = (pair_c & (length <= tol) & lower).any(dim=-1)  # (N, K)
    unique = c & ~dup_of_earlier

    # For every line i -> j and point m (N, K_i, K_j, K_m): cross = |d_ij| * signed distance
    # of m from the line, dot = |d_ij| * projection of m along it.
    dxi, dyi = dx[:, :, :, None], dy[:, :, :, None]
    dxm, dym = dx[:, :, None, :], dy[:, :, None, :]
    cross = dxi * dym - dyi * dxm
    dot = dxi * dxm + dyi * dym
    tl = (tol * length)[..., None]
    tl2 = tl * length[..., None]
    cm = c[:, None, None, :]
    all_left = cross.masked_fill(~cm, torch.inf).amin(dim=-1) >= -tl[..., 0]
    strictly_between = cm & (cross.abs() <= tl) & (dot > tl2) & (dot < len2[..., None] - tl2)
    no_between = ~strictly_between.any(dim=-1)

    uniq_pair = unique[:, :, None] & unique[:, None, :]
    return uniq_pair & (length > tol) & all_left & no_between


def support_hull_polygon(points_xy: Tensor, in_contact: Tensor, tol: float = 1e-5) -> Tensor:
    """The support hull of one set of points as its counter-clockwise vertices, (M, 2), by walking the edges of
    `support_hull` (for plots and reports; not batched). Fewer than 3 non-collinear contacts: (0, 2).

    Args:
        points_xy: (K, 2) planar points; in_contact: (K,) bool.
    """
    edges = support_hull(points_xy[None], in_contact[None].bool(), tol)[0]
    successor = {int(i): int(j) for i, j in edges.nonzero().tolist()}
    if len(successor) < 3 or any((edges[i].sum() != 1) for i in successor):
        return points_xy.new_zeros((0, 2))
    start = min(successor)
    order = [start]
    while (nxt := successor[order[-1]]) != start and len(order) <= len(successor):
        order.append(nxt)
    return points_xy[order]


def _masked_mean(x: Tensor, mask: Tensor) -> Tensor:
    """Mean of x (N, K, D) over K where mask (N, K); zeros where no entries."""
    w = mask.to(x.dtype).unsqueeze(-1)
    return (x * w).sum(dim=-2) / w.sum(dim=-2).clamp_min(1.0)


def support_hull_area_centroid(
    points_xy: Tensor, in_contact: Tensor, tol: float = 1e-5
) -> tuple[Tensor, Tensor, Tensor]:
    """Shoelace area and area centroid of the support hull.

    Returns:
        ``(area (N,), centroid (N, 2), edges (N, K, K))``; the centroid is only meaningful
        where ``area`` is clearly positive (it is the contact mean where the area is 0).
    """
    c = in_contact.bool()
    mean = _masked_mean(points_xy, c)
    p = points_xy - mean[:, None, :]
    edges = support_hull(points_xy, c, tol)
    e = edges.to(p.dtype)
    pi = p[:, :, None, :]
    pj = p[:, None, :, :]
    cr = _cross2(pi, pj) * e  # (N, K, K)
    area2 = cr.sum(dim=(-1, -2))  # twice the signed area
    moment = ((pi + pj) * cr[..., None]).sum(dim=(1, 2))
    pos = (area2 > 0).unsqueeze(-1)
    cen = torch.where(pos, moment / (3.0 * area2).unsqueeze(-1).clamp_min(1e-12), torch.zeros_like(moment))
    return 0.5 * area2, cen + mean, edges


def support_hull_centroid(
    points_xy: Tensor,
    in_contact: Tensor,
    fallback_xy: Tensor,
    tol: float = 1e-5,
    area_eps: float = 1e-8,
    hull: tuple[Tensor, Tensor, Tensor] | None = None,
) -> Tensor:
    """Area centroid of the convex hull of the contacting points.

    0 contacts -> ``fallback_xy``; 1-2 contacts or (near) zero area -> contact mean.
    ``hull`` may pass a precomputed :func:`support_hull_area_centroid` result.

    Args:
        points_xy: (N, K, 2); in_contact: (N, K) bool; fallback_xy: (N, 2).
    Returns:
        (N, 2).
    """
    c = in_contact.bool()
    area, cen, _ = support_hull_area_centroid(points_xy, c, tol) if hull is None else hull
    mean = _masked_mean(points_xy, c)
    out = torch.where((area > area_eps).unsqueeze(-1), cen, mean)
    return torch.where(c.any(dim=-1, keepdim=True), out, fallback_xy.expand_as(out))


def point_in_support_polygon(
    p_xy: Tensor,
    points_xy: Tensor,
    in_contact: Tensor,
    tol: float = 0.0,
    hull: tuple[Tensor, Tensor, Tensor] | None = None,
    hull_tol: float = 1e-5,
    area_eps: float = 1e-8,
) -> Tensor:
    """Whether ``p_xy`` (N, 2) lies inside the support hull (boundary counts as inside).

    ``tol`` > 0 grows the polygon by that distance. False when the hull has zero area
    (fewer than 3 non-collinear contacts). Pass ``hull`` (the result of
    :func:`support_hull_area_centroid` for the same points) to avoid recomputing it.
    """
    area, _, edges = support_hull_area_centroid(points_xy, in_contact, hull_tol) if hull is None else hull
    d = points_xy[:, None, :, :] - points_xy[:, :, None, :]  # p_j - p_i
    r = p_xy[:, None, None, :] - points_xy[:, :, None, :]  # p - p_i
    signed = _cross2(d, r) / d.norm(dim=-1).clamp_min(1e-12)
    inside = ((signed >= -tol) | ~edges).all(dim=-1).all(dim=-1)
    return inside & (area > area_eps)


def capture_point(com: Tensor, com_vel: Tensor, g: float = 9.81, z_min: float = 1e-2) -> Tensor:
    """Instantaneous capture point ``com_xy + v_xy / sqrt(g / z)`` (z clamped to ``z_min``).

    Args:
        com: (N, 3) centre of mass; com_vel: (N, 3) its velocity. ``z`` is measured from
            the ground plane (z = 0).
    Returns:
        (N, 2).
    """
    omega = torch.sqrt(g / com[..., 2:3].clamp_min(z_min))
    return com[..., :2] + com_vel[..., :2] / omega
