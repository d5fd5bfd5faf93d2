import math

import pytest
import torch
from sync_guard import forbid_host_sync

from sts_gym.envs.mdp.cop import (
    capture_point,
    centre_of_pressure,
    point_in_support_polygon,
    support_hull,
    support_hull_area_centroid,
    support_hull_centroid,
    support_hull_polygon,
)


def _pad(points, contact, k=8):
    """Pad a case to K points; padding points are far away and not in contact."""
    pts = list(points) + [(50.0, -50.0)] * (k - len(points))
    c = list(contact) + [False] * (k - len(contact))
    return pts, c


def _batch(cases, k=8):
    pts, cs = zip(*(_pad(p, c, k) for p, c in cases))
    return torch.tensor(pts, dtype=torch.float32), torch.tensor(cs)


def _shoelace(poly):
    """Reference area / centroid of a hand-ordered CCW polygon."""
    a = cx = cy = 0.0
    for (x0, y0), (x1, y1) in zip(poly, poly[1:] + poly[:1]):
        cr = x0 * y1 - x1 * y0
        a += cr
        cx += (x0 + x1) * cr
        cy += (y0 + y1) * cr
    return a / 2, (cx / (3 * a), cy / (3 * a))


SQUARE = [(0.0, 0.0), (1.0, 0.0), (1.0, 1.0), (0.0, 1.0)]
# Left foot forward of the right foot: the hull is the hexagon below.
LEFT = [(0.1, 0.1), (0.3, 0.1), (0.3, 0.2), (0.1, 0.2)]
RIGHT = [(0.0, -0.2), (0.2, -0.2), (0.2, -0.1), (0.0, -0.1)]
HEXAGON = [(0.0, -0.2), (0.2, -0.2), (0.3, 0.1), (0.3, 0.2), (0.1, 0.2), (0.0, -0.1)]


# ---------------------------------------------------------------- COP
def test_cop_single_equal_weighted_and_flight():
    pts = torch.tensor([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [1.0, 2.0, 0.0], [0.0, 2.0, 0.4]])
    points = pts.expand(5, 4, 3).clone()
    forces = torch.tensor(
        [
            [0.0, 0.0, 300.0, 0.0],  # all weight on one sensor
            [10.0, 10.0, 10.0, 10.0],  # equal
            [30.0, 10.0, 0.0, 0.0],  # 3:1 between the first two
            [1e-4, 2e-4, 0.0, 0.0],  # flight: below eps
            [-5.0, 10.0, 0.0, 0.0],  # negative readings are ignored
        ]
    )
    fallback = torch.tensor([[9.0, 9.0, 9.0]]).expand(5, 3)
    cop = centre_of_pressure(forces, points, fallback)
    expected = torch.tensor([[1.0, 2.0, 0.0], [0.5, 1.0, 0.1], [0.25, 0.0, 0.0], [9.0, 9.0, 9.0], [1.0, 0.0, 0.0]])
    torch.testing.assert_close(cop, expected)


def test_cop_nine_sensors_pelvis_and_feet():
    # 8 foot corners at z=0 carrying 50 N each, pelvis sensor at (-0.3, 0, 0.4) carrying 400 N.
    feet = torch.tensor([[x, y, 0.0] for x, y in LEFT + RIGHT])
    pelvis = torch.tensor([[-0.3, 0.0, 0.4]])
    points = torch.cat([feet, pelvis])[None]
    forces = torch.tensor([[50.0] * 8 + [400.0]])
    cop = centre_of_pressure(forces, points, torch.zeros(1, 3))
    feet_mean = feet.mean(0)
    expected = (400.0 * feet_mean + 400.0 * pelvis[0]) / 800.0
    torch.testing.assert_close(cop[0], expected)


# ---------------------------------------------------------------- hull
def test_unit_square_edges_and_centroid():
    pts, c = _batch([([SQUARE[2], SQUARE[0], SQUARE[3], SQUARE[1]], [True] * 4)])
    edges = support_hull(pts, c)
    # shuffled order: index 0=(1,1), 1=(0,0), 2=(0,1), 3=(1,0); CCW: (0,0)->(1,0)->(1,1)->(0,1)
    expected = {(1, 3), (3, 0), (0, 2), (2, 1)}
    got = {tuple(e) for e in edges[0].nonzero().tolist()}
    assert got == expected
    area, cen, _ = support_hull_area_centroid(pts, c)
    torch.testing.assert_close(area, torch.tensor([1.0]))
    torch.testing.assert_close(cen, torch.tensor([[0.5, 0.5]]))
    torch.testing.assert_close(support_hull_centroid(pts, c, torch.zeros(1, 2)), torch.tensor([[0.5, 0.5]]))


def test_two_feet_hexagon_and_rectangle():
    # By hand: bounding box [0, 0.3] x [-0.2, 0.2] (area 0.12, centre (0.15, 0)) minus two
    # corner triangles of legs 0.1 x 0.3 (area 0.015 each): bottom right with centroid
    # (0.8/3, -0.1), top left with centroid (0.1/3, 0.1)
    # -> area 0.09, centroid ((0.018 - 0.004 - 0.0005) / 0.09, 0) = (0.15, 0).
    area_ref, cen_ref = _shoelace(HEXAGON)
    assert area_ref == pytest.approx(0.09)
    assert cen_ref == pytest.approx((0.15, 0.0))
    # Side-by-side feet: hull is the rectangle [0, 0.2] x [-0.2, 0.2].
    side = [(x - 0.1, y) for x, y in LEFT]
    pts, c = _batch([(LEFT + RIGHT, [True] * 8), (side + RIGHT, [True] * 8), (RIGHT + LEFT, [True] * 8)])
    area, cen, _ = support_hull_area_centroid(pts, c)
    torch.testing.assert_close(area, torch.tensor([0.09, 0.08, 0.09]))
    torch.testing.assert_close(cen, torch.tensor([[0.15, 0.0], [0.1, 0.0], [0.15, 0.0]]))
    # Left foot forward with its heel lifted: only its toe corners (0.3, 0.1), (0.3, 0.2) touch.
    # Hull = the hexagon minus the triangle (0.3,0.2) (0.1,0.2) (0,-0.1) (area 0.03, centroid
    # (0.4/3, 0.1)) -> area 0.06, centroid ((0.0135 - 0.004) / 0.06, -0.003 / 0.06).
    toe = [False, True, True, False] + [True] * 4
    area_t, cen_t = _shoelace([(0.0, -0.2), (0.2, -0.2), (0.3, 0.1), (0.3, 0.2), (0.0, -0.1)])
    assert area_t == pytest.approx(0.06)
    assert cen_t == pytest.approx((0.0095 / 0.06, -0.05))
    pts, c = _batch([(LEFT + RIGHT, toe)])
    got = support_hull_centroid(pts, c, torch.zeros(1, 2))
    torch.testing.assert_close(got, torch.tensor([[0.0095 / 0.06, -0.05]]))


def test_interior_collinear_and_duplicate_points():
    cases = [
        # square + interior points
        (SQUARE + [(0.5, 0.5), (0.2, 0.7), (0.9, 0.1)], [True] * 7),
        # square + points on its edges (collinear chains)
        (SQUARE + [(0.5, 0.0), (1.0, 0.5), (0.25, 0.0), (0.0, 0.75)], [True] * 8),
        # right triangle (area 2, centroid (2/3, 2/3)) with collinear points on base and hypotenuse
        ([(0.0, 0.0), (1.0, 0.0), (2.0, 0.0), (0.5, 0.0), (1.0, 1.0), (0.0, 2.0)], [True] * 6),
        # square with duplicated corners
        (SQUARE + [(1.0, 1.0), (0.0, 0.0), (1.0, 1.0)], [True] * 7),
    ]
    pts, c = _batch(cases)
    area, cen, edges = support_hull_area_centroid(pts, c)
    torch.testing.assert_close(area, torch.tensor([1.0, 1.0, 2.0, 1.0]))
    torch.testing.assert_close(cen, torch.tensor([[0.5, 0.5], [0.5, 0.5], [2 / 3, 2 / 3], [0.5, 0.5]]))
    # collinear chain on the square's bottom edge: 0->(0.25,0)->(0.5,0)->1, no shortcut edges
    e = edges[1]
    assert e[0, 6] and e[6, 4] and e[4, 1]
    assert not e[0, 1] and not e[0, 4] and not e[6, 1]
    assert int(e.sum()) == 8
    # duplicates are represented once: 4 edges only
    assert int(edges[3].sum()) == 4


def test_degenerate_hulls():
    fb = torch.tensor([[7.0, -7.0]]).expand(6, 2)
    cases = [
        (SQUARE, [False] * 4),  # 0 contacts -> fallback
        (SQUARE, [False, False, True, False]),  # 1 contact -> that point
        (SQUARE, [True, False, True, False]),  # 2 contacts -> midpoint
        ([(0.0, 0.0), (1.0, 1.0), (3.0, 3.0)], [True] * 3),  # collinear -> mean
        ([(0.0, 0.0), (2.0, 0.0), (2.0, 0.0), (0.0, 0.0)], [True] * 4),  # duplicated segment -> mean
        (LEFT + RIGHT, [True] * 4 + [False] * 4),  # one foot flat -> its rectangle centre
    ]
    pts, c = _batch(cases)
    got = support_hull_centroid(pts, c, fb)
    expected = torch.tensor([[7.0, -7.0], [1.0, 1.0], [0.5, 0.5], [4 / 3, 4 / 3], [1.0, 0.0], [0.2, 0.15]])
    torch.testing.assert_close(got, expected)
    area, _, _ = support_hull_area_centroid(pts, c)
    torch.testing.assert_close(area[:5], torch.zeros(5))


def test_hull_far_from_origin_float32():
    # world coordinates several metres away must not break the tolerance logic
    off = (12.3, -45.6)
    pts, c = _batch([([(x + off[0], y + off[1]) for x, y in LEFT + RIGHT], [True] * 8)])
    got = support_hull_centroid(pts, c, torch.zeros(1, 2))
    torch.testing.assert_close(got, torch.tensor([[0.15 + off[0], off[1]]]), atol=1e-4, rtol=0)


# ---------------------------------------------------------------- point in polygon
def test_point_in_support_polygon():
    probes = [(0.5, 0.5), (1.5, 0.5), (1.0, 0.5), (1.0, 1.0), (1.05, 0.5), (0.5, -0.01)]
    n = len(probes)
    pts, c = _batch([(SQUARE, [True] * 4)] * n)
    p = torch.tensor(probes)
    got = point_in_support_polygon(p, pts, c)
    assert got.tolist() == [True, False, True, True, False, False]
    grown = point_in_support_polygon(p, pts, c, tol=0.1)
    assert grown.tolist() == [True, False, True, True, True, True]


def test_point_in_polygon_hexagon_and_degenerate():
    pts, c = _batch([(LEFT + RIGHT, [True] * 8)] * 3)
    # (0.25, -0.15) lies in the bounding box but outside the hexagon's bottom-right cut;
    # (0.05, 0.0) is inside (gap between the feet).
    p = torch.tensor([[0.25, -0.15], [0.05, 0.0], [0.15, 0.15]])
    assert point_in_support_polygon(p, pts, c).tolist() == [False, True, True]
    # fewer than 3 contacts / collinear contacts -> False
    line = [(0.0, 0.0), (1.0, 0.0), (2.0, 0.0)]
    pts, c = _batch([(SQUARE, [True, True, False, False]), (line, [True] * 3)])
    p = torch.tensor([[0.5, 0.0], [1.0, 0.0]])
    assert point_in_support_polygon(p, pts, c).tolist() == [False, False]


# ---------------------------------------------------------------- capture point
def test_capture_point():
    com = torch.tensor([[0.1, 0.2, 9.81 / 4], [0.0, 0.0, 0.981], [1.0, 1.0, 0.0]])
    vel = torch.tensor([[0.4, -0.2, 5.0], [math.sqrt(10.0) * 0.1, 0.0, 0.0], [1.0, 0.0, 0.0]])
    cp = capture_point(com, vel)
    # omega = 2, sqrt(10); third: z clamped to 0.01 -> omega = sqrt(981)
    expected = torch.tensor([[0.3, 0.1], [0.1, 0.0], [1.0 + 1.0 / math.sqrt(981.0), 1.0]])
    torch.testing.assert_close(cp, expected)


def _ref_hull_centroid(points):
    """Andrew's monotone chain + shoelace (float64 reference); None when area is 0."""
    pts = sorted(set(points))
    if len(pts) < 3:
        return None

    def cross(o, a, b):
        return (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])

    lower, upper = [], []
    for p in pts:
        while len(lower) >= 2 and cross(lower[-2], lower[-1], p) <= 0:
            lower.pop()
        lower.append(p)
    for p in reversed(pts):
        while len(upper) >= 2 and cross(upper[-2], upper[-1], p) <= 0:
            upper.pop()
        upper.append(p)
    hull = lower[:-1] + upper[:-1]
    if len(hull) < 3:
        return None
    area, cen = _shoelace(hull)
    return cen if area > 1e-9 else None


@pytest.mark.parametrize("grid", [None, 0.1])
def test_hull_centroid_matches_reference_on_random_sets(grid):
    g = torch.Generator().manual_seed(0)
    n = 400
    pts = torch.rand(n, 8, 2, generator=g, dtype=torch.float64) * 0.5 - 0.25
    if grid is not None:  # snapping creates many duplicate and collinear points
        pts = torch.round(pts / grid) * grid
    contact = torch.rand(n, 8, generator=g) < 0.7
    fb = torch.full((n, 2), 3.0)
    got = support_hull_centroid(pts.float(), contact, fb)
    for i in range(n):
        sel = [tuple(p) for p, c in zip(pts[i].tolist(), contact[i].tolist()) if c]
        ref = _ref_hull_centroid([(round(x, 9), round(y, 9)) for x, y in sel])
        if not sel:
            exp = (3.0, 3.0)
        elif ref is None:
            exp = tuple(torch.tensor(sel).mean(0).tolist())
        else:
            exp = ref
        torch.testing.assert_close(got[i], torch.tensor(exp, dtype=torch.float32), atol=1e-5, rtol=0)


def test_precomputed_hull_is_reused():
    g = torch.Generator().manual_seed(5)
    pts = torch.rand(64, 8, 2, generator=g)
    c = torch.rand(64, 8, generator=g) < 0.6
    fb = torch.zeros(64, 2)
    probe = torch.rand(64, 2, generator=g)
    hull = support_hull_area_centroid(pts, c)
    cen = support_hull_centroid(pts, c, fb, hull=hull)
    torch.testing.assert_close(cen, support_hull_centroid(pts, c, fb))
    inside = point_in_support_polygon(probe, pts, c, hull=hull)
    assert torch.equal(inside, point_in_support_polygon(probe, pts, c))
    # the hull centroid of a non-degenerate hull lies inside it
    valid = hull[0] > 1e-8
    assert bool(point_in_support_polygon(cen, pts, c, tol=1e-6, hull=hull)[valid].all())


def test_step_functions_do_not_sync():
    n = 32
    f, p, fb = torch.rand(n, 9), torch.rand(n, 9, 3), torch.zeros(n, 3)
    pts, c = torch.rand(n, 8, 2), torch.rand(n, 8) < 0.7
    with forbid_host_sync():
        centre_of_pressure(f, p, fb)
        hull = support_hull_area_centroid(pts, c)
        cen = support_hull_centroid(pts, c, fb[:, :2], hull=hull)
        point_in_support_polygon(cen, pts, c, hull=hull)
        point_in_support_polygon(cen, pts, c)
        capture_point(p[:, 0], p[:, 1])


def test_forbid_host_sync_guard_works():
    with pytest.raises(RuntimeError), forbid_host_sync():
        torch.ones(2).any().item()
    with pytest.raises(RuntimeError), forbid_host_sync():
        if torch.ones(1) > 0:
            pass


def test_support_hull_polygon_walks_the_hull_counter_clockwise():
    pts = torch.tensor(
        [[0.0, 0.0], [1.0, 0.0], [0.5, 0.5], [1.0, 1.0], [0.0, 1.0], [1.0, 0.0], [0.2, 0.1]], dtype=torch.float64
    )
    contact = torch.tensor([True, True, True, True, True, True, False])
    poly = support_hull_polygon(pts, contact)
    assert poly.tolist() == [[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]]  # interior, duplicate, lifted: out
    x, y = poly[:, 0], poly[:, 1]
    assert float((x * y.roll(-1) - x.roll(-1) * y).sum()) / 2 == pytest.approx(1.0)  # positive: counter-clockwise


def test_support_hull_polygon_is_empty_without_area():
    line = torch.tensor([[0.0, 0.0], [0.5, 0.0], [1.0, 0.0]], dtype=torch.float64)
    assert support_hull_polygon(line, torch.ones(3, dtype=torch.bool)).shape == (0, 2)
    square = torch.tensor([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]], dtype=torch.float64)
    assert support_hull_polygon(square, torch.tensor([True, True, False, False])).shape == (0, 2)
