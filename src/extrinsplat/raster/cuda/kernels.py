"""numba.cuda kernels of the GPU rasterizer, the device twins of the CPU kernels.

numba.cuda kernels of the GPU rasterizer: the device twins of projection.py, binning.py and
composite.py, plus the scans, sorts and merges that the CPU code does with NumPy.

The arithmetic is the CPU kernels', operation for operation: projection in float64 (stored as
float32), compositing in float32 with the same polynomial exp, the same alpha / stop rules and
the same exact ellipse-strip binning, so results agree to float rounding. Sorting and binning
are deterministic: the depth order and every tile list are those of the CPU path, entry for
entry (stable chunked counting sorts, one thread per chunk, instead of atomics).

Kernels take device arrays; the host side (launch sizes, buffers) is in launch.py.
"""

from __future__ import annotations

import math

import numpy as np
from numba import cuda
from numba.core import config

from extrinsplat.raster import _math
from extrinsplat.raster._math import F32, HALF, LOG2E, ONE, ZERO
from extrinsplat.raster.projection import RADIUS_MAX

INF = math.inf

# The scalar arithmetic shared with the CPU kernels (raster/_math.py), compiled for the device.
_sh_channel = cuda.jit(device=True, inline=True)(_math.sh_to_rgb)
_cov3d = cuda.jit(device=True, inline=True)(_math.cov3d)
_cov2d = cuda.jit(device=True, inline=True)(_math.cov2d)
_conic = cuda.jit(device=True, inline=True)(_math.conic)
_footprint_radii = cuda.jit(device=True, inline=True)(_math.footprint_radii)
_r2_margin = cuda.jit(device=True, inline=True)(_math.r2_margin)
_exp2_fraction = cuda.jit(device=True, inline=True)(_math.exp2_fraction)
_alpha_exact = cuda.jit(device=True, inline=True)(_math.alpha_exact)

RENDER_BATCH = 256  # Gaussians per shared-memory batch in the render kernel (one per thread)
CONTRIB_BATCH = 64  # Gaussians per batch in the contributions kernel
SLOT_CAP = 128  # (level, label) slots accumulated in shared memory at once (more: the batch reruns)
# Threads of the single-block scan of chunk sums (8 on the simulator, which runs every thread
# of a block as a Python thread; the algorithm is the same for any power of two).
SCAN_BLOCK = 8 if config.ENABLE_CUDASIM else 1024


# -- shared helpers ---------------------------------------------------------------------------


@cuda.jit(cache=True)
def fill(a, value):
    """a[:] = value (a 1D)."""
    i = cuda.grid(1)
    if i < a.shape[0]:
        a[i] = value


@cuda.jit(cache=True)
def chunk_sums(a, n_chunks, sums):
    """sums[c] = sum of chunk c of a (n_chunks contiguous chunks)."""
    c = cuda.grid(1)
    if c >= n_chunks:
        return
    n = a.shape[0]
    s = 0
    for i in range(c * n // n_chunks, (c + 1) * n // n_chunks):
        s += a[i]
    sums[c] = s


@cuda.jit(cache=True)
def scan_sums(sums, n_chunks):
    """In place: sums[:n_chunks + 1] = exclusive prefix sums of sums[:n_chunks] (sums[n_chunks] = total).

    One block of SCAN_BLOCK threads: serial runs, then a shared-memory scan.
    """
    part = cuda.shared.array(SCAN_BLOCK, np.int64)
    tid = cuda.threadIdx.x
    lo, hi = tid * n_chunks // SCAN_BLOCK, (tid + 1) * n_chunks // SCAN_BLOCK
    s = 0
    for i in range(lo, hi):
        s += sums[i]
    part[tid] = s
    cuda.syncthreads()
    step = 1
    while step < SCAN_BLOCK:  # Hillis-Steele inclusive scan of the partial sums
        v = part[tid - step] if tid >= step else 0
        cuda.syncthreads()
        part[tid] += v
        cuda.syncthreads()
        step *= 2
    run = part[tid] - s  # exclusive prefix of this thread's run
    for i in range(lo, hi):
        v = sums[i]
        sums[i] = run
        run += v
    if tid == SCAN_BLOCK - 1:
        sums[n_chunks] = part[tid]


@cuda.jit(cache=True)
def chunk_scan(a, n_chunks, offsets, out):
    """out[:n + 1] = exclusive prefix sums of a (n,), chunk c starting from offsets[c]."""
    c = cuda.grid(1)
    if c >= n_chunks:
        return
    n = a.shape[0]
    run = offsets[c]
    for i in range(c * n // n_chunks, (c + 1) * n // n_chunks):
        out[i] = run
        run += a[i]
    if c == n_chunks - 1:
        out[n] = run


# -- projection -------------------------------------------------------------------------------


@cuda.jit(device=True, inline=True)
def _ellipse_shape(conics, g, r2, ellipse):
    """The alpha >= alpha_min ellipse of one Gaussian, on the device.

    As projection._footprints: ellipse[g] = (r2, half-height, dx of the top point, 1 / c)
    of the float32 conic; returns the half-width and half-height (inf when degenerate).
    """
    a, b, c = float(conics[g, 0]), float(conics[g, 1]), float(conics[g, 2])
    det = a * c - b * b
    ellipse[g, 0] = r2
    if det > 0.0 and a > 0.0 and c > 0.0:
        x_ext, y_ext = math.sqrt(r2 * c / det), math.sqrt(r2 * a / det)
        ellipse[g, 1], ellipse[g, 2], ellipse[g, 3] = y_ext, -b * y_ext / a, 1.0 / c
        return x_ext + 1e-3, y_ext + 1e-3
    ellipse[g, 1], ellipse[g, 2], ellipse[g, 3] = INF, 0.0, 0.0
    return INF, INF


@cuda.jit(cache=True)
def project(
    means, quats, scales, opacities, sh, degree, viewmat, campos, cam, width, height, gsplat_rules,
    depths, means2d, conics, radii, tile_rects, ellipse, colors,
):  # fmt: skip
    """projection._project_kernel, one thread per Gaussian.

    cam (10,) float64 = (fx, fy, cx, cy, near, far, eps2d, extent_sigma, eig_floor, alpha_min).
    """
    g = cuda.grid(1)
    if g >= means.shape[0]:
        return
    fx, fy, cx, cy = cam[0], cam[1], cam[2], cam[3]
    near, far, eps2d, extent_sigma, eig_floor, alpha_min = cam[4], cam[5], cam[6], cam[7], cam[8], cam[9]
    grid_x = (width + 15) // 16
    grid_y = (height + 15) // 16
    tan_x = 0.5 * width / fx
    tan_y = 0.5 * height / fy
    if gsplat_rules:
        lim_x_pos, lim_x_neg = (width - cx) / fx + 0.3 * tan_x, cx / fx + 0.3 * tan_x
        lim_y_pos, lim_y_neg = (height - cy) / fy + 0.3 * tan_y, cy / fy + 0.3 * tan_y
    else:
        lim_x_pos = lim_x_neg = 1.3 * tan_x
        lim_y_pos = lim_y_neg = 1.3 * tan_y
    radii[g, 0] = 0
    radii[g, 1] = 0
    px, py, pz = float(means[g, 0]), float(means[g, 1]), float(means[g, 2])
    tx = viewmat[0, 0] * px + viewmat[0, 1] * py + viewmat[0, 2] * pz + viewmat[0, 3]
    ty = viewmat[1, 0] * px + viewmat[1, 1] * py + viewmat[1, 2] * pz + viewmat[1, 3]
    tz = viewmat[2, 0] * px + viewmat[2, 1] * py + viewmat[2, 2] * pz + viewmat[2, 3]
    depths[g] = tz
    if not (tz > near and tz < far):
        return
    inv_z = 1.0 / tz
    u = fx * tx * inv_z + cx
    v = fy * ty * inv_z + cy
    means2d[g, 0] = u
    means2d[g, 1] = v
    jx = min(lim_x_pos, max(-lim_x_neg, tx * inv_z)) * tz
    jy = min(lim_y_pos, max(-lim_y_neg, ty * inv_z)) * tz
    j00, j02 = fx * inv_z, -fx * jx * inv_z * inv_z
    j11, j12 = fy * inv_z, -fy * jy * inv_z * inv_z
    t00 = j00 * viewmat[0, 0] + j02 * viewmat[2, 0]
    t01 = j00 * viewmat[0, 1] + j02 * viewmat[2, 1]
    t02 = j00 * viewmat[0, 2] + j02 * viewmat[2, 2]
    t10 = j11 * viewmat[1, 0] + j12 * viewmat[2, 0]
    t11 = j11 * viewmat[1, 1] + j12 * viewmat[2, 1]
    t12 = j11 * viewmat[1, 2] + j12 * viewmat[2, 2]
    c00, c01, c02, c11, c12, c22 = _cov3d(
        float(quats[g, 0]),
        float(quats[g, 1]),
        float(quats[g, 2]),
        float(quats[g, 3]),
        float(scales[g, 0]),
        float(scales[g, 1]),
        float(scales[g, 2]),
    )
    sxx, sxy, syy, det = _cov2d(t00, t01, t02, t10, t11, t12, c00, c01, c02, c11, c12, c22, eps2d)
    if not det > 0.0:
        return
    conics[g, 0], conics[g, 1], conics[g, 2] = _conic(sxx, sxy, syy, det)
    rx, ry = _footprint_radii(sxx, syy, det, extent_sigma, eig_floor, gsplat_rules)
    if gsplat_rules:
        if u + rx <= 0 or u - rx >= width or v + ry <= 0 or v - ry >= height:
            return
        x0 = min(grid_x, max(0, int(math.floor((u - rx) / 16))))
        x1 = min(grid_x, max(0, int(math.ceil((u + rx) / 16))))
        y0 = min(grid_y, max(0, int(math.floor((v - ry) / 16))))
        y1 = min(grid_y, max(0, int(math.ceil((v + ry) / 16))))
    else:
        x0 = min(grid_x, max(0, int((u - 0.5 - rx) / 16)))
        x1 = min(grid_x, max(0, int((u - 0.5 + rx + 15) / 16)))
        y0 = min(grid_y, max(0, int((v - 0.5 - ry) / 16)))
        y1 = min(grid_y, max(0, int((v - 0.5 + ry + 15) / 16)))
    if (x1 - x0) * (y1 - y0) == 0:
        return
    radii[g, 0] = min(rx, RADIUS_MAX)
    radii[g, 1] = min(ry, RADIUS_MAX)
    tile_rects[g, 0], tile_rects[g, 1], tile_rects[g, 2], tile_rects[g, 3] = x0, x1, y0, y1
    r2 = 2.0 * math.log(max(float(opacities[g]), 1e-30) / alpha_min)
    if r2 <= 0.0:
        ellipse[g, 0] = -1.0
        tile_rects[g, 1], tile_rects[g, 3] = x0, y0
    else:
        # the rounding margin of projection._screen_shapes, on the stored float32 conic
        margin = _r2_margin(float(conics[g, 0]), float(conics[g, 2]), sxx, syy)
        x_ext, y_ext = _ellipse_shape(conics, g, r2 * margin + 1e-3, ellipse)
        if x_ext < INF:  # else rounding made the conic degenerate: the rectangle stays whole
            c0 = int(math.floor((u - 0.5 - x_ext) * 0.0625))
            c1 = int(math.floor((u - 0.5 + x_ext) * 0.0625)) + 1
            q0 = int(math.floor((v - 0.5 - y_ext) * 0.0625))
            q1 = int(math.floor((v - 0.5 + y_ext) * 0.0625)) + 1
            lo_x, lo_y = min(x1, max(x0, c0)), min(y1, max(y0, q0))
            tile_rects[g, 0], tile_rects[g, 1] = lo_x, max(lo_x, min(x1, c1))
            tile_rects[g, 2], tile_rects[g, 3] = lo_y, max(lo_y, min(y1, q1))
    dx, dy, dz = px - campos[0], py - campos[1], pz - campos[2]
    dn = math.sqrt(dx * dx + dy * dy + dz * dz)
    if dn > 0:
        dx, dy, dz = dx / dn, dy / dn, dz / dn
    for c in range(3):
        colors[g, c] = _sh_channel(sh, g, degree, dx, dy, dz, c)


# -- depth order: stable LSD radix sort of the visible Gaussians ------------------------------


@cuda.jit(cache=True)
def count_visible(radii, n_chunks, counts):
    """counts[c] = visible Gaussians in chunk c of the index range."""
    c = cuda.grid(1)
    if c >= n_chunks:
        return
    n = radii.shape[0]
    k = 0
    for g in range(c * n // n_chunks, (c + 1) * n // n_chunks):
        if radii[g, 0] > 0:
            k += 1
    counts[c] = k


@cuda.jit(cache=True)
def compact_visible(radii, depth_bits, n_chunks, offsets, ids, keys):
    """The visible Gaussians (ids) and their depth bits (keys), in index order."""
    c = cuda.grid(1)
    if c >= n_chunks:
        return
    n = radii.shape[0]
    k = offsets[c]
    for g in range(c * n // n_chunks, (c + 1) * n // n_chunks):
        if radii[g, 0] > 0:
            ids[k] = g
            keys[k] = depth_bits[g]
            k += 1


@cuda.jit(cache=True)
def digit_count(keys, m, shift, n_chunks, counts):
    """Digit counts per chunk, for one radix-sort pass.

    counts[d * n_chunks + c] = keys of chunk c (of the first m) whose digit (8 bits at
    `shift`) is d: digit-major, chunk-minor, so that one exclusive scan gives stable slots.
    """
    c = cuda.grid(1)
    if c >= n_chunks:
        return
    for d in range(256):
        counts[d * n_chunks + c] = 0
    for i in range(c * m // n_chunks, (c + 1) * m // n_chunks):
        d = (keys[i] >> shift) & 255
        counts[d * n_chunks + c] += 1


@cuda.jit(cache=True)
def digit_scatter(keys, ids, m, shift, n_chunks, slots, keys_out, ids_out):
    """Move each chunk's keys to its slots in order (stable); slots from digit_count + scan."""
    c = cuda.grid(1)
    if c >= n_chunks:
        return
    for i in range(c * m // n_chunks, (c + 1) * m // n_chunks):
        k = keys[i]
        s = (k >> shift) & 255
        pos = slots[s * n_chunks + c]
        slots[s * n_chunks + c] = pos + 1
        keys_out[pos] = k
        ids_out[pos] = ids[i]


@cuda.jit(cache=True)
def gather_sorted(order, means2d, conics, opacities, colors, depths, ellipse, rects,
                  s_means2d, s_conics, s_opacities, s_colors, s_depths, s_ellipse, s_rects):  # fmt: skip
    """The per-Gaussian kernel inputs in depth order (row i = order[i])."""
    i = cuda.grid(1)
    if i >= order.shape[0]:
        return
    g = order[i]
    for k in range(2):
        s_means2d[i, k] = means2d[g, k]
    for k in range(3):
        s_conics[i, k] = conics[g, k]
        s_colors[i, k] = colors[g, k]
    for k in range(4):
        s_ellipse[i, k] = ellipse[g, k]
        s_rects[i, k] = rects[g, k]
    s_opacities[i] = opacities[g]
    s_depths[i] = depths[g]


# -- tile binning -----------------------------------------------------------------------------


@cuda.jit(device=True, inline=True)
def _strip_rows(g, x0, means2d, conics, ellipse):
    """binning._strip_rows on the device.

    Pixel rows [lo, hi] where Gaussian g can contribute among columns x0 .. x0 + 15 (hi < lo:
    none).
    """
    r2, y_ext, x_top, inv_c = float(ellipse[g, 0]), float(ellipse[g, 1]), float(ellipse[g, 2]), float(ellipse[g, 3])
    if r2 < 0.0:
        return 0, -1
    if y_ext == INF:
        return -(1 << 30), 1 << 30
    mx, my = float(means2d[g, 0]), float(means2d[g, 1])
    a, b, c = float(conics[g, 0]), float(conics[g, 1]), float(conics[g, 2])
    xa, xb = x0 + 0.5 - mx, x0 + 15.5 - mx
    top, bottom = y_ext, -y_ext
    if x_top < xa or x_top > xb:
        xs = min(max(x_top, xa), xb)
        disc = b * b * xs * xs - c * (a * xs * xs - r2)
        if disc < 0.0:
            return 0, -1
        top = (-b * xs + math.sqrt(disc)) * inv_c
    if -x_top < xa or -x_top > xb:
        xs = min(max(-x_top, xa), xb)
        disc = b * b * xs * xs - c * (a * xs * xs - r2)
        if disc < 0.0:
            return 0, -1
        bottom = (-b * xs - math.sqrt(disc)) * inv_c
    return int(math.ceil(my + bottom - 0.5 - 1e-3)), int(math.floor(my + top - 0.5 + 1e-3))


@cuda.jit(cache=True)
def bin_count(means2d, conics, ellipse, rects, grid_x, n_chunks, counts):
    """Tile entries per (tile, chunk of the depth ranks).

    counts[t * n_chunks + c] = entries that chunk c of the depth ranks puts in tile t
    (tile-major, chunk-minor: one exclusive scan gives every chunk's first slot in tile t).
    """
    c = cuda.grid(1)
    if c >= n_chunks:
        return
    m = means2d.shape[0]
    for g in range(c * m // n_chunks, (c + 1) * m // n_chunks):
        for tx in range(rects[g, 0], rects[g, 1]):
            lo, hi = _strip_rows(g, tx * 16, means2d, conics, ellipse)
            if hi < lo:
                continue
            for ty in range(max(rects[g, 2], lo // 16), min(rects[g, 3], hi // 16 + 1)):
                counts[(ty * grid_x + tx) * n_chunks + c] += 1


@cuda.jit(cache=True)
def bin_fill(means2d, conics, ellipse, rects, grid_x, n_chunks, cursor, entries):
    """Write each chunk's depth ranks at its cursors.

    Write chunk c's depth ranks at its cursors (in rank order: every tile list ends up
    sorted front to back, as on the CPU).
    """
    c = cuda.grid(1)
    if c >= n_chunks:
        return
    m = means2d.shape[0]
    for g in range(c * m // n_chunks, (c + 1) * m // n_chunks):
        for tx in range(rects[g, 0], rects[g, 1]):
            lo, hi = _strip_rows(g, tx * 16, means2d, conics, ellipse)
            if hi < lo:
                continue
            for ty in range(max(rects[g, 2], lo // 16), min(rects[g, 3], hi // 16 + 1)):
                k = (ty * grid_x + tx) * n_chunks + c
                entries[cursor[k]] = g
                cursor[k] += 1


@cuda.jit(cache=True)
def tile_starts(slots, n_chunks, n_tiles, tile_start):
    """tile_start[t] = slots[t * n_chunks] (and the total at n_tiles)."""
    t = cuda.grid(1)
    if t <= n_tiles:
        tile_start[t] = slots[t * n_chunks]


# -- compositing ------------------------------------------------------------------------------


@cuda.jit(device=True, inline=True)
def _exp2_neg(t, lo):
    """composite.exp2_neg on the device.

    composite.exp2_neg on the device: 2^t for lo <= t <= 0 (clamped to lo), float32, as
    2^floor(t) (ldexp) times the CPU's polynomial of the fraction (2^0 = 1 and 2^1 = 2 exactly,
    so 2^-tiny is 1 to rounding, as libm's exp). The 2^n scaling is this target's own: the CPU
    writes the exponent bits by an LLVM intrinsic that the simulator cannot run.
    """
    t = max(t, lo)
    n = math.floor(t)
    p = _exp2_fraction(t - F32(n))
    return F32(math.ldexp(p, int(n)))  # libdevice's ldexpf takes an int32: n is in [-126, 0]


@cuda.jit(device=True, inline=True)
def _alpha(dx, dy, ca, cb, cc, opacity, alpha_max, exp_lo, exact):
    """The alpha of one Gaussian at one pixel, exact or fast mode.

    min(alpha_max, o exp(power)), 0 where power > 0: _math.alpha_exact (exact) and
    composite._alpha_base2 (fast: the power in base 2, by the conic scaled by -log2(e)).

    The fast mode is written out here rather than shared: it calls the per-target _exp2_neg.
    """
    if exact:
        return _alpha_exact(dx, dy, ca, cb, cc, opacity, alpha_max)
    t = dx * (-HALF * LOG2E * ca * dx + -LOG2E * cb * dy) + (-HALF * LOG2E * cc * dy) * dy
    return min(alpha_max, opacity * _exp2_neg(t, LOG2E * exp_lo)) if t <= ZERO else ZERO


@cuda.jit(cache=True)
def render(
    tile_start, entries, grid_x, width, height, means2d, conics, opacities, colors, depths, params,
    exact, background, out_rgb, out_alpha, out_depth, out_evaluated,
):  # fmt: skip
    """Colour, alpha and depth by front-to-back alpha compositing, one block per tile.

    ExtrinSplat (CVPR 2026), Sec. 2.1, Eq. (1), as composite._render_kernel. One block of 256
    threads per tile, one thread per pixel; the tile's list is read front to back in batches of
    RENDER_BATCH Gaussians staged in shared memory (as in the INRIA kernel). params (4,) float32 =
    (alpha_max, alpha_min, t_stop, exp_lo).
    """
    t = cuda.blockIdx.x
    tid = cuda.threadIdx.x
    x = (t % grid_x) * 16 + tid % 16
    y = (t // grid_x) * 16 + tid // 16
    inside = x < width and y < height
    px, py = F32(x) + HALF, F32(y) + HALF
    alpha_max, alpha_min, t_stop, exp_lo = params[0], params[1], params[2], params[3]
    s_mx = cuda.shared.array(RENDER_BATCH, np.float32)
    s_my = cuda.shared.array(RENDER_BATCH, np.float32)
    s_ca = cuda.shared.array(RENDER_BATCH, np.float32)
    s_cb = cuda.shared.array(RENDER_BATCH, np.float32)
    s_cc = cuda.shared.array(RENDER_BATCH, np.float32)
    s_o = cuda.shared.array(RENDER_BATCH, np.float32)
    s_r = cuda.shared.array(RENDER_BATCH, np.float32)
    s_g = cuda.shared.array(RENDER_BATCH, np.float32)
    s_b = cuda.shared.array(RENDER_BATCH, np.float32)
    s_z = cuda.shared.array(RENDER_BATCH, np.float32)
    T = ONE
    live = inside
    acc_r, acc_g, acc_b, acc_z = ZERO, ZERO, ZERO, ZERO
    evaluated = 0
    start, stop = tile_start[t], tile_start[t + 1]
    for b0 in range(start, stop, RENDER_BATCH):
        if cuda.syncthreads_count(live) == 0:  # also: everyone is done with the last batch
            break
        j = b0 + tid
        if j < stop:
            g = entries[j]
            s_mx[tid], s_my[tid] = means2d[g, 0], means2d[g, 1]
            s_ca[tid], s_cb[tid], s_cc[tid], s_o[tid] = conics[g, 0], conics[g, 1], conics[g, 2], opacities[g]
            s_r[tid], s_g[tid], s_b[tid], s_z[tid] = colors[g, 0], colors[g, 1], colors[g, 2], depths[g]
        cuda.syncthreads()
        for k in range(min(RENDER_BATCH, stop - b0)):
            if not live:
                break
            evaluated += 1
            alpha = _alpha(px - s_mx[k], py - s_my[k], s_ca[k], s_cb[k], s_cc[k], s_o[k], alpha_max, exp_lo, exact)
            if alpha < alpha_min:
                continue
            t_next = T * (ONE - alpha)
            if t_next < t_stop:
                live = False
                break
            w = alpha * T
            acc_r += w * s_r[k]
            acc_g += w * s_g[k]
            acc_b += w * s_b[k]
            acc_z += w * s_z[k]
            T = t_next
    if inside:
        alpha = ONE - T
        out_rgb[y, x, 0] = acc_r + T * background[0]
        out_rgb[y, x, 1] = acc_g + T * background[1]
        out_rgb[y, x, 2] = acc_b + T * background[2]
        out_alpha[y, x] = alpha
        out_depth[y, x] = acc_z / alpha if alpha > ZERO else ZERO
        cuda.atomic.add(out_evaluated, t, evaluated)


# -- contributions ----------------------------------------------------------------------------


@cuda.jit(cache=True)
def tile_slots(labels, grid_x, n_tiles, level_offsets, pixel_slot, n_slots, slot_col):
    """The distinct (level, label) pairs of each tile's pixels, one thread per tile.

    They become slots 0 .. n_slots[t] - 1 (level by level, in pixel order), their columns slot_col[t, s] =
    level_offsets[level] + label, and pixel_slot[level, y, x] = the slot of that pixel.
    """
    t = cuda.grid(1)
    if t >= n_tiles:
        return
    n_levels, height, width = labels.shape
    x0, y0 = (t % grid_x) * 16, (t // grid_x) * 16
    n = 0
    for lv in range(n_levels):
        first = n
        for p in range(256):
            y, x = y0 + p // 16, x0 + p % 16
            if y >= height or x >= width:
                continue
            col = level_offsets[lv] + labels[lv, y, x]
            s = first
            while s < n and slot_col[t, s] != col:
                s += 1
            if s == n:
                slot_col[t, s] = col
                n += 1
            pixel_slot[lv, y, x] = s
    n_slots[t] = n


@cuda.jit(cache=True)
def record_capacity(tile_start, n_slots, capacity):
    """capacity[t] = entries of tile t x its slots: room for one record per pair."""
    t = cuda.grid(1)
    if t < n_slots.shape[0]:
        capacity[t] = (tile_start[t + 1] - tile_start[t]) * n_slots[t]


@cuda.jit(cache=True)
def contributions(
    tile_start, entries, order, grid_x, width, height, pixel_slot, n_slots, slot_col, means2d,
    conics, opacities, params, exact, rec_start, rec_gauss, rec_col, rec_weight, rec_count,
):  # fmt: skip
    """Forward weights T * alpha per (Gaussian, label slot) of every tile, as records.

    T * alpha is the forward weight of ExtrinSplat (CVPR 2026), Sec. 3.3, Eq. (2), as in
    composite._contrib_kernel. Per (Gaussian, tile) pair, one record (Gaussian index, column,
    sum of T * alpha) per slot of the tile that received weight, at rec_start[t] onwards; rec_count[t] = how many.

    One block per tile, one thread per pixel, batches of CONTRIB_BATCH Gaussians in shared
    memory. Each weight is added (shared-memory atomics) to acc[Gaussian of the batch, slot of
    the pixel] for every level; after the batch the nonzero sums become records. When the tile
    has more than SLOT_CAP slots, the batch is composited again for each further group of
    slots, from the transmittance saved at its start.
    """
    t = cuda.blockIdx.x
    tid = cuda.threadIdx.x
    n_levels = pixel_slot.shape[0]
    x = (t % grid_x) * 16 + tid % 16
    y = (t // grid_x) * 16 + tid // 16
    inside = x < width and y < height
    px, py = F32(x) + HALF, F32(y) + HALF
    alpha_max, alpha_min, t_stop, exp_lo = params[0], params[1], params[2], params[3]
    s_rank = cuda.shared.array(CONTRIB_BATCH, np.int32)
    s_mx = cuda.shared.array(CONTRIB_BATCH, np.float32)
    s_my = cuda.shared.array(CONTRIB_BATCH, np.float32)
    s_ca = cuda.shared.array(CONTRIB_BATCH, np.float32)
    s_cb = cuda.shared.array(CONTRIB_BATCH, np.float32)
    s_cc = cuda.shared.array(CONTRIB_BATCH, np.float32)
    s_o = cuda.shared.array(CONTRIB_BATCH, np.float32)
    acc = cuda.shared.array(CONTRIB_BATCH * SLOT_CAP, np.float32)
    cursor = cuda.shared.array(1, np.int64)
    if tid == 0:
        cursor[0] = 0
    n_tile_slots = n_slots[t]
    T = ONE
    live = inside
    start, stop = tile_start[t], tile_start[t + 1]
    for b0 in range(start, stop, CONTRIB_BATCH):
        if cuda.syncthreads_count(live) == 0:
            break
        j = b0 + tid
        if tid < CONTRIB_BATCH and j < stop:
            g = entries[j]
            s_rank[tid] = g
            s_mx[tid], s_my[tid] = means2d[g, 0], means2d[g, 1]
            s_ca[tid], s_cb[tid], s_cc[tid], s_o[tid] = conics[g, 0], conics[g, 1], conics[g, 2], opacities[g]
        count = min(CONTRIB_BATCH, stop - b0)
        T_start, live_start = T, live
        for s0 in range(0, n_tile_slots, SLOT_CAP):
            ns = min(SLOT_CAP, n_tile_slots - s0)
            for i in range(tid, count * ns, 256):
                acc[i] = ZERO
            cuda.syncthreads()
            T, live = T_start, live_start
            for k in range(count):
                if not live:
                    break
                alpha = _alpha(px - s_mx[k], py - s_my[k], s_ca[k], s_cb[k], s_cc[k], s_o[k], alpha_max, exp_lo, exact)
                if alpha < alpha_min:
                    continue
                t_next = T * (ONE - alpha)
                if t_next < t_stop:
                    live = False
                    break
                w = alpha * T
                T = t_next
                for lv in range(n_levels):
                    s = pixel_slot[lv, y, x] - s0
                    if s >= 0 and s < ns:
                        cuda.atomic.add(acc, k * ns + s, w)
            cuda.syncthreads()
            for i in range(tid, count * ns, 256):
                v = acc[i]
                if v > ZERO:
                    out = rec_start[t] + cuda.atomic.add(cursor, 0, 1)
                    rec_gauss[out] = order[s_rank[i // ns]]
                    rec_col[out] = slot_col[t, s0 + i % ns]
                    rec_weight[out] = v
            cuda.syncthreads()  # acc and the batch are reused next
    cuda.syncthreads()
    if tid == 0:
        rec_count[t] = cursor[0]


@cuda.jit(cache=True)
def count_records(rec_start, rec_count, rec_gauss, counts):
    """counts[g] += records of Gaussian g; one block per tile."""
    t = cuda.blockIdx.x
    for i in range(rec_start[t] + cuda.threadIdx.x, rec_start[t] + rec_count[t], cuda.blockDim.x):
        cuda.atomic.add(counts, rec_gauss[i], 1)


@cuda.jit(cache=True)
def scatter_records(rec_start, rec_count, rec_gauss, rec_col, rec_weight, cursor, cols, weights):
    """Scatter the records to their Gaussian's row.

    Gaussian g's records (column, weight) to cols/weights[row_start[g]:row_start[g+1]], in
    any order (cursor starts as a copy of row_start); one block per tile.
    """
    t = cuda.blockIdx.x
    for i in range(rec_start[t] + cuda.threadIdx.x, rec_start[t] + rec_count[t], cuda.blockDim.x):
        pos = cuda.atomic.add(cursor, rec_gauss[i], 1)
        cols[pos] = rec_col[i]
        weights[pos] = rec_weight[i]


@cuda.jit(device=True, inline=True)
def _before(cols, weights, i, j):
    """Whether record i sorts before record j.

    Record i sorts before record j: by column, then by weight (a total order, so that the
    sums below add in the same order whatever order the atomics left the records in).
    """
    return cols[i] < cols[j] or (cols[i] == cols[j] and weights[i] < weights[j])


@cuda.jit(device=True, inline=True)
def _swap(cols, weights, i, j):
    cols[i], cols[j] = cols[j], cols[i]
    weights[i], weights[j] = weights[j], weights[i]


@cuda.jit(device=True, inline=True)
def _sift_down(cols, weights, a, root, n):
    """Heap sift-down of element root (0-based, heap of n at a..a+n)."""
    while 2 * root + 1 < n:
        child = 2 * root + 1
        if child + 1 < n and _before(cols, weights, a + child, a + child + 1):
            child += 1
        if not _before(cols, weights, a + root, a + child):
            return
        _swap(cols, weights, a + root, a + child)
        root = child


@cuda.jit(device=True, inline=True)
def _sort_segment(cols, weights, a, b):
    """Sort records a..b by (column, weight): insertion sort when short, else heapsort."""
    n = b - a
    if n <= 32:
        for i in range(a + 1, b):
            j = i
            while j > a and _before(cols, weights, j, j - 1):
                _swap(cols, weights, j, j - 1)
                j -= 1
        return
    for root in range(n // 2 - 1, -1, -1):
        _sift_down(cols, weights, a, root, n)
    for end in range(n - 1, 0, -1):
        _swap(cols, weights, a, a + end)
        _sift_down(cols, weights, a, 0, end)


@cuda.jit(cache=True)
def sum_duplicates(row_start, cols, weights, level0_end, row_length, total):
    """Sort each Gaussian's records and sum equal columns.

    Per Gaussian g (one thread): sort its records, sum equal columns into the first
    row_length[g] entries (columns increasing), and total[g] = sum over level 0 (float64).
    """
    g = cuda.grid(1)
    if g >= row_length.shape[0]:
        return
    a, b = row_start[g], row_start[g + 1]
    _sort_segment(cols, weights, a, b)
    out = a
    tot = 0.0
    for i in range(a, b):
        col, wgt = cols[i], weights[i]
        if col < level0_end:
            tot += wgt
        if out > a and cols[out - 1] == col:
            weights[out - 1] += wgt
        else:
            cols[out] = col
            weights[out] = wgt
            out += 1
    row_length[g] = out - a
    total[g] = tot


@cuda.jit(cache=True)
def compact_rows(row_start, row_length, cols, weights, indptr, indices, data):
    """Copy row g's first row_length[g] entries from row_start[g] to indptr[g]."""
    g = cuda.grid(1)
    if g >= row_length.shape[0]:
        return
    src, dst = row_start[g], indptr[g]
    for i in range(row_length[g]):
        indices[dst + i] = cols[src + i]
        data[dst + i] = weights[src + i]


@cuda.jit(cache=True)
def centre_labels(means2d, labels, total, out):
    """The labels under the projected centre of each Gaussian with weight.

    out[:, g] = labels under the projected centre of each Gaussian with weight (total > 0)
    whose centre is in the image; -1 elsewhere.
    """
    g = cuda.grid(1)
    if g >= total.shape[0]:
        return
    n_levels, h, w = labels.shape
    inside = False
    x, y = 0, 0
    if total[g] > 0.0:
        x, y = int(math.floor(means2d[g, 0])), int(math.floor(means2d[g, 1]))
        inside = 0 <= x and x < w and 0 <= y and y < h
    for lv in range(n_levels):
        out[lv, g] = labels[lv, y, x] if inside else -1
