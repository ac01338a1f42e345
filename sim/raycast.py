"""Per-column ray casting of the scene's solids into a level pinhole image (numba).

For a level camera every image column is a vertical plane through the camera centre. One ray per
column, in the ground plane, is intersected exactly with each candidate solid's outline (prism
edges, cylinder and canopy circles); each hit covers one interval of rows per part (wall, roof,
canopy silhouette from the tangent lines to the ellipse in that plane). Hits are painted far to
near, which gives exact occlusion between solids of these shapes. Ray parameter ``t`` is the
forward depth [m] (the ray direction has unit forward component).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

MAX_HITS = 96
KIND_FACADE, KIND_CAR_BODY, KIND_CAR_CABIN, KIND_PLAIN = 0, 1, 2, 3
HIT_PRISM, HIT_CYL, HIT_ELL = 0, 1, 2


@njit(cache=True, inline="always")
def _hash01(a, b, c):
    """Deterministic pseudo-random number in [0, 1) from three integers."""
    h = (a * 374761393 + b * 668265263 + c * 2147483647) & 0xFFFFFFFF
    h = ((h ^ (h >> 13)) * 1274126177) & 0xFFFFFFFF
    h = h ^ (h >> 16)
    return (h & 0xFFFFFF) / 16777216.0


@njit(cache=True)
def _facade(kind, colour, sw, z, z1, pid):
    """Wall colour (r, g, b) at distance ``sw`` along the wall and height ``z`` [m]."""
    n = 0.94 + 0.12 * _hash01(int(sw * 12.0), int(z * 12.0), pid)
    r, g, b = colour[0] * n, colour[1] * n, colour[2] * n
    if kind == KIND_FACADE:
        fz = z / 3.1 - math.floor(z / 3.1)
        fs = sw / 2.6 - math.floor(sw / 2.6)
        if z < 3.1:
            win = 0.08 < fs < 0.92 and 0.12 < fz < 0.85
        else:
            win = 0.28 < fs < 0.72 and 0.3 < fz < 0.78 and z < z1 - 0.8
        if win:
            lit = 0.7 + 0.6 * _hash01(int(sw / 2.6), int(z / 3.1), pid + 17)
            r, g, b = 55.0 * lit, 65.0 * lit, 80.0 * lit
        elif 0.0 < fz < 0.05:  # floor line / cornice
            r, g, b = r * 0.8, g * 0.8, b * 0.8
    elif kind == KIND_CAR_BODY:
        if z < 0.33:
            r, g, b = 28.0, 28.0, 30.0
        elif z > 0.85:
            r, g, b = r * 1.1, g * 1.1, b * 1.1
    elif kind == KIND_CAR_CABIN:
        if z > 1.02 and z < 1.4:
            r, g, b = 45.0, 50.0, 60.0
    return r, g, b


@njit(cache=True)
def _put(img, depth, ids, row, col, r, g, b, t, oid, mix, hr, hg, hb):
    img[row, col, 0] = r + (hr - r) * mix
    img[row, col, 1] = g + (hg - g) * mix
    img[row, col, 2] = b + (hb - b) * mix
    depth[row, col] = t
    ids[row, col] = oid


@njit(cache=True)
def _ellipse_slopes(tc, A, zc, B, h):
    """Slopes m of the two lines z - h = m t through the camera tangent to the ellipse
    ((t - tc)/A)^2 + ((z - zc)/B)^2 = 1. Returns (m_low, m_high, ok)."""
    d = h - zc
    K = tc * tc / (A * A) + d * d / (B * B) - 1.0
    if K <= 0.0:
        return -10.0, 10.0, False
    qa = d * d / B ** 4 - K / (B * B)
    qb = -2.0 * tc * d / (A * A * B * B)
    qc = tc * tc / A ** 4 - K / (A * A)
    disc = qb * qb - 4.0 * qa * qc
    if disc < 0.0 or abs(qa) < 1e-12:
        return -10.0, 10.0, False
    sq = math.sqrt(disc)
    m1 = (-qb - sq) / (2.0 * qa)
    m2 = (-qb + sq) / (2.0 * qa)
    return min(m1, m2), max(m1, m2), True


@njit(cache=True, inline="always")
def _prism_hit(verts, st, cnt, ox, oy, dx, dy):
    """The ray (ox, oy) + t (dx, dy) against the outline ``verts[st:st + cnt]``: (t_in, t_out, edge, s),
    the nearest and farthest crossings in front (t > 0.05), the edge index of the nearest and the position
    along it (0..1); edge -1 when the ray misses."""
    t_min, t_max, k_min, s_min = 1e30, -1e30, -1, 0.0
    for k in range(cnt):
        x1, y1 = verts[st + k, 0], verts[st + k, 1]
        k2 = st + (k + 1) % cnt
        ex, ey = verts[k2, 0] - x1, verts[k2, 1] - y1
        det = -dx * ey + dy * ex
        if abs(det) < 1e-12:
            continue
        wx, wy = x1 - ox, y1 - oy
        t = (-wx * ey + wy * ex) / det
        sp = (dx * wy - dy * wx) / det
        if sp < 0.0 or sp > 1.0 or t <= 0.05:
            continue
        if t < t_min:
            t_min, k_min, s_min = t, st + k, sp
        if t > t_max:
            t_max = t
    return t_min, t_max, k_min, s_min


@njit(cache=True, inline="always")
def _circle_hit(ox, oy, dx, dy, x, y, r):
    """The ray (ox, oy) + t (dx, dy) against the circle of centre (x, y) and radius ``r``: (t1, t2, hit),
    hit when it crosses it and its entry lies in front (t1 > 0.05)."""
    fxo, fyo = ox - x, oy - y
    qa = dx * dx + dy * dy
    qb = 2.0 * (dx * fxo + dy * fyo)
    qc = fxo * fxo + fyo * fyo - r ** 2
    disc = qb * qb - 4 * qa * qc
    if disc <= 0.0:
        return 0.0, 0.0, False
    sq = math.sqrt(disc)
    t1, t2 = (-qb - sq) / (2 * qa), (-qb + sq) / (2 * qa)
    return t1, t2, t1 > 0.05


@njit(cache=True, inline="always")
def _far_to_near(tin, order, n):
    """``order[:n]``: the hits by entry depth, farthest first (insertion sort)."""
    for i in range(n):
        order[i] = i
    for i in range(1, n):
        key = order[i]
        j = i - 1
        while j >= 0 and tin[order[j]] < tin[key]:
            order[j + 1] = order[j]
            j -= 1
        order[j + 1] = key


@njit(cache=True, inline="always")
def _rows(a, b, H):
    """The image rows from ``ceil(a)`` to ``floor(b)`` inside 0 .. H - 1."""
    return range(max(0, int(math.ceil(a))), min(H - 1, int(math.floor(b))) + 1)


@njit(cache=True, inline="always")
def _paint_prism(img, depth, ids, u, cam, prisms, light, sun_xy, p, t_in, t_out, k, s_along, dx, dy, mix):
    """Prism ``p`` hit at forward depths t_in .. t_out through edge ``k`` (at ``s_along`` of it): its roof
    (seen from above when it is lower than the camera) and its wall, into column ``u``. ``sun_xy``: the sun
    vector's horizontal length and unit direction (length, x, y)."""
    ox, oy, _yaw, h, _fx, fy, _cx, cy = cam
    verts, start, count, z0, z1, colour, roof, kind, pid, _ranges = prisms
    sun, haze, _haze_m = light
    H = img.shape[0]
    sun_h, sxh, syh = sun_xy
    za, zb = z0[p], z1[p]
    pk = kind[p]
    if zb < h and t_out > t_in:
        for row in _rows(cy + fy * (h - zb) / t_out, cy + fy * (h - zb) / t_in, H):
            tr = fy * (h - zb) / max(row - cy, 1e-6)
            wx, wy = ox + tr * dx, oy + tr * dy
            nz = 0.9 + 0.2 * _hash01(int(wx * 8.0), int(wy * 8.0), p)
            sh = 0.75 + 0.25 * sun[2]
            rr, gg, bb = roof[p, 0] * nz * sh, roof[p, 1] * nz * sh, roof[p, 2] * nz * sh
            if pk == KIND_CAR_CABIN:
                rr, gg, bb = 50.0, 55.0, 65.0
            _put(img, depth, ids, row, u, rr, gg, bb, tr, pid[p], mix, haze[0], haze[1], haze[2])
    st, cnt = start[p], count[p]
    k2 = st + (k - st + 1) % cnt
    ex, ey = verts[k2, 0] - verts[k, 0], verts[k2, 1] - verts[k, 1]
    el = math.sqrt(ex * ex + ey * ey) + 1e-9
    lam = 0.55 + 0.45 * max(0.0, (ey * sxh - ex * syh) / el) * sun_h
    sw = s_along * el
    for row in _rows(cy - fy * (zb - h) / t_in, cy - fy * (za - h) / t_in, H):
        z = h - (row - cy) * t_in / fy
        rr, gg, bb = _facade(pk, colour[p], sw, z, zb, p)
        _put(img, depth, ids, row, u, rr * lam, gg * lam, bb * lam, t_in, pid[p], mix, haze[0], haze[1], haze[2])


@njit(cache=True, inline="always")
def _paint_cylinder(img, depth, ids, u, cam, cylinders, light, sun_xy, q, t_in, dx, dy, mix):
    """Cylinder ``q`` (a trunk or a pole) entered at forward depth ``t_in``, into column ``u``."""
    ox, oy, _yaw, h, _fx, fy, _cx, cy = cam
    cyl, cyl_col, cid, _ranges = cylinders
    _sun, haze, _haze_m = light
    sun_h, sxh, syh = sun_xy
    px_, py_ = ox + t_in * dx - cyl[q, 0], oy + t_in * dy - cyl[q, 1]
    lam = 0.5 + 0.5 * max(0.0, (px_ * sxh + py_ * syh) / cyl[q, 2]) * sun_h
    for row in _rows(cy - fy * (cyl[q, 4] - h) / t_in, cy - fy * (cyl[q, 3] - h) / t_in, img.shape[0]):
        z = h - (row - cy) * t_in / fy
        nz = 0.85 + 0.3 * _hash01(int(z * 10.0), q, 3)
        _put(img, depth, ids, row, u, cyl_col[q, 0] * lam * nz, cyl_col[q, 1] * lam * nz,
             cyl_col[q, 2] * lam * nz, t_in, cid[q], mix, haze[0], haze[1], haze[2])


@njit(cache=True, inline="always")
def _paint_canopy(img, depth, ids, u, cam, canopies, light, q, t_in, t_out, dnorm, mix):
    """Canopy ``q`` (an ellipsoid) crossed between forward depths t_in .. t_out, into column ``u``: its
    silhouette in the column's plane between the two lines from the camera tangent to it."""
    _ox, _oy, _yaw, h, _fx, fy, _cx, cy = cam
    ell, ell_col, eid, _ranges = canopies
    _sun, haze, _haze_m = light
    tc = 0.5 * (t_in + t_out)
    half = 0.5 * (t_out - t_in)
    rxy, rz = ell[q, 3], ell[q, 4]
    # Chord half-length in t units is `half`; the cross-section's vertical semi-axis follows
    # from the circle: b/r = sqrt(1 - (half * dnorm / r)^2).
    frac = min(1.0, half * dnorm / rxy)
    m_lo, m_hi, ok = _ellipse_slopes(tc, half, ell[q, 2], rz * frac, h)
    if not ok:
        return
    for row in _rows(cy - fy * m_hi, cy - fy * m_lo, img.shape[0]):
        m = (cy - row) / fy
        sh = 0.55 + 0.45 * (m - m_lo) / max(m_hi - m_lo, 1e-9)
        nz = 0.7 + 0.6 * _hash01(u + 7 * row, row * 3 + q, q)
        f = sh * nz
        _put(img, depth, ids, row, u, ell_col[q, 0] * f, ell_col[q, 1] * f, ell_col[q, 2] * f,
             t_in, eid[q], mix, haze[0], haze[1], haze[2])


@njit(cache=True, inline="always")
def _collect_hits(u, ox, oy, dx, dy, prisms, cylinders, canopies, tin, tout, htype, hidx, hk, hs):
    """The solids the ray of column ``u`` ((ox, oy) + t (dx, dy)) crosses, those whose column range holds
    ``u``, into the hit arrays (entry and exit depth, type, index, edge, position along it); their count
    (at most ``MAX_HITS``)."""
    verts, start, count, prange_u = prisms[0], prisms[1], prisms[2], prisms[9]
    n = 0
    for p in range(start.shape[0]):
        if u < prange_u[p, 0] or u > prange_u[p, 1]:
            continue
        t_min, t_max, k_min, s_min = _prism_hit(verts, start[p], count[p], ox, oy, dx, dy)
        if k_min >= 0 and n < MAX_HITS:
            tin[n], tout[n], htype[n], hidx[n], hk[n], hs[n] = t_min, t_max, HIT_PRISM, p, k_min, s_min
            n += 1
    n = _circle_hits(u, ox, oy, dx, dy, cylinders[0], 2, cylinders[3], HIT_CYL, n, tin, tout, htype, hidx, hk, hs)
    return _circle_hits(u, ox, oy, dx, dy, canopies[0], 3, canopies[3], HIT_ELL, n, tin, tout, htype, hidx, hk, hs)


@njit(cache=True, inline="always")
def _circle_hits(u, ox, oy, dx, dy, circles, r_col, ranges, kind, n, tin, tout, htype, hidx, hk, hs):
    """:func:`_collect_hits` for solids whose outline is a circle (centre in columns 0, 1 of ``circles``,
    radius in column ``r_col``), recorded as hits of type ``kind`` after the first ``n``; the new count."""
    for q in range(circles.shape[0]):
        if u < ranges[q, 0] or u > ranges[q, 1]:
            continue
        t1, t2, hit = _circle_hit(ox, oy, dx, dy, circles[q, 0], circles[q, 1], circles[q, r_col])
        if hit and n < MAX_HITS:
            tin[n], tout[n], htype[n], hidx[n], hk[n], hs[n] = t1, t2, kind, q, 0, 0.0
            n += 1
    return n


@njit(cache=True, parallel=True)
def render_columns(img, depth, ids, cam, prisms, cylinders, canopies, light):
    """Paint solids into ``img`` [H, W, 3] float32 (pre-filled with sky and ground).

    ``depth`` [H, W] (forward depth, m) and ``ids`` [H, W] (object id, -1 for none) are updated where a
    solid is drawn. ``cam`` = (x, y [m], yaw [rad], height [m], fx, fy, cx, cy [px]) of the level camera.
    ``prisms`` = (verts [V, 2], start [P], count [P], z0 [P], z1 [P], colour [P, 3], roof colour [P, 3],
    kind [P], id [P], column range [P, 2]): prism i is ``verts[start[i]:start[i]+count[i]]``
    (counter-clockwise) from z0 to z1 [m]. ``cylinders`` = (cyl [C, 5] = x, y, r, z0, z1; colour [C, 3],
    id [C], column range [C, 2]); ``canopies`` = (ell [E, 5] = x, y, z centre, r across, r up; colour
    [E, 3], id [E], column range [E, 2]). A column range is the (conservative) columns a solid can cover,
    so columns skip the others. ``light`` = (sun [3], the unit vector towards the sun; haze RGB [3]; haze
    distance scale [m]). Columns are independent and run in parallel (numba threads).
    """
    ox, oy, yaw, _h, fx, _fy, cx, _cy = cam
    sun, haze_m = light[0], light[2]
    # The sun's horizontal length and direction, once per render (the walls' and poles' shading).
    sun_h = math.sqrt(sun[0] * sun[0] + sun[1] * sun[1]) + 1e-9
    sun_xy = (sun_h, sun[0] / sun_h, sun[1] / sun_h)
    W = img.shape[1]
    c, s = math.cos(yaw), math.sin(yaw)
    TIN = np.empty((W, MAX_HITS))
    TOUT = np.empty((W, MAX_HITS))
    HTYPE = np.empty((W, MAX_HITS), np.int64)
    HIDX = np.empty((W, MAX_HITS), np.int64)
    HK = np.empty((W, MAX_HITS), np.int64)
    HS = np.empty((W, MAX_HITS))
    ORDER = np.empty((W, MAX_HITS), np.int64)
    for u in prange(W):
        tin, tout, htype, hidx, hk, hs, order = TIN[u], TOUT[u], HTYPE[u], HIDX[u], HK[u], HS[u], ORDER[u]
        a = -(u - cx) / fx  # left component per unit forward
        dx = c - a * s
        dy = s + a * c
        dnorm = math.sqrt(dx * dx + dy * dy)
        n = _collect_hits(u, ox, oy, dx, dy, prisms, cylinders, canopies, tin, tout, htype, hidx, hk, hs)
        if n == 0:
            continue
        _far_to_near(tin, order, n)
        for oi in range(n):
            i = order[oi]
            mix = 1.0 - math.exp(-tin[i] * dnorm / haze_m)
            if htype[i] == HIT_PRISM:
                _paint_prism(img, depth, ids, u, cam, prisms, light, sun_xy, hidx[i], tin[i], tout[i], hk[i], hs[i],
                             dx, dy, mix)
            elif htype[i] == HIT_CYL:
                _paint_cylinder(img, depth, ids, u, cam, cylinders, light, sun_xy, hidx[i], tin[i], dx, dy, mix)
            else:
                _paint_canopy(img, depth, ids, u, cam, canopies, light, hidx[i], tin[i], tout[i], dnorm, mix)
