"""Warp version of :func:`sts_gym.envs.mdp.cop.support_hull_centroid`: one kernel launch, one thread per env.

The torch version costs ~190 small kernel launches per call on a GPU; this one costs one. The kernel
replays the torch algorithm edge by edge (same tolerances, same re-centring on the contact mean, same
duplicate / collinear rules), so both agree to float32 rounding. K is small (8 foot corners), so the
O(K^3) edge test per thread is cheaper than any sort-based hull would be.

Sync-free: inputs are wrapped with ``wp.from_torch`` (no copy for float32 / bool tensors, any strides),
the output is allocated with torch, and the launch goes on the current torch CUDA stream.
"""

from __future__ import annotations

import torch

from sts_gym.utils.quiet_warp import wp

__all__ = ["support_hull_centroid_warp"]


@wp.func
def _is_dup_of_earlier(
    pts: wp.array3d(dtype=wp.float32),
    contact: wp.array2d(dtype=wp.bool),
    n: int,
    i: int,
    xi: float,
    yi: float,
    mx: float,
    my: float,
    tol: float,
) -> bool:
    # Point i duplicates (within tol) a contacting point of lower index.
    for j in range(i):
        if contact[n, j]:
            dx = (pts[n, j, 0] - mx) - xi
            dy = (pts[n, j, 1] - my) - yi
            if wp.sqrt(dx * dx + dy * dy) <= tol:
                return True
    return False


@wp.kernel(enable_backward=False)
def _hull_centroid_kernel(
    pts: wp.array3d(dtype=wp.float32),  # (N, K, 2)
    contact: wp.array2d(dtype=wp.bool),  # (N, K)
    fallback: wp.array2d(dtype=wp.float32),  # (N, 2)
    tol: float,
    area_eps: float,
    out: wp.array2d(dtype=wp.float32),  # (N, 2)
):
    n = wp.tid()
    k = pts.shape[1]

    # Contact mean (the re-centring origin and the degenerate-hull answer).
    cnt = int(0)
    sx = float(0.0)
    sy = float(0.0)
    for m in range(k):
        if contact[n, m]:
            sx += pts[n, m, 0]
            sy += pts[n, m, 1]
            cnt += 1
    if cnt == 0:
        out[n, 0] = fallback[n, 0]
        out[n, 1] = fallback[n, 1]
        return
    inv = 1.0 / float(cnt)
    mx = sx * inv
    my = sy * inv

    # Shoelace sums over the CCW hull edges i -> j (same edge rule as cop.support_hull).
    area2 = float(0.0)
    mox = float(0.0)
    moy = float(0.0)
    if cnt >= 3:  # 1-2 contacts enclose zero area (torch gets area exactly 0 there too)
        for i in range(k):
            if not contact[n, i]:
                continue
            xi = pts[n, i, 0] - mx
            yi = pts[n, i, 1] - my
            if _is_dup_of_earlier(pts, contact, n, i, xi, yi, mx, my, tol):
                continue
            for j in range(k):
                if j == i or not contact[n, j]:
                    continue
                xj = pts[n, j, 0] - mx
                yj = pts[n, j, 1] - my
                dxi = xj - xi
                dyi = yj - yi
                len2 = dxi * dxi + dyi * dyi
                length = wp.sqrt(len2)
                if length <= tol:
                    continue
                if _is_dup_of_earlier(pts, contact, n, j, xj, yj, mx, my, tol):
                    continue
                tl = tol * length
                tl2 = tl * length
                ok = bool(True)
                for m in range(k):
                    if contact[n, m]:
                        dxm = (pts[n, m, 0] - mx) - xi
                        dym = (pts[n, m, 1] - my) - yi
                        cross = dxi * dym - dyi * dxm
                        dot = dxi * dxm + dyi * dym
                        # every contact on the left of i -> j (within tol) ...
                        if cross < -tl:
                            ok = False
                            break
                        # ... and none strictly inside the segment (collinear chains keep short edges)
                        if wp.abs(cross) <= tl and dot > tl2 and dot < len2 - tl2:
                            ok = False
                            break
                if ok:
                    cr = xi * yj - yi * xj
                    area2 += cr
                    mox += (xi + xj) * cr
                    moy += (yi + yj) * cr

    if area2 > 0.0 and 0.5 * area2 > area_eps:
        d = wp.max(3.0 * area2, 1.0e-12)
        out[n, 0] = mx + mox / d
        out[n, 1] = my + moy / d
    else:
        out[n, 0] = mx
        out[n, 1] = my


_stream_cache: dict[tuple[int, int], wp.Stream] = {}


def _torch_stream(device: torch.device) -> wp.Stream:
    """The current torch CUDA stream of ``device`` as a (cached) Warp stream."""
    ts = torch.cuda.current_stream(device)
    key = (ts.device_index, ts.cuda_stream)
    s = _stream_cache.get(key)
    if s is None:
        s = wp.stream_from_torch(ts)
        _stream_cache[key] = s
    return s


def support_hull_centroid_warp(
    points_xy: torch.Tensor,
    in_contact: torch.Tensor,
    fallback_xy: torch.Tensor,
    tol: float = 1e-5,
    area_eps: float = 1e-8,
) -> torch.Tensor:
    """Area centroid of the convex hull of the contacting points (one Warp launch).

    Same semantics as :func:`sts_gym.envs.mdp.cop.support_hull_centroid`: 0 contacts -> ``fallback_xy``;
    1-2 contacts or (near) zero area -> contact mean; else the hull's area centroid.

    Args:
        points_xy: (N, K, 2) float32 (other float dtypes are cast); any strides.
        in_contact: (N, K) bool (other dtypes are cast with ``.bool()``); any strides.
        fallback_xy: (N, 2) or broadcastable to it (e.g. (2,)), float32.
        All on one device (CPU or CUDA).
    Returns:
        (N, 2) float32, a fresh torch tensor on the inputs' device.
    """
    n, k, two = points_xy.shape
    if two != 2 or tuple(in_contact.shape) != (n, k):
        raise ValueError(
            f"expected points (N, K, 2) and in_contact (N, K), got {tuple(points_xy.shape)}, {tuple(in_contact.shape)}"
        )
    dev = points_xy.device
    if in_contact.device != dev or fallback_xy.device != dev:
        raise ValueError("points_xy, in_contact and fallback_xy must be on the same device")
    if points_xy.dtype != torch.float32:
        points_xy = points_xy.float()
    if in_contact.dtype != torch.bool:
        in_contact = in_contact.bool()
    if fallback_xy.dtype != torch.float32:
        fallback_xy = fallback_xy.float()
    fallback_xy = fallback_xy.expand(n, 2)  # a view (stride 0 where broadcast); Warp reads any strides

    out = torch.empty((n, 2), dtype=torch.float32, device=dev)
    if n == 0:
        return out
    wp.init()  # no-op once Warp is initialised
    wdev = wp.device_from_torch(dev)
    stream = _torch_stream(dev) if dev.type == "cuda" else None
    wp.launch(
        _hull_centroid_kernel,
        dim=n,
        inputs=[
            wp.from_torch(points_xy, dtype=wp.float32, requires_grad=False, return_ctype=True),
            wp.from_torch(in_contact, dtype=wp.bool, requires_grad=False, return_ctype=True),
            wp.from_torch(fallback_xy, dtype=wp.float32, requires_grad=False, return_ctype=True),
            float(tol),
            float(area_eps),
        ],
        outputs=[wp.from_torch(out, dtype=wp.float32, requires_grad=False, return_ctype=True)],
        device=wdev,
        stream=stream,
        record_tape=False,
    )
    return out
