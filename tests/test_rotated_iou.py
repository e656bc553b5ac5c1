"""Rotated-rectangle and 3D-box overlaps (occdata.eval.rotated_iou) against an exact rational reference.

The reference is independent of the implementation's algorithm: the intersection polygon of two rectangles is
the convex hull of the corners of each inside the other and of the crossings of their edges, computed in exact
rational arithmetic (fractions.Fraction of the float corners), its area by the shoelace formula.
"""

from __future__ import annotations

import math
from fractions import Fraction

import numpy as np
import pytest
from tolerance import assert_close

from occdata.eval.rotated_iou import bev_intersection, bev_iou, box3d_iou


def _corners(x, y, l, w, yaw):
    """Counter-clockwise corners as Fractions of the floats math gives."""
    c, s = math.cos(yaw), math.sin(yaw)
    hl, hw = abs(l) / 2, abs(w) / 2
    pts = [(hl, hw), (-hl, hw), (-hl, -hw), (hl, -hw)]
    return [(Fraction(x + c * a - s * b), Fraction(y + s * a + c * b)) for a, b in pts]


def _cross(o, a, b):
    return (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])


def _inside(p, poly):
    """Closed point-in-convex-polygon (counter-clockwise) test."""
    return all(_cross(poly[i], poly[(i + 1) % len(poly)], p) >= 0 for i in range(len(poly)))


def _hull(points):
    pts = sorted(set(points))
    if len(pts) < 3:
        return pts
    lower, upper = [], []
    for p in pts:
        while len(lower) >= 2 and _cross(lower[-2], lower[-1], p) <= 0:
            lower.pop()
        lower.append(p)
    for p in reversed(pts):
        while len(upper) >= 2 and _cross(upper[-2], upper[-1], p) <= 0:
            upper.pop()
        upper.append(p)
    return lower[:-1] + upper[:-1]


def _area(poly):
    n = len(poly)
    return abs(sum(poly[i][0] * poly[(i + 1) % n][1] - poly[(i + 1) % n][0] * poly[i][1] for i in range(n))) / 2


def ref_intersection(r1, r2) -> Fraction:
    if 0 in (r1[2], r1[3], r2[2], r2[3]):
        return Fraction(0)
    p, q = _corners(*r1), _corners(*r2)
    pts = [v for v in p if _inside(v, q)] + [v for v in q if _inside(v, p)]
    for i in range(4):
        a, b = p[i], p[(i + 1) % 4]
        for j in range(4):
            c, d = q[j], q[(j + 1) % 4]
            den = (b[0] - a[0]) * (d[1] - c[1]) - (b[1] - a[1]) * (d[0] - c[0])
            if den == 0:
                continue
            t = ((c[0] - a[0]) * (d[1] - c[1]) - (c[1] - a[1]) * (d[0] - c[0])) / den
            u = ((c[0] - a[0]) * (b[1] - a[1]) - (c[1] - a[1]) * (b[0] - a[0])) / den
            if 0 <= t <= 1 and 0 <= u <= 1:
                pts.append((a[0] + t * (b[0] - a[0]), a[1] + t * (b[1] - a[1])))
    hull = _hull(pts)
    return _area(hull) if len(hull) >= 3 else Fraction(0)


def ref_overlap(r1, r2, criterion=-1, inter=None) -> float:
    inter = ref_intersection(r1, r2) if inter is None else inter
    a1, a2 = abs(Fraction(r1[2]) * Fraction(r1[3])), abs(Fraction(r2[2]) * Fraction(r2[3]))
    den = {-1: a1 + a2 - inter, 0: a1, 1: a2, 2: Fraction(1)}[criterion]
    return float(inter / den) if inter > 0 and den > 0 else 0.0


def _random_rects(rng, n, spread=2.0):
    xy = rng.normal(0.0, spread, size=(n, 2)) + np.array([30.0, -5.0])  # away from the origin, as in a scene
    lw = rng.uniform(0.3, 5.0, size=(n, 2))
    yaw = rng.uniform(-2 * np.pi, 2 * np.pi, size=(n, 1))
    return np.hstack([xy, lw, yaw])


def test_random_rectangles_match_the_exact_reference():
    rng = np.random.default_rng(0)
    a = _random_rects(rng, 14)
    b = _random_rects(rng, 11)
    got = {c: bev_iou(a, b, criterion=c) for c in (-1, 0, 1, 2)}
    overlapping = 0
    for i in range(len(a)):
        for j in range(len(b)):
            inter = ref_intersection(tuple(a[i]), tuple(b[j]))
            for c in (-1, 0, 1, 2):
                want = ref_overlap(tuple(a[i]), tuple(b[j]), c, inter)
                assert got[c][i, j] == pytest.approx(want, rel=1e-9, abs=1e-12), (i, j, c)
            overlapping += got[-1][i, j] > 0
    assert overlapping > 40  # the draw really tests intersections, not only far-apart pairs
    assert got[-1].dtype == np.float64 and got[-1].shape == (14, 11)
    np.testing.assert_array_equal(bev_intersection(a, b), got[2])


def test_near_degenerate_configurations_match_the_reference():
    # nearly parallel edges, shared corners, tiny turns and shifts: where clipping meets rounding
    rng = np.random.default_rng(7)
    base = np.array([12.0, -3.0, 4.0, 1.8, 0.6])
    cases = []
    for eps in (0.0, 1e-12, 1e-9, 1e-6):
        for turn in (0.0, np.pi / 2, np.pi / 4, np.pi):
            b = base.copy()
            b[4] += turn + eps
            cases.append(b)
            s = b.copy()
            s[:2] += eps * rng.normal(size=2)
            cases.append(s)
    corner = base.copy()  # sharing one corner exactly, on the diagonal
    c, s_ = np.cos(base[4]), np.sin(base[4])
    corner[0] += c * 4.0 - s_ * 1.8
    corner[1] += s_ * 4.0 + c * 1.8
    cases.append(corner)
    got = bev_iou(base[None], np.array(cases))[0]
    for g, b in zip(got, cases, strict=True):
        assert g == pytest.approx(ref_overlap(tuple(base), tuple(b)), rel=1e-9, abs=1e-12)
        assert 0.0 <= g <= 1.0 + 1e-12


def test_identical_boxes_have_iou_one():
    rng = np.random.default_rng(1)
    a = _random_rects(rng, 20)
    a[:, 4] = np.linspace(-7.0, 7.0, 20)  # any yaw, beyond one turn
    iou = bev_iou(a, a)
    np.testing.assert_allclose(np.diag(iou), 1.0, rtol=0, atol=1e-12)
    # a box turned by pi is the same rectangle
    turned = a.copy()
    turned[:, 4] += np.pi
    np.testing.assert_allclose(np.diag(bev_iou(a, turned)), 1.0, atol=1e-12)


def test_nested_boxes():
    big = np.array([[10.0, 3.0, 6.0, 4.0, 0.3]])
    small = np.array([[10.2, 3.1, 2.0, 1.0, 1.1]])  # well inside the big one
    assert bev_iou(big, small)[0, 0] == pytest.approx(2.0 / 24.0, rel=1e-12)
    assert bev_iou(small, big, criterion=0)[0, 0] == pytest.approx(1.0, rel=1e-12)  # over the small box
    assert bev_iou(big, small, criterion=1)[0, 0] == pytest.approx(1.0, rel=1e-12)
    assert bev_iou(big, small, criterion=0)[0, 0] == pytest.approx(2.0 / 24.0, rel=1e-12)
    assert bev_intersection(big, small)[0, 0] == pytest.approx(2.0, rel=1e-12)


def test_touching_boxes_have_iou_zero():
    a = np.array([[0.0, 0.0, 2.0, 1.0, 0.0]])
    edge = np.array([[2.0, 0.0, 2.0, 1.0, 0.0], [0.0, 1.0, 2.0, 1.0, 0.0]])  # sharing an edge
    corner = np.array([[2.0, 1.0, 2.0, 1.0, 0.0]])  # sharing a corner
    apart = np.array([[2.5, 0.0, 2.0, 1.0, 0.0]])
    for b in (edge, corner, apart):
        assert np.all(bev_iou(a, b) == 0.0)
        assert np.all(bev_iou(b, a) == 0.0)
    # rotated, touching along the heading: zero up to rounding
    yaw = 0.7
    r = np.array([[5.0, 5.0, 3.0, 1.5, yaw]])
    s = r.copy()
    s[0, :2] += 3.0 * np.array([np.cos(yaw), np.sin(yaw)])
    assert bev_iou(r, s)[0, 0] < 1e-12


def test_parallel_edged_boxes():
    # same yaw, offsets along and across the heading: the overlap is a rectangle (l - |dl|) x (w - |dw|)
    for yaw in (0.0, 0.4, -2.0, np.pi / 2):
        c, s = np.cos(yaw), np.sin(yaw)
        a = np.array([[1.0, 2.0, 4.0, 2.0, yaw]])
        dl, dw = 1.0, 0.5
        b = np.array([[1.0 + c * dl - s * dw, 2.0 + s * dl + c * dw, 4.0, 2.0, yaw]])
        inter = (4.0 - dl) * (2.0 - dw)
        assert bev_iou(a, b)[0, 0] == pytest.approx(inter / (16.0 - inter), rel=1e-12)
    # collinear edges with different lengths
    a = np.array([[0.0, 0.0, 4.0, 2.0, 0.0]])
    b = np.array([[1.0, 0.0, 2.0, 2.0, 0.0]])
    assert bev_iou(a, b)[0, 0] == pytest.approx(0.5, rel=1e-12)


def test_ninety_degree_rotation():
    a = np.array([[0.0, 0.0, 4.0, 2.0, 0.0]])
    b = np.array([[0.0, 0.0, 4.0, 2.0, np.pi / 2]])  # a cross: 2 x 2 in common
    assert bev_iou(a, b)[0, 0] == pytest.approx(4.0 / 12.0, rel=1e-12)
    # a square is unchanged by a quarter turn
    sq = np.array([[3.0, -1.0, 2.0, 2.0, 0.2]])
    turned = sq.copy()
    turned[0, 4] += np.pi / 2
    assert bev_iou(sq, turned)[0, 0] == pytest.approx(1.0, abs=1e-12)
    # 45 degrees: a square and its turned copy share the regular octagon
    b45 = np.array([[3.0, -1.0, 2.0, 2.0, 0.2 + np.pi / 4]])
    octagon = 8 * (np.sqrt(2) - 1)  # area of the octagon inscribed in the 2 x 2 square
    assert bev_iou(sq, b45)[0, 0] == pytest.approx(octagon / (8 - octagon), rel=1e-12)


def test_degenerate_boxes_give_zero_not_nan():
    a = np.array([[0.0, 0.0, 2.0, 1.0, 0.0]])
    degenerate = np.array([[0.0, 0.0, 0.0, 1.0, 0.0], [0.0, 0.0, 2.0, 0.0, 0.3], [0.0, 0.0, 0.0, 0.0, 0.0]])
    for crit in (-1, 0, 1, 2):
        out = bev_iou(degenerate, np.vstack([a, degenerate]), criterion=crit)
        assert np.all(np.isfinite(out)) and np.all(out == 0.0)
    boxes = np.array([[0.0, 0.0, 0.0, 2.0, 1.0, 0.0, 0.0]])  # zero height
    assert box3d_iou(boxes, boxes)[0, 0] == 0.0
    # negative sizes are magnitudes (the devkit's DontCare rows carry -1)
    neg = np.array([[0.0, 0.0, -2.0, -1.0, 0.0]])
    assert bev_iou(a, neg)[0, 0] == pytest.approx(1.0)


def test_empty_inputs_and_bad_shapes():
    a = np.zeros((0, 5))
    b = np.array([[0.0, 0.0, 1.0, 1.0, 0.0]])
    assert bev_iou(a, b).shape == (0, 1)
    assert bev_iou(b, a).shape == (1, 0)
    assert box3d_iou(np.zeros((0, 7)), np.zeros((3, 7))).shape == (0, 3)
    with pytest.raises(ValueError, match=r"\(N, 5\)"):
        bev_iou(np.zeros((2, 4)), b)
    with pytest.raises(ValueError, match="criterion"):
        bev_iou(b, b, criterion=3)
    with pytest.raises(ValueError, match="non-finite"):
        bev_iou(np.array([[np.nan, 0, 1, 1, 0]]), b)


def test_invariant_under_rigid_motions_and_mirrors():
    rng = np.random.default_rng(2)
    a, b = _random_rects(rng, 8, spread=1.0), _random_rects(rng, 9, spread=1.0)
    base = bev_iou(a, b)

    def move(r, theta, t, mirror):
        out = r.copy()
        if mirror:
            out[:, 1] = -out[:, 1]
            out[:, 4] = -out[:, 4]
        c, s = np.cos(theta), np.sin(theta)
        x, y = out[:, 0].copy(), out[:, 1].copy()
        out[:, 0] = c * x - s * y + t[0]
        out[:, 1] = s * x + c * y + t[1]
        out[:, 4] += theta
        return out

    for theta, t, mirror in ((0.9, (5.0, -3.0), False), (-2.5, (-40.0, 12.0), True)):
        np.testing.assert_allclose(bev_iou(move(a, theta, t, mirror), move(b, theta, t, mirror)), base, atol=1e-12)
    np.testing.assert_allclose(bev_iou(b, a), base.T, atol=1e-15)


def test_kitti_camera_rectangles_are_the_mirror():
    """The devkit's x-z rectangle, heading (cos ry, -sin ry), is (x, -z, l, w, ry) here."""
    rng = np.random.default_rng(3)
    for _ in range(30):
        x, z = rng.normal(0, 1.5, 2) + (2.0, 20.0)
        x2, z2 = x + rng.normal(0, 1.0), z + rng.normal(0, 1.0)
        l, w, l2, w2 = rng.uniform(0.5, 4.5, 4)
        ry, ry2 = rng.uniform(-np.pi, np.pi, 2)

        def devkit_corners(cx, cz, ll, ww, r):
            # the port's rbbox_to_corners: (cos r, sin r; -sin r, cos r) applied to (+-l/2, +-w/2)
            pts = [(-ll / 2, -ww / 2), (-ll / 2, ww / 2), (ll / 2, ww / 2), (ll / 2, -ww / 2)]
            return [(cx + math.cos(r) * a + math.sin(r) * b, cz - math.sin(r) * a + math.cos(r) * b) for a, b in pts]

        # area of the devkit's polygons intersected, by the reference on the mirrored (x, -z) plane
        p = devkit_corners(x, z, l, w, ry)
        mirrored = [(u, -v) for u, v in p]
        mine = _corners(x, -z, l, w, ry)
        # metres, up to ~25: the same corners summed in another order
        assert_close(np.array(sorted(mirrored)), np.array(sorted(mine), dtype=np.float64), ulps=64)
        got = bev_iou(np.array([[x, -z, l, w, ry]]), np.array([[x2, -z2, l2, w2, ry2]]))[0, 0]
        assert got == pytest.approx(ref_overlap((x, -z, l, w, ry), (x2, -z2, l2, w2, ry2)), rel=1e-9, abs=1e-12)


def test_box3d_iou_is_bev_intersection_times_height_overlap():
    rng = np.random.default_rng(4)
    r = _random_rects(rng, 10, spread=1.0)
    s = _random_rects(rng, 12, spread=1.0)
    za, ha = rng.uniform(-1, 1, 10), rng.uniform(0.5, 2.5, 10)
    zb, hb = rng.uniform(-1, 1, 12), rng.uniform(0.5, 2.5, 12)
    a = np.column_stack([r[:, :2], za, r[:, 2:4], ha, r[:, 4]])
    b = np.column_stack([s[:, :2], zb, s[:, 2:4], hb, s[:, 4]])
    got = {crit: box3d_iou(a, b, criterion=crit) for crit in (-1, 0, 1, 2)}
    for i in range(10):
        for j in range(12):
            ih = max(0.0, min(za[i] + ha[i] / 2, zb[j] + hb[j] / 2) - max(za[i] - ha[i] / 2, zb[j] - hb[j] / 2))
            inter = float(ref_intersection(tuple(r[i]), tuple(s[j]))) * ih
            for crit in (-1, 0, 1, 2):
                va, vb = r[i, 2] * r[i, 3] * ha[i], s[j, 2] * s[j, 3] * hb[j]
                den = {-1: va + vb - inter, 0: va, 1: vb, 2: 1.0}[crit]
                want = inter / den if inter > 0 else 0.0
                assert got[crit][i, j] == pytest.approx(want, rel=1e-9, abs=1e-12), (i, j, crit)


def test_box3d_simple_cases():
    box = np.array([[20.0, 1.0, 0.8, 4.0, 1.8, 1.6, 0.4]])
    assert box3d_iou(box, box)[0, 0] == pytest.approx(1.0, abs=1e-12)
    up = box.copy()
    up[0, 2] += 1.6  # resting on top: touching faces
    assert box3d_iou(box, up)[0, 0] == 0.0
    half = box.copy()
    half[0, 2] += 0.8  # half the height in common
    assert box3d_iou(box, half)[0, 0] == pytest.approx(1.0 / 3.0, rel=1e-12)
    assert box3d_iou(box, half, criterion=2)[0, 0] == pytest.approx(4.0 * 1.8 * 0.8, rel=1e-12)
    # the vertical overlap uses the geometric centre: [z - h/2, z + h/2]
    tall = np.array([[20.0, 1.0, 0.8, 4.0, 1.8, 3.2, 0.4]])
    assert box3d_iou(box, tall)[0, 0] == pytest.approx(0.5, rel=1e-12)
