"""Compiled inner loops of the ring detector (numba): sampling and eq. 3 over shift grids.

Why compiled. A detection touches a few tens of thousands of image samples (the coarse
search's shifts times the template's points, then a few hundred per edge-fit round): a few
microseconds of arithmetic. As numpy array expressions the same arithmetic is about 2,000
numpy calls per detection, each with microseconds of overhead, more than the arithmetic
itself (the CHANGELOG keeps the measurements). The loops below do the same
arithmetic in one call each, and the stages compose them into whole compiled stages
(``search._full_search``, ``edges.fit_edges``, ``detect._measure``): after the template's
projection a detection is three calls (``benchmarks/bench_detector.py``, "Speed").

Every function here is the one implementation of its formula that the detector runs:
``score``, ``search``, ``edges``, ``metrics``, ``template`` and ``detect`` call them
(``bilinear`` is the detector's one sampling function); ``score.normalized_scores`` stays
as the numpy definition the tests check ``score_grid`` against.

Sampling is exact bilinear interpolation with pixel centres at integer coordinates and the
points clamped into the image (``bilinear``), the convention of the whole detector.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

#: Compiled functions are cached on disk beside this file (numba's ``cache``): the first
#: run of a fresh install compiles them (seconds), every later process loads them.
_JIT = dict(cache=True, nogil=True, error_model="numpy")


@njit(**_JIT)
def _lerp2(image, x0, y0, fx, fy):
    """The bilinear interpolation of ``image`` at pixel (x0, y0) + (fx, fy), the pixel given
    as unsigned integers (``sample_bilinear``, ``score_grid``'s plain stencils): numba tests
    every signed index for a negative one, which cost the plain stencils about 40 % of
    their time (a 3x3 stencil of 96 points per circle 21 -> 11 us, a 5x5 32 -> 21 us,
    bit-identical)."""
    one = np.uint64(1)
    top = image[y0, x0] * (1.0 - fx) + image[y0, x0 + one] * fx
    bottom = image[y0 + one, x0] * (1.0 - fx) + image[y0 + one, x0 + one] * fx
    return top * (1.0 - fy) + bottom * fy


@njit(**_JIT)
def _pixel_split(coordinate, size):
    """A coordinate clamped into an axis of ``size`` pixels (a NaN to pixel 0): its whole
    pixel, unsigned (``_lerp2``), and its fraction."""
    value = min(max(coordinate, 0.0), size - 1.000001)
    if value != value:
        value = 0.0
    whole = math.floor(value)
    return np.uint64(whole), value - whole


@njit(**_JIT)
def sample_bilinear(image, x, y):
    """Exact bilinear sample of ``image[line, sample]`` (at least 2x2) at (x, y), clamped
    into the image; NaN at a NaN coordinate."""
    if not (x == x and y == y):
        return np.nan
    height, width = image.shape
    x0, fx = _pixel_split(x, width)
    y0, fy = _pixel_split(y, height)
    return _lerp2(image, x0, y0, fx, fy)


@njit(**_JIT)
def bilinear_flat(image, x, y):
    """``sample_bilinear`` at every (x[i], y[i]) of two 1-D arrays: (N,)."""
    out = np.empty(x.size)
    for i in range(x.size):
        out[i] = sample_bilinear(image, x[i], y[i])
    return out


def bilinear(image: np.ndarray, x, y) -> np.ndarray:
    """Exact bilinear interpolation of ``image[line, sample]`` at float ``(x, y)`` (any
    matching shapes; the result has their shape). Pixel centres are at integer
    coordinates; points are clamped to the image (of at least 2x2 pixels)."""
    if min(np.shape(image)[:2]) < 2:
        raise ValueError(f"bilinear interpolation needs an image of at least 2x2 pixels, "
                         f"got {np.shape(image)}")
    x = np.asarray(x, dtype=np.float64)
    y = np.asarray(y, dtype=np.float64)
    x, y = np.broadcast_arrays(x, y)
    shape = x.shape
    x, y = x.ravel(), y.ravel()
    window, (x0, y0) = float_window(image, x, y)
    return bilinear_flat(window, x - x0, y - y0).reshape(shape)


def float_window(image: np.ndarray, x: np.ndarray, y: np.ndarray,
                 margin_px: int = 2) -> tuple[np.ndarray, tuple[int, int]]:
    """The part of ``image`` that samples at (x, y) read, as a C-contiguous float64 array,
    and its top-left pixel: what every compiled kernel takes (one compiled version each,
    whatever the frame's type; a copy of a whole frame would cost more than the samples).
    Clamping at the window's border is clamping at the image's: the window reaches the
    image border wherever a point lies beyond it."""
    image = np.asarray(image)
    height, width = image.shape
    if image.dtype == np.float64 and image.flags.c_contiguous and image.size <= 1 << 16:
        return image, (0, 0)
    if x.size == 0:
        return np.zeros((2, 2)), (0, 0)
    x0 = min(max(math.floor(float(x.min())) - margin_px, 0), max(width - 2, 0))
    y0 = min(max(math.floor(float(y.min())) - margin_px, 0), max(height - 2, 0))
    x1 = max(min(math.ceil(float(x.max())) + margin_px, width - 1), x0 + 1)
    y1 = max(min(math.ceil(float(y.max())) + margin_px, height - 1), y0 + 1)
    return np.ascontiguousarray(image[y0:y1 + 1, x0:x1 + 1], dtype=np.float64), (x0, y0)


@njit(**_JIT)
def _consecutive(shifts_x, shifts_y):
    """Whether both axes' shifts are consecutive whole pixels (the pixel-level search)."""
    consecutive = True
    for shifts in (shifts_x, shifts_y):
        for i in range(shifts.size):
            consecutive = consecutive and shifts[i] - shifts[0] == i
    return consecutive


@njit(**_JIT)
def _all_inside(image, points, shifts_x, shifts_y):
    """Whether every point's bilinear footprint stays inside ``image`` at every shift of a
    consecutive grid (then no sample needs clamping)."""
    height, width = image.shape
    for j in range(points.shape[0]):
        x0 = int(math.floor(points[j, 0] + shifts_x[0]))
        y0 = int(math.floor(points[j, 1] + shifts_y[0]))
        if x0 < 0 or y0 < 0 or x0 + shifts_x.size >= width or y0 + shifts_y.size >= height:
            return False
    return True


@njit(**_JIT)
def _weights(x, y):
    """Top-left pixel and the four bilinear weights of a sample at (x, y)."""
    x0, y0 = int(math.floor(x)), int(math.floor(y))
    fx, fy = x - x0, y - y0
    return x0, y0, (1.0 - fx) * (1.0 - fy), fx * (1.0 - fy), (1.0 - fx) * fy, fx * fy


@njit(cache=True, nogil=True, error_model="numpy", fastmath={"contract", "reassoc"})
def _consecutive_sums(image, outer, inner, shifts_x, shifts_y, points_per_circle, sectors,
                      sums):
    """``grid_sums`` on a consecutive grid whose samples all lie inside the image: a point's
    bilinear weights are the same at every shift and a grid row reads four image rows in
    order (vectorized)."""
    rows, cols = shifts_y.size, shifts_x.size
    per_sector = points_per_circle // sectors
    for j in range(outer.shape[0]):
        circle = 0 if j < points_per_circle else 1
        s = (j % points_per_circle) // per_sector
        xa, ya, a00, a01, a10, a11 = _weights(outer[j, 0] + shifts_x[0], outer[j, 1] + shifts_y[0])
        xb, yb, b00, b01, b10, b11 = _weights(inner[j, 0] + shifts_x[0], inner[j, 1] + shifts_y[0])
        step, total, square = sums[s, circle], sums[s, 2], sums[s, 3]
        for row in range(rows):
            ta, ba = image[ya + row, xa:xa + cols + 1], image[ya + row + 1, xa:xa + cols + 1]
            tb, bb = image[yb + row, xb:xb + cols + 1], image[yb + row + 1, xb:xb + cols + 1]
            base = row * cols
            for col in range(cols):
                a = a00 * ta[col] + a01 * ta[col + 1] + a10 * ba[col] + a11 * ba[col + 1]
                b = b00 * tb[col] + b01 * tb[col + 1] + b10 * bb[col] + b11 * bb[col + 1]
                step[base + col] += a - b
                total[base + col] += a + b
                square[base + col] += a * a + b * b


@njit(**_JIT)
def grid_sums(image, outer, inner, shifts_x, shifts_y, points_per_circle, sectors):
    """The sums that eq. 3's normalized scores are made of, at every shift of a grid:
    (sectors, 4, rows * cols), per sector the summed steps ``I(p - δu) - I(p + δu)`` of the
    inner circle's points and of the outer's, the sum of the samples and of their squares
    (sector ``s`` holds the points ``s * K/sectors ... (s+1) * K/sectors - 1`` of both
    circles and both sides; cells in row-major order of (shifts_y, shifts_x)).

    When the shifts are consecutive whole pixels (the pixel-level search) and no sample is
    clamped, ``_consecutive_sums``; else every sample is ``sample_bilinear``'s."""
    rows, cols = shifts_y.size, shifts_x.size
    per_sector = points_per_circle // sectors
    sums = np.zeros((sectors, 4, rows * cols))
    if _consecutive(shifts_x, shifts_y) and _all_inside(image, outer, shifts_x, shifts_y) \
            and _all_inside(image, inner, shifts_x, shifts_y):
        _consecutive_sums(image, outer, inner, shifts_x, shifts_y, points_per_circle, sectors,
                          sums)
        return sums
    for j in range(outer.shape[0]):
        circle = 0 if j < points_per_circle else 1
        s = (j % points_per_circle) // per_sector
        for row in range(rows):
            for col in range(cols):
                a = sample_bilinear(image, outer[j, 0] + shifts_x[col],
                                    outer[j, 1] + shifts_y[row])
                b = sample_bilinear(image, inner[j, 0] + shifts_x[col],
                                    inner[j, 1] + shifts_y[row])
                cell = row * cols + col
                sums[s, circle, cell] += a - b
                sums[s, 2, cell] += a + b
                sums[s, 3, cell] += a * a + b * b
    return sums


@njit(**_JIT)
def score_grid(image, outer, inner, shifts_x, shifts_y, points_per_circle, sectors,
               noise_floor_dn, normalized):
    """Eq. 3 at every shift of a grid: (len(shifts_y), len(shifts_x)).

    ``outer``/``inner`` (2K, 2): the sampling points either side of the edge points, inner
    circle then outer, each in angle order (``score.edge_sample_points``). With
    ``normalized`` the score is ``score.normalized_scores`` (the coherent, sector-normalized
    eq. 3 with the noise floor ``noise_floor_dn``, from ``grid_sums``), else the plain sum
    of squared steps."""
    count = outer.shape[0]
    rows, cols = shifts_y.size, shifts_x.size
    out = np.zeros((rows, cols))
    if not normalized:
        height, width = image.shape
        xi, fx = np.empty((2, cols), np.uint64), np.empty((2, cols))
        yi, fy = np.empty((2, rows), np.uint64), np.empty((2, rows))
        for j in range(count):
            # a grid of shifts is a product of its axes: each sample's clamped whole pixel
            # and fraction (``sample_bilinear``'s) are needed only per axis
            for side in range(2):
                points = outer if side == 0 else inner
                for k in range(cols):                # (a NaN point reads pixel 0)
                    xi[side, k], fx[side, k] = _pixel_split(points[j, 0] + shifts_x[k], width)
                for k in range(rows):
                    yi[side, k], fy[side, k] = _pixel_split(points[j, 1] + shifts_y[k], height)
            for row in range(rows):
                ya, yb, wa, wb = yi[0, row], yi[1, row], fy[0, row], fy[1, row]
                for col in range(cols):
                    xa, xb, ua, ub = xi[0, col], xi[1, col], fx[0, col], fx[1, col]
                    step = _lerp2(image, xa, ya, ua, wa) - _lerp2(image, xb, yb, ub, wb)
                    out[row, col] += step * step
        return out
    sums = grid_sums(image, outer, inner, shifts_x, shifts_y, points_per_circle, sectors)
    samples_per_sector = 4.0 * (points_per_circle // sectors)
    floor_term = 2.0 * count * max(noise_floor_dn, 1e-6) ** 2
    for cell in range(rows * cols):
        inner_sum = outer_sum = between = squares = 0.0
        for s in range(sectors):
            inner_sum += sums[s, 0, cell]
            outer_sum += sums[s, 1, cell]
            between += sums[s, 2, cell] * sums[s, 2, cell]
            squares += sums[s, 3, cell]
        spread = squares - between / samples_per_sector
        out[cell // cols, cell % cols] = (inner_sum ** 2 + outer_sum ** 2) \
            / points_per_circle / (spread + floor_term)
    return out


@njit(**_JIT)
def sector_gain_grid(image, outer, inner, shifts_x, shifts_y, points_per_circle, sectors,
                     noise_floor_dn):
    """``sector_gain_score`` (``metrics.normalized_score``'s illumination model, a gain per
    angular sector) at every shift of a grid: (len(shifts_y), len(shifts_x)).

    ``outer``/``inner`` (2K, 2) as ``score_grid``; sector ``s`` holds the points
    ``s * K/sectors ... (s+1) * K/sectors - 1`` of both circles. Per shift, every sector's
    gain ``g_s² = Σ_sector I² / n - (Σ_sector I / n)² + σ_f²`` (its ``n = 4 K/sectors``
    samples' variance, the noise floor in quadrature) and the score
    ``Σ_circles (Σ_s D_cs / g_s)² / K / 4K``, ``D_cs`` the summed steps
    ``I(p - δu) - I(p + δu)`` of circle ``c``'s points in sector ``s`` (``grid_sums``)."""
    rows, cols = shifts_y.size, shifts_x.size
    sums = grid_sums(image, outer, inner, shifts_x, shifts_y, points_per_circle, sectors)
    n = 4.0 * (points_per_circle // sectors)
    floor2 = max(noise_floor_dn, 1e-6) ** 2
    inner_sum = np.zeros(rows * cols)
    outer_sum = np.zeros(rows * cols)
    for s in range(sectors):
        for cell in range(rows * cols):
            mean = sums[s, 2, cell] / n
            scale = 1.0 / math.sqrt(max(sums[s, 3, cell] / n - mean * mean, 0.0) + floor2)
            inner_sum[cell] += sums[s, 0, cell] * scale
            outer_sum[cell] += sums[s, 1, cell] * scale
    out = np.empty((rows, cols))
    for cell in range(rows * cols):
        out[cell // cols, cell % cols] = (inner_sum[cell] ** 2 + outer_sum[cell] ** 2) \
            / points_per_circle / (4 * points_per_circle)
    return out


@njit(**_JIT)
def sector_divisor(points_per_circle, most):
    """The largest divisor of K that is at most ``most``: ``score.sector_count``, compiled."""
    for d in range(most, 0, -1):
        if points_per_circle % d == 0:
            return d
    return 1


@njit(**_JIT)
def edge_normals(d_pixel_d_point, tangent_m, radial_m):
    """Unit image edge normals (R, K, 2) of projected circles (``template`` module doc):
    perpendicular to the projected tangent ``J t``, signed towards the projected inward
    radial direction ``-J r``. ``d_pixel_d_point`` (R, K, 2, 3), ``tangent_m`` and
    ``radial_m`` (K, 3) rover-frame unit vectors."""
    circles, points = d_pixel_d_point.shape[0], d_pixel_d_point.shape[1]
    out = np.empty((circles, points, 2))
    for r in range(circles):
        for k in range(points):
            tx = ty = ix = iy = 0.0
            for j in range(3):
                tx += d_pixel_d_point[r, k, 0, j] * tangent_m[k, j]
                ty += d_pixel_d_point[r, k, 1, j] * tangent_m[k, j]
                ix -= d_pixel_d_point[r, k, 0, j] * radial_m[k, j]
                iy -= d_pixel_d_point[r, k, 1, j] * radial_m[k, j]
            nx, ny = -ty, tx
            if nx * ix + ny * iy < 0:
                nx, ny = -nx, -ny
            norm = math.sqrt(nx * nx + ny * ny)
            out[r, k, 0] = nx / norm
            out[r, k, 1] = ny / norm
    return out


@njit(**_JIT)
def edge_aspect_ratio(edge_px):
    """Minor/major axis ratio of projected circle edges (R, K, 2), from second moments.

    Each circle is centred on its own mean and scaled by its RMS radius before pooling, so
    the inner and outer edges weigh the same. Equal for predicted and detected edges when
    they have the same shape (the aspect-ratio metric of paper §3.2)."""
    circles, points = edge_px.shape[0], edge_px.shape[1]
    sxx = sxy = syy = 0.0
    for r in range(circles):
        mx = my = 0.0
        for k in range(points):
            mx += edge_px[r, k, 0]
            my += edge_px[r, k, 1]
        mx /= points
        my /= points
        cxx = cxy = cyy = 0.0
        for k in range(points):
            dx, dy = edge_px[r, k, 0] - mx, edge_px[r, k, 1] - my
            cxx += dx * dx
            cxy += dx * dy
            cyy += dy * dy
        scale2 = max((cxx + cyy) / points, 1e-24)
        sxx += cxx / scale2
        sxy += cxy / scale2
        syy += cyy / scale2
    total = circles * points
    a, b, c = sxx / total, sxy / total, syy / total
    half_gap = math.hypot(0.5 * (a - c), b)
    major, minor = 0.5 * (a + c) + half_gap, 0.5 * (a + c) - half_gap
    return math.sqrt(max(minor, 0.0) / max(major, 1e-24))


@njit(**_JIT)
def noise_sigma_dn(image):
    """Robust estimate of the white-noise sigma of an image (DN).

    The median absolute response to the Laplacian-difference kernel of Immerkær (1996),
    ``[[1, -2, 1], [-2, 4, -2], [1, -2, 1]]``, whose noise gain is 6, scaled to a Gaussian
    sigma (×1.4826), on every other line and sample: insensitive to the edges and smooth
    texture of the scene."""
    height, width = image.shape
    rows, cols = (height - 1) // 2, (width - 1) // 2
    if rows < 1 or cols < 1:
        return 0.0
    response = np.empty(rows * cols)
    n = 0
    for y in range(1, height - 1, 2):
        for x in range(1, width - 1, 2):
            value = (image[y - 1, x - 1] + image[y - 1, x + 1] + image[y + 1, x - 1]
                     + image[y + 1, x + 1]
                     - 2.0 * (image[y - 1, x] + image[y + 1, x] + image[y, x - 1]
                              + image[y, x + 1])
                     + 4.0 * image[y, x])
            response[n] = abs(value)
            n += 1
    return 1.4826 * select_kth(response[:n], n // 2) / 6.0


@njit(**_JIT)
def grid_maxima(grid, most, fraction):
    """Rows and columns of the ``most`` highest local maxima of ``grid`` (a point at least
    as high as its eight neighbours, and positive) that reach ``fraction`` of the highest;
    the grid's maximum alone when it has none."""
    rows, cols = grid.shape
    most = max(most, 1)
    best_rows = np.full(most, -1)
    best_cols = np.full(most, -1)
    heights = np.full(most, -np.inf)
    for r in range(rows):
        for c in range(cols):
            value = grid[r, c]
            if not value > 0 or value <= heights[most - 1]:
                continue
            peak = True
            for dr in range(-1, 2):
                for dc in range(-1, 2):
                    rr, cc = r + dr, c + dc
                    if 0 <= rr < rows and 0 <= cc < cols and grid[rr, cc] > value:
                        peak = False
            if peak:                                 # insert, keeping the list sorted
                i = most - 1
                while i > 0 and heights[i - 1] < value:
                    heights[i], best_rows[i], best_cols[i] = heights[i - 1], best_rows[i - 1], \
                        best_cols[i - 1]
                    i -= 1
                heights[i], best_rows[i], best_cols[i] = value, r, c
    if best_rows[0] < 0:
        best = np.argmax(grid)
        return np.array([best // cols]), np.array([best % cols])
    keep = 0
    while keep < most and best_rows[keep] >= 0 and heights[keep] >= fraction * heights[0]:
        keep += 1
    return best_rows[:keep].copy(), best_cols[:keep].copy()


@njit(**_JIT)
def select_kth(work, k):
    """The k-th smallest of ``work`` (1-D, reordered in place): Hoare's quickselect with the
    middle element as pivot (written out: numba's np.partition and np.median take tens of
    seconds to compile, this a fraction of one)."""
    lo, hi = 0, work.size - 1
    while lo < hi:
        pivot = work[(lo + hi) // 2]
        i, j = lo, hi
        while i <= j:
            while work[i] < pivot:
                i += 1
            while work[j] > pivot:
                j -= 1
            if i <= j:
                work[i], work[j] = work[j], work[i]
                i += 1
                j -= 1
        if k <= j:
            hi = j
        elif k >= i:
            lo = i
        else:
            break
    return work[k]


@njit(**_JIT)
def median(values):
    """The median of a 1-D array, as np.median (the mean of the two middle values of an even
    count; NaN for none)."""
    n = values.size
    if n == 0:
        return np.nan
    work = values.astype(np.float64)
    upper = select_kth(work, n // 2)
    if n % 2:
        return upper
    lower = work[0]
    for i in range(n // 2):            # after the selection every value below n//2 is <= it
        lower = max(lower, work[i])
    return 0.5 * (lower + upper)


@njit(**_JIT)
def sector_gain_score(outer_values, inner_values, points_per_circle, sectors, noise_floor_dn):
    """``metrics.normalized_score`` of the samples either side of every edge point (2K,
    inner circle then outer, each in angle order; sector ``s`` holds the points
    ``s * K/sectors ... (s+1) * K/sectors - 1`` of both circles): every step divided by its
    sector's gain ``g_s`` (the RMS deviation of the sector's samples about their mean, the
    noise floor in quadrature), ``Σ_circles (Σ_p d_p / g_s(p))² / K / 4K``."""
    per_sector = points_per_circle // sectors
    gain = np.empty(sectors)
    for s in range(sectors):
        total = 0.0
        for circle in range(2):
            for k in range(s * per_sector, (s + 1) * per_sector):
                j = circle * points_per_circle + k
                total += outer_values[j] + inner_values[j]
        mean = total / (4 * per_sector)
        squares = 0.0
        for circle in range(2):
            for k in range(s * per_sector, (s + 1) * per_sector):
                j = circle * points_per_circle + k
                squares += (outer_values[j] - mean) ** 2 + (inner_values[j] - mean) ** 2
        gain[s] = math.sqrt(squares / (4 * per_sector) + max(noise_floor_dn, 1e-6) ** 2)
    score = 0.0
    for circle in range(2):
        coherent = 0.0
        for k in range(points_per_circle):
            j = circle * points_per_circle + k
            coherent += (outer_values[j] - inner_values[j]) / gain[k // per_sector]
        score += coherent * coherent
    return score / points_per_circle / (4 * points_per_circle)


@njit(**_JIT)
def sector_contrast(values, sectors):
    """``metrics.ring_contrast`` of the zone samples ``values`` (3 zones: window, ring,
    face; 3 fractions; K points in angle order): the zones' medians, and per angular sector
    the ring's median against the face's and the window's, signed by their median over the
    sectors, the smaller of the two divided by the spread (standard deviation) of the
    sector's samples; returns the window, ring and face medians, the median of the
    sectors' ratios (the contrast) and of their steps (DN)."""
    zones, fractions, points = values.shape
    per_sector = points // sectors
    medians = np.empty(zones)
    for z in range(zones):
        medians[z] = median(values[z].ravel())
    sector_medians = np.empty((zones, sectors))
    spread = np.empty(sectors)
    samples = np.empty(fractions * per_sector)
    every = np.empty(zones * fractions * per_sector)
    for s in range(sectors):
        n = 0
        for z in range(zones):
            m = 0
            for f in range(fractions):
                for k in range(s * per_sector, (s + 1) * per_sector):
                    samples[m] = values[z, f, k]
                    every[n] = values[z, f, k]
                    m += 1
                    n += 1
            sector_medians[z, s] = median(samples)
        spread[s] = np.std(every)
    to_face = sector_medians[1] - sector_medians[2]
    to_window = sector_medians[1] - sector_medians[0]
    if median(to_face) < 0:
        to_face = -to_face
    if median(to_window) < 0:
        to_window = -to_window
    step = np.minimum(to_face, to_window)
    ratio = np.zeros(sectors)
    for s in range(sectors):
        if spread[s] > 0:
            ratio[s] = step[s] / spread[s]
    return medians[0], medians[1], medians[2], median(ratio), median(step)


@njit(**_JIT)
def _reflect_101(index, size):
    """OpenCV's BORDER_REFLECT_101 (``gfedcb|abcdefgh|gfedcba``) of an index."""
    if size == 1:
        return 0
    while index < 0 or index >= size:
        index = -index if index < 0 else 2 * size - 2 - index
    return index


@njit(**_JIT)
def _padded(image, reach):
    """``image`` padded by ``reach`` pixels on every side, BORDER_REFLECT_101."""
    height, width = image.shape
    out = np.empty((height + 2 * reach, width + 2 * reach))
    for y in range(height + 2 * reach):
        source_y = _reflect_101(y - reach, height)
        for x in range(width + 2 * reach):
            out[y, x] = image[source_y, _reflect_101(x - reach, width)]
    return out


@njit(**_JIT)
def gaussian_blur(image, taps):
    """``cv2.sepFilter2D(image, -1, taps, taps)`` in float64 (``cv2.GaussianBlur`` with the
    taps of ``cv2.getGaussianKernel``, BORDER_REFLECT_101): the rows filtered, then the
    columns. Compiled because OpenCV's thread pool costs more than the arithmetic on the
    detector's crops (10,000 pixels)."""
    height, width = image.shape
    reach = taps.size // 2
    padded = _padded(image, reach)
    rows = np.zeros((height + 2 * reach, width))
    for y in range(height + 2 * reach):
        for k in range(taps.size):
            tap = taps[k]
            for x in range(width):
                rows[y, x] += tap * padded[y, x + k]
    out = np.zeros((height, width))
    for y in range(height):
        for k in range(taps.size):
            tap = taps[k]
            for x in range(width):
                out[y, x] += tap * rows[y + k, x]
    return out


@njit(**_JIT)
def pyr_down(image):
    """``cv2.pyrDown`` in float64: the 5-tap binomial ``[1, 4, 6, 4, 1] / 16`` along the
    rows and the columns (BORDER_REFLECT_101), every other pixel, ``(size + 1) // 2``."""
    height, width = image.shape
    out_h, out_w = (height + 1) // 2, (width + 1) // 2
    padded = _padded(image, 2)
    rows = np.empty((height + 4, out_w))
    for y in range(height + 4):
        for x in range(out_w):
            rows[y, x] = padded[y, 2 * x] + 4.0 * padded[y, 2 * x + 1] + \
                6.0 * padded[y, 2 * x + 2] + 4.0 * padded[y, 2 * x + 3] + padded[y, 2 * x + 4]
    out = np.empty((out_h, out_w))
    for y in range(out_h):
        for x in range(out_w):
            out[y, x] = (rows[2 * y, x] + 4.0 * rows[2 * y + 1, x] + 6.0 * rows[2 * y + 2, x]
                         + 4.0 * rows[2 * y + 3, x] + rows[2 * y + 4, x]) / 256.0
    return out


def direct_window(image: np.ndarray) -> bool:
    """``image`` is what the compiled kernels read as it is (``float_window`` would return
    it unchanged): C-contiguous float64 of at most 65,536 pixels, e.g. the detection's
    window of the frame (``detect.detect_ring``)."""
    return image.dtype == np.float64 and image.flags.c_contiguous and image.size <= 1 << 16


@njit(**_JIT)
def edge_score(image, edge_px, inward, edge_offset_px, points_per_circle, sectors,
               noise_floor_dn):
    """``sector_gain_score`` of the samples ``p ∓ δu`` either side of every edge point
    ``p`` (``edge_px``, ``inward`` (2K, 2), ``score.edge_sample_points``), sampled with
    ``sample_bilinear``: ``metrics.normalized_score`` in one call."""
    count = edge_px.shape[0]
    outer = np.empty(count)
    inner = np.empty(count)
    for i in range(count):
        sx, sy = edge_offset_px * inward[i, 0], edge_offset_px * inward[i, 1]
        outer[i] = sample_bilinear(image, edge_px[i, 0] - sx, edge_px[i, 1] - sy)
        inner[i] = sample_bilinear(image, edge_px[i, 0] + sx, edge_px[i, 1] + sy)
    return sector_gain_score(outer, inner, points_per_circle, sectors, noise_floor_dn)


@njit(**_JIT)
def contrast_samples(image, centre, edge_px, fractions, beyond):
    """The zone samples of ``metrics.ring_contrast`` (3 zones, 3 fractions, K points): the
    window ``c + f (p_in - c)``, the ring ``p_in + f (p_out - p_in)`` and the face
    ``p_out + b (p_out - p_in)``, with ``sample_bilinear``."""
    points = edge_px.shape[1]
    values = np.empty((3, fractions.size, points))
    for f in range(fractions.size):
        for k in range(points):
            ix, iy = edge_px[0, k, 0], edge_px[0, k, 1]
            ox, oy = edge_px[1, k, 0], edge_px[1, k, 1]
            values[0, f, k] = sample_bilinear(image, centre[0] + fractions[f] * (ix - centre[0]),
                                              centre[1] + fractions[f] * (iy - centre[1]))
            values[1, f, k] = sample_bilinear(image, ix + fractions[f] * (ox - ix),
                                              iy + fractions[f] * (oy - iy))
            values[2, f, k] = sample_bilinear(image, ox + beyond[f] * (ox - ix),
                                              oy + beyond[f] * (oy - iy))
    return values


@njit(**_JIT)
def box_bounds(image, edge_px, margin_px):
    """The box ``floor(min - margin) .. ceil(max + margin)`` of the points (N, 2), clipped
    into the image: x0, y0, x1, y1 (inclusive)."""
    height, width = image.shape
    x_min, y_min = edge_px[0, 0], edge_px[0, 1]
    x_max, y_max = x_min, y_min
    for i in range(1, edge_px.shape[0]):
        x_min, x_max = min(x_min, edge_px[i, 0]), max(x_max, edge_px[i, 0])
        y_min, y_max = min(y_min, edge_px[i, 1]), max(y_max, edge_px[i, 1])
    x0 = max(int(math.floor(x_min - margin_px)), 0)
    y0 = max(int(math.floor(y_min - margin_px)), 0)
    x1 = min(int(math.ceil(x_max + margin_px)), width - 1)
    y1 = min(int(math.ceil(y_max + margin_px)), height - 1)
    return x0, y0, x1, y1


@njit(**_JIT)
def box_noise_sigma_dn(image, edge_px, margin_px):
    """``noise_sigma_dn`` of the box of the points (N, 2) grown by ``margin_px``
    (``box_bounds``): the noise of a detection's ring (0 for a box under 3
    pixels a side)."""
    x0, y0, x1, y1 = box_bounds(image, edge_px, margin_px)
    if y1 - y0 + 1 < 3 or x1 - x0 + 1 < 3:
        return 0.0
    return noise_sigma_dn(image[y0:y1 + 1, x0:x1 + 1])


@njit(**_JIT)
def box_count_at_least(image, edge_px, level):
    """Pixels at ``level`` or above in the box ``floor(min) .. ceil(max)`` of the points
    (N, 2), clipped into the image."""
    x0, y0, x1, y1 = box_bounds(image, edge_px, 0.0)
    count = 0
    for y in range(y0, y1 + 1):
        for x in range(x0, x1 + 1):
            if image[y, x] >= level:
                count += 1
    return count


def warm_up() -> None:
    """Compile this module's kernels (or load them from numba's cache) with the types a
    detection passes. Each stage's module warms its own compiled functions beside them;
    ``epec_ground.fiducial.warm_up`` runs them all (``make`` once after installing, so that
    the first ``epec-correct`` does not spend its first half-minute compiling)."""
    image = np.zeros((24, 24))
    points = np.full((4, 2), 10.0)
    grid = np.arange(2.0)
    bilinear_flat(image, grid, grid)
    score_grid(image, points, points, grid, grid, 2, 2, 1.0, True)
    sector_gain_grid(image, points, points, grid, grid, 2, 2, 1.0)
    grid_maxima(image, 4, 0.8)
    noise_sigma_dn(image)
    median(grid)
    sector_gain_score(np.ones(4), np.zeros(4), 2, 1, 1.0)
    sector_contrast(np.ones((3, 3, 4)), 2)
    edge_score(image, points, points, 0.75, 2, 1, 1.0)
    contrast_samples(image, grid, np.full((2, 4, 2), 10.0), np.ones(3), np.ones(3))
    box_noise_sigma_dn(image, points, 6.0)
    box_count_at_least(image, points, 4095.0)
    edge_aspect_ratio(np.zeros((2, 4, 2)))
    edge_normals(np.zeros((2, 4, 2, 3)), np.zeros((4, 3)), np.zeros((4, 3)))
    taps = np.ones(3) / 3.0
    taps.flags.writeable = False          # as search._gaussian_taps gives them
    gaussian_blur(image, taps)
    pyr_down(image)
