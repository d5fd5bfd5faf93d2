"""The Warp support-hull centroid agrees with the torch reference in sts_gym.envs.mdp.cop."""

import contextlib

import pytest
import torch
import warp as wp

wp.config.quiet = True
wp.config.log_level = wp.LOG_WARNING

from sync_guard import forbid_host_sync  # noqa: E402
from test_cop import HEXAGON, LEFT, RIGHT, SQUARE, _batch, _shoelace  # noqa: E402

from sts_gym.envs.mdp import cop_warp  # noqa: E402
from sts_gym.envs.mdp.cop import support_hull_centroid  # noqa: E402
from sts_gym.envs.mdp.cop_warp import support_hull_centroid_warp  # noqa: E402

ATOL = 1e-5


def _both(pts, c, fb, **kw):
    return support_hull_centroid_warp(pts, c, fb, **kw), support_hull_centroid(pts, c, fb, **kw)


def _random_sets(n, k, grid, p_contact, seed, offset=(0.0, 0.0)):
    g = torch.Generator().manual_seed(seed)
    pts = torch.rand(n, k, 2, generator=g, dtype=torch.float64) * 0.5 - 0.25
    if grid is not None:  # snapping creates many duplicate and collinear points
        pts = torch.round(pts / grid) * grid
    pts = pts + torch.tensor(offset, dtype=torch.float64)
    contact = torch.rand(n, k, generator=g) < p_contact
    fb = torch.rand(n, 2, generator=g) + torch.tensor(offset).float()
    return pts.float(), contact, fb


@pytest.mark.parametrize("grid", [None, 0.1, 0.05])
@pytest.mark.parametrize("p_contact", [0.3, 0.7, 0.95])
def test_matches_torch_on_random_sets(grid, p_contact):
    pts, c, fb = _random_sets(500, 8, grid, p_contact, seed=hash((grid, p_contact)) % 2**31)
    got, ref = _both(pts, c, fb)
    torch.testing.assert_close(got, ref, atol=ATOL, rtol=0)
    # the sample does exercise every branch
    nc = c.sum(-1)
    assert bool((nc == 0).any() or p_contact > 0.5) and bool((nc >= 3).any())


@pytest.mark.parametrize("grid", [None, 0.1])
def test_matches_torch_far_from_origin(grid):
    pts, c, fb = _random_sets(1000, 8, grid, 0.7, seed=3, offset=(12.3, -45.6))
    got, ref = _both(pts, c, fb)
    torch.testing.assert_close(got, ref, atol=2e-5, rtol=0)


@pytest.mark.parametrize("k", [3, 16])
def test_matches_torch_other_k(k):
    pts, c, fb = _random_sets(300, k, 0.1, 0.6, seed=k)
    got, ref = _both(pts, c, fb)
    torch.testing.assert_close(got, ref, atol=ATOL, rtol=0)


# tol = 0 only on points in general position: on a grid, exact collinearity under float32 rounding is a coin toss.
@pytest.mark.parametrize("tol,area_eps,grid", [(1e-3, 1e-8, 0.1), (1e-5, 5e-3, 0.1), (0.0, 0.0, None)])
def test_matches_torch_other_tolerances(tol, area_eps, grid):
    pts, c, fb = _random_sets(500, 8, grid, 0.7, seed=11)
    got, ref = _both(pts, c, fb, tol=tol, area_eps=area_eps)
    torch.testing.assert_close(got, ref, atol=ATOL, rtol=0)


def test_crafted_cases():
    side = [(x - 0.1, y) for x, y in LEFT]
    toe = [False, True, True, False] + [True] * 4
    cases = [
        ([SQUARE[2], SQUARE[0], SQUARE[3], SQUARE[1]], [True] * 4),  # shuffled unit square
        (LEFT + RIGHT, [True] * 8),  # two-feet hexagon
        (side + RIGHT, [True] * 8),  # side-by-side rectangle
        (RIGHT + LEFT, [True] * 8),
        (LEFT + RIGHT, toe),  # left heel lifted
        (SQUARE + [(0.5, 0.5), (0.2, 0.7), (0.9, 0.1)], [True] * 7),  # interior points
        (SQUARE + [(0.5, 0.0), (1.0, 0.5), (0.25, 0.0), (0.0, 0.75)], [True] * 8),  # collinear chains
        ([(0.0, 0.0), (1.0, 0.0), (2.0, 0.0), (0.5, 0.0), (1.0, 1.0), (0.0, 2.0)], [True] * 6),
        (SQUARE + [(1.0, 1.0), (0.0, 0.0), (1.0, 1.0)], [True] * 7),  # duplicated corners
        (SQUARE, [False] * 4),  # 0 contacts -> fallback
        (SQUARE, [False, False, True, False]),  # 1 contact
        (SQUARE, [True, False, True, False]),  # 2 contacts
        ([(0.0, 0.0), (1.0, 1.0), (3.0, 3.0)], [True] * 3),  # collinear -> mean
        ([(0.0, 0.0), (2.0, 0.0), (2.0, 0.0), (0.0, 0.0)], [True] * 4),  # duplicated segment
        (LEFT + RIGHT, [True] * 4 + [False] * 4),  # one foot flat
    ]
    pts, c = _batch(cases)
    fb = torch.tensor([[7.0, -7.0]]).expand(len(cases), 2)
    got, ref = _both(pts, c, fb)
    torch.testing.assert_close(got, ref, atol=ATOL, rtol=0)
    _, toe_cen = _shoelace([(0.0, -0.2), (0.2, -0.2), (0.3, 0.1), (0.3, 0.2), (0.0, -0.1)])
    _, hex_cen = _shoelace(HEXAGON)
    expected = torch.tensor(
        [
            [0.5, 0.5],
            list(hex_cen),
            [0.1, 0.0],
            [0.15, 0.0],
            list(toe_cen),
            [0.5, 0.5],
            [0.5, 0.5],
            [2 / 3, 2 / 3],
            [0.5, 0.5],
            [7.0, -7.0],
            [1.0, 1.0],
            [0.5, 0.5],
            [4 / 3, 4 / 3],
            [1.0, 0.0],
            [0.2, 0.15],
        ]
    )
    torch.testing.assert_close(got, expected, atol=ATOL, rtol=0)
    assert hex_cen == pytest.approx((0.15, 0.0))


def test_far_from_origin_hexagon():
    off = (12.3, -45.6)
    pts, c = _batch([([(x + off[0], y + off[1]) for x, y in LEFT + RIGHT], [True] * 8)])
    got, ref = _both(pts, c, torch.zeros(1, 2))
    torch.testing.assert_close(got, torch.tensor([[0.15 + off[0], off[1]]]), atol=1e-4, rtol=0)
    torch.testing.assert_close(got, ref, atol=2e-5, rtol=0)


def test_env_layout_views_dtypes_and_broadcast():
    # The env passes views: touch_pos[:, :8, :2] (N, 9, 3) and feet_mid[:, :2] (N, 3); no copies needed.
    g = torch.Generator().manual_seed(7)
    n = 256
    touch_pos = torch.rand(n, 9, 3, generator=g) * 0.4
    force = torch.rand(n, 9, generator=g)
    feet_mid = torch.rand(n, 3, generator=g)
    pts, c, fb = touch_pos[:, :8, :2], force[:, :8] > 0.4, feet_mid[:, :2]
    assert not pts.is_contiguous() and not fb.is_contiguous()
    got, ref = _both(pts, c, fb)
    torch.testing.assert_close(got, ref, atol=ATOL, rtol=0)
    # float64 points and a 0/1 float mask are cast; a (2,) fallback broadcasts
    fb2 = torch.tensor([5.0, -5.0])
    got2 = support_hull_centroid_warp(pts.double(), c.float(), fb2)
    torch.testing.assert_close(got2, support_hull_centroid(pts, c, fb2), atol=ATOL, rtol=0)
    assert got2.dtype == torch.float32 and got2.shape == (n, 2)
    # empty batch
    assert support_hull_centroid_warp(pts[:0], c[:0], fb[:0]).shape == (0, 2)


@contextlib.contextmanager
def forbid_warp_sync():
    """Make Warp's and torch.cuda's explicit synchronisation entry points raise."""
    ctx = wp._src.context
    patched = []

    def boom(name):
        def f(*args, **kwargs):
            raise RuntimeError(f"host sync via {name}")

        return f

    targets = [(wp, n) for n in ("synchronize", "synchronize_device", "synchronize_stream", "synchronize_event")]
    targets += [(ctx, n) for n in ("synchronize", "synchronize_device", "synchronize_stream", "synchronize_event")]
    targets += [(wp.array, "numpy"), (wp.array, "list"), (wp.array, "__array__"), (wp.Stream, "synchronize")]
    targets += [(torch.cuda, "synchronize")]
    try:
        for obj, name in targets:
            if hasattr(obj, name):
                patched.append((obj, name, getattr(obj, name)))
                setattr(obj, name, boom(name))
        yield
    finally:
        for obj, name, v in reversed(patched):
            setattr(obj, name, v)


def test_does_not_sync_or_recompile():
    n = 32
    pts, c, fb = torch.rand(n, 8, 2), torch.rand(n, 8) < 0.7, torch.zeros(n, 2)
    support_hull_centroid_warp(pts, c, fb)  # load the module outside the guard
    module = cop_warp._hull_centroid_kernel.module
    execs = dict(module.execs)
    with forbid_host_sync(), forbid_warp_sync():
        for m, tol in [(n, 1e-5), (7, 1e-3), (100, 0.0)]:
            support_hull_centroid_warp(torch.rand(m, 8, 2), torch.rand(m, 8) < 0.7, torch.zeros(m, 2), tol=tol)
        out = support_hull_centroid_warp(pts, c, fb)
    torch.testing.assert_close(out, support_hull_centroid(pts, c, fb), atol=ATOL, rtol=0)
    # new N / tol reuse the one compiled module
    assert module.execs == execs


def test_warp_sync_guard_works():
    with pytest.raises(RuntimeError), forbid_warp_sync():
        wp.synchronize()
    with pytest.raises(RuntimeError), forbid_warp_sync():
        wp.zeros(2, device="cpu").numpy()
