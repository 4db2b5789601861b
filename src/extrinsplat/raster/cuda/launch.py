"""GPU rasterizer (numba.cuda): the CPU kernels' render and contributions on an NVIDIA GPU.

GPU rasterizer (numba.cuda): the same render and contributions as the CPU kernels, to float
rounding, on an NVIDIA GPU. Used through `render(..., backend="cuda")` and
`contributions(..., backend="cuda")`; nothing here is needed, or imported, on the CPU path.

Per view, everything stays on the device except four scalars (visible count, tile entries,
record capacity, stored pairs) that size the next buffers:

  projection      one thread per Gaussian (kernels.project)
  depth order     stable LSD radix sort of the depth bits (4 passes of 8 bits), one thread per
                  chunk of keys, digit counts scanned digit-major so that the order is stable
  tile binning    exact ellipse-strip binning as on the CPU: per-(tile, chunk) counts, one
                  scan, each chunk writes its depth ranks in order, so every tile list is the
                  CPU's, front to back, entry for entry (no per-tile sort, no host round trip)
  compositing     one 256-thread block per 16x16 tile, batches of Gaussians in shared memory
  contributions   per-tile shared-memory sums per (Gaussian of the batch, label slot), written
                  as (Gaussian, column, weight) records; merged on the device by a counting
                  scatter per Gaussian, a per-Gaussian sort by (column, weight) and a sum of
                  equal columns, into the CSR arrays; no objects x N array exists anywhere

Device buffers are reused from one call to the next (grown as needed), and the device copy of
a `Gaussians` is kept while the same object is passed again: Gaussians are immutable by
contract (frozen dataclass); an object whose arrays were changed in place must be rebuilt
(`g.replace(...)`) to be uploaded again.
"""

from __future__ import annotations

import functools
import logging
import math
import threading
import weakref

import numpy as np
import scipy.sparse as sp
from numba import cuda
from numba.core import config

from extrinsplat.io.cameras import Camera
from extrinsplat.io.gaussians import Gaussians
from extrinsplat.raster.cuda import kernels as k
from extrinsplat.raster.settings import INRIA, RasterSettings, kernel_params

log = logging.getLogger(__name__)

# Threads per block of the one-thread-per-item kernels (fewer on the simulator, where each is
# a Python thread; results do not depend on it).
THREADS = 4 if config.ENABLE_CUDASIM else 128


def is_available() -> bool:
    """Whether numba.cuda can run kernels here.

    Whether numba.cuda can run kernels here (a GPU and its driver, or the simulator under
    NUMBA_ENABLE_CUDASIM=1).
    """
    try:
        return bool(cuda.is_available())
    except Exception:  # a broken driver install raises instead of answering
        return False


def is_simulator() -> bool:
    """Whether numba.cuda runs on its CPU simulator (NUMBA_ENABLE_CUDASIM=1)."""
    return bool(config.ENABLE_CUDASIM)


def unavailable_reason() -> str:
    """A sentence for the error when the CUDA backend was asked for and cannot run."""
    try:
        cuda.current_context()
    except Exception as exc:  # numba's own message says what is missing (driver, GPU, library)
        return f"numba.cuda cannot run here: {type(exc).__name__}: {exc}"
    return "numba.cuda reports no usable GPU"


class DeviceBuffers:
    """Named device scratch arrays, grown as needed and reused (cf. raster.workspace)."""

    def __init__(self) -> None:
        self._buffers: dict[str, object] = {}
        self.peak_bytes = 0

    def array(self, name: str, shape, dtype):
        """An uninitialised device array of `shape`, valid until the next request of `name`."""
        shape = tuple(int(s) for s in np.atleast_1d(shape))
        size = math.prod(shape)
        dtype = np.dtype(dtype)
        buf = self._buffers.get(name)
        if buf is None or buf.dtype != dtype or buf.size < size:
            self._buffers.pop(name, None)
            buf = cuda.device_array(max(1, size if buf is None else int(1.25 * size)), dtype)
            self._buffers[name] = buf
            self.peak_bytes = max(self.peak_bytes, self.nbytes)
        return buf[:size].reshape(shape)

    def zeros(self, name: str, shape, dtype):
        """A zeroed device array of `shape`, valid until the next request of `name`."""
        out = self.array(name, shape, dtype)
        if out.size:
            flat = out.reshape(out.size)
            k.fill[_blocks(out.size), THREADS](flat, 0)
        return out

    @property
    def nbytes(self) -> int:
        """Device bytes held by the buffers."""
        return sum(b.size * b.dtype.itemsize for b in self._buffers.values())

    def clear(self) -> None:
        """Drop every buffer."""
        self._buffers.clear()


buffers = DeviceBuffers()
_scene: dict = {}  # the last uploaded Gaussians: {"ref": weakref, "key": ..., "arrays": ...}
# The buffers and the uploaded scene are shared by every caller: one GPU call at a time (calls
# from two threads at once overwrote each other's buffers; the GPU runs one after the other anyway)
_gpu_lock = threading.Lock()


def _one_at_a_time(function):
    @functools.wraps(function)
    def serialised(*args, **kwargs):
        with _gpu_lock:
            return function(*args, **kwargs)

    return serialised


def _blocks(n: int) -> int:
    return max(1, (int(n) + THREADS - 1) // THREADS)


def _chunks(n: int, per_chunk: int, most: int) -> int:
    """Number of serial chunks (one thread each) for n items."""
    return max(1, min(most, int(n) // per_chunk))


def _scalar(a, i: int) -> int:
    """a[i] of a device array, on the host."""
    return int(a[i : i + 1].copy_to_host()[0])


def device_gaussians(g: Gaussians):
    """(means, quats, scales, opacities, sh) on the device, uploaded once per Gaussians object."""
    key = tuple((id(a), a.ctypes.data, a.shape) for a in (g.means, g.quats, g.scales, g.opacities, g.sh))
    ref = _scene.get("ref")
    if ref is not None and ref() is g and _scene["key"] == key:
        return _scene["arrays"]
    _scene.clear()
    arrays = tuple(cuda.to_device(a) for a in (g.means, g.quats, g.scales, g.opacities, g.sh))
    _scene.update(ref=weakref.ref(g), key=key, arrays=arrays)
    return arrays


def scene_bytes() -> int:
    """Device memory held by the cached Gaussians."""
    return sum(a.size * a.dtype.itemsize for a in _scene.get("arrays", ()))


def exclusive_scan(a, out) -> None:
    """out[:n + 1] = exclusive prefix sums of the int64 device array a (n,), out[n] = total."""
    n = a.shape[0]
    n_chunks = _chunks(n, 32, 65536)
    sums = buffers.array("scan.sums", n_chunks + 1, np.int64)
    if n_chunks == 1:  # one chunk starts at 0
        k.fill[1, 1](sums, 0)
    else:
        k.chunk_sums[_blocks(n_chunks), THREADS](a, n_chunks, sums)
        k.scan_sums[1, k.SCAN_BLOCK](sums, n_chunks)
    k.chunk_scan[_blocks(n_chunks), THREADS](a, n_chunks, sums, out)


class DeviceView:
    """Projection, depth order and tile lists of one view, on the device.

    Projection, depth order and tile lists of one view, on the device (arrays in depth order
    are prefixed s_; tile_start (n_tiles + 1,), entries (n_intersections,) depth ranks).
    """

    def __init__(self, g: Gaussians, cam: Camera, settings: RasterSettings) -> None:
        self.n, self.width, self.height = len(g), cam.width, cam.height
        self.grid_x, self.grid_y = (cam.width + 15) // 16, (cam.height + 15) // 16
        self.n_tiles = self.grid_x * self.grid_y
        self._project(g, cam, settings)
        self._depth_order()
        self._bin()

    def _project(self, g, cam, settings):
        n = self.n
        b = buffers
        self.depths = b.array("proj.depths", n, np.float32)
        self.means2d = b.array("proj.means2d", (n, 2), np.float32)
        self.conics = b.array("proj.conics", (n, 3), np.float32)
        self.radii = b.array("proj.radii", (n, 2), np.int32)
        self.rects = b.array("proj.rects", (n, 4), np.int32)
        self.ellipse = b.array("proj.ellipse", (n, 4), np.float32)
        self.colors = b.array("proj.colors", (n, 3), np.float32)
        means, quats, scales, self.opacities, sh = device_gaussians(g)
        consts = np.array(
            [cam.fx, cam.fy, cam.cx, cam.cy, settings.near, settings.far, settings.eps2d,
             settings.extent_sigma, settings.eig_floor, settings.alpha_min], np.float64,
        )  # fmt: skip
        if n:
            k.project[_blocks(n), THREADS](
                means, quats, scales, self.opacities, sh, g.sh_degree, cuda.to_device(cam.viewmat),
                cuda.to_device(np.asarray(cam.center, np.float64)), cuda.to_device(consts), cam.width,
                cam.height, settings.rules == "gsplat", self.depths, self.means2d, self.conics, self.radii,
                self.rects, self.ellipse, self.colors,
            )  # fmt: skip

    def _depth_order(self):
        """self.order (M,) int32: visible Gaussians front to back, ties in index order."""
        b, n = buffers, self.n
        n_chunks = _chunks(n, 256, 4096)
        counts = b.array("sort.visible_counts", n_chunks, np.int64)
        offsets = b.array("sort.visible_offsets", n_chunks + 1, np.int64)
        k.count_visible[_blocks(n_chunks), THREADS](self.radii, n_chunks, counts)
        exclusive_scan(counts, offsets)
        m = self.m = _scalar(offsets, n_chunks)
        ids, keys = b.array("sort.ids_a", m, np.int32), b.array("sort.keys_a", m, np.uint32)
        ids_b, keys_b = b.array("sort.ids_b", m, np.int32), b.array("sort.keys_b", m, np.uint32)
        k.compact_visible[_blocks(n_chunks), THREADS](
            self.radii, self.depths.view(np.uint32), n_chunks, offsets, ids, keys
        )
        r_chunks = _chunks(m, 256, 2048)
        digits = b.array("sort.digits", 256 * r_chunks, np.int64)
        slots = b.array("sort.slots", 256 * r_chunks + 1, np.int64)
        for shift in (0, 8, 16, 24):
            k.digit_count[_blocks(r_chunks), THREADS](keys, m, shift, r_chunks, digits)
            exclusive_scan(digits, slots)
            k.digit_scatter[_blocks(r_chunks), THREADS](keys, ids, m, shift, r_chunks, slots, keys_b, ids_b)
            ids, ids_b, keys, keys_b = ids_b, ids, keys_b, keys
        self.order = ids  # 4 passes: the result is back in the "_a" buffers
        b2 = buffers
        self.s_means2d = b2.array("sorted.means2d", (m, 2), np.float32)
        self.s_conics = b2.array("sorted.conics", (m, 3), np.float32)
        self.s_opacities = b2.array("sorted.opacities", m, np.float32)
        self.s_colors = b2.array("sorted.colors", (m, 3), np.float32)
        self.s_depths = b2.array("sorted.depths", m, np.float32)
        self.s_ellipse = b2.array("sorted.ellipse", (m, 4), np.float32)
        self.s_rects = b2.array("sorted.rects", (m, 4), np.int32)
        if m:
            k.gather_sorted[_blocks(m), THREADS](
                self.order, self.means2d, self.conics, self.opacities, self.colors, self.depths,
                self.ellipse, self.rects, self.s_means2d, self.s_conics, self.s_opacities,
                self.s_colors, self.s_depths, self.s_ellipse, self.s_rects,
            )  # fmt: skip

    def _bin(self):
        """self.tile_start, self.entries: the per-tile front-to-back lists of depth ranks."""
        b, nt = buffers, self.n_tiles
        n_chunks = max(1, min(_chunks(self.m, 64, 2048), (1 << 24) // nt))
        counts = b.zeros("bin.counts", nt * n_chunks, np.int64)
        cursor = b.array("bin.cursor", nt * n_chunks + 1, np.int64)
        self.tile_start = b.array("bin.tile_start", nt + 1, np.int64)
        args = (self.s_means2d, self.s_conics, self.s_ellipse, self.s_rects, self.grid_x, n_chunks)
        k.bin_count[_blocks(n_chunks), THREADS](*args, counts)
        exclusive_scan(counts, cursor)
        k.tile_starts[_blocks(nt + 1), THREADS](cursor, n_chunks, nt, self.tile_start)
        self.n_intersections = _scalar(self.tile_start, nt)
        self.entries = b.array("bin.entries", self.n_intersections, np.int32)
        k.bin_fill[_blocks(n_chunks), THREADS](*args, cursor, self.entries)


def _params(settings: RasterSettings):
    """The compositing constants on the device: the CPU kernels' values, exactly."""
    return cuda.to_device(np.array(kernel_params(settings), np.float32))


@_one_at_a_time
def render(g: Gaussians, cam: Camera, settings: RasterSettings = INRIA, background=(0.0, 0.0, 0.0)):
    """(rgb (H,W,3), alpha (H,W), depth (H,W), n_evaluated) on the GPU; see api.render.

    n_evaluated counts the Gaussian-pixel pairs the GPU evaluated (every live pixel of a tile
    for each Gaussian of its list), a different work measure than the CPU's.
    """
    view = DeviceView(g, cam, settings)
    h, w = cam.height, cam.width
    rgb = buffers.array("render.rgb", (h, w, 3), np.float32)
    alpha = buffers.array("render.alpha", (h, w), np.float32)
    depth = buffers.array("render.depth", (h, w), np.float32)
    evaluated = buffers.zeros("render.evaluated", view.n_tiles, np.int64)
    k.render[view.n_tiles, 256](
        view.tile_start, view.entries, view.grid_x, w, h, view.s_means2d, view.s_conics,
        view.s_opacities, view.s_colors, view.s_depths, _params(settings), settings.exact_exp,
        cuda.to_device(np.asarray(background, np.float32).reshape(3)), rgb, alpha, depth, evaluated,
    )  # fmt: skip
    return rgb.copy_to_host(), alpha.copy_to_host(), depth.copy_to_host(), int(evaluated.copy_to_host().sum())


@_one_at_a_time
def contributions(
    g: Gaussians, cam: Camera, labels: np.ndarray, level_offsets: np.ndarray, settings: RasterSettings = INRIA
):
    """Contributions of one view on the GPU.

    (weights CSR (N, level_offsets[-1]) float32, total (N,) float64, centre_labels (L,N)
    int32) on the GPU, for checked labels (L,H,W) int32; see api.contributions.
    """
    view = DeviceView(g, cam, settings)
    b, nt, n = buffers, view.n_tiles, view.n
    n_levels = labels.shape[0]
    d_labels = cuda.to_device(labels)
    pixel_slot = b.array("contrib.pixel_slot", labels.shape, np.int32)
    n_slots = b.array("contrib.n_slots", nt, np.int64)
    slot_col = b.array("contrib.slot_col", (nt, 256 * n_levels), np.int32)
    k.tile_slots[_blocks(nt), THREADS](
        d_labels, view.grid_x, nt, cuda.to_device(level_offsets), pixel_slot, n_slots, slot_col
    )
    capacity = b.array("contrib.capacity", nt, np.int64)
    rec_start = b.array("contrib.rec_start", nt + 1, np.int64)
    k.record_capacity[_blocks(nt), THREADS](view.tile_start, n_slots, capacity)
    exclusive_scan(capacity, rec_start)
    size = _scalar(rec_start, nt)
    rec_gauss = b.array("contrib.rec_gauss", size, np.int32)
    rec_col = b.array("contrib.rec_col", size, np.int32)
    rec_weight = b.array("contrib.rec_weight", size, np.float32)
    rec_count = b.array("contrib.rec_count", nt, np.int64)
    k.contributions[nt, 256](
        view.tile_start, view.entries, view.order, view.grid_x, cam.width, cam.height, pixel_slot,
        n_slots, slot_col, view.s_means2d, view.s_conics, view.s_opacities, _params(settings),
        settings.exact_exp, rec_start, rec_gauss, rec_col, rec_weight, rec_count,
    )  # fmt: skip
    indptr, indices, data, total = _merge_records(
        rec_start, rec_count, rec_gauss, rec_col, rec_weight, n, nt, int(level_offsets[1])
    )
    weights = sp.csr_matrix((data, indices, indptr), shape=(n, int(level_offsets[-1])))
    centres = cuda.device_array((n_levels, n), np.int32)
    if n:
        k.centre_labels[_blocks(n), THREADS](view.means2d, d_labels, total, centres)
    return weights, total.copy_to_host(), centres.copy_to_host()


def _merge_records(rec_start, rec_count, rec_gauss, rec_col, rec_weight, n, n_tiles, level0_end):
    """The tiles' records as host CSR arrays, equal columns summed.

    The tiles' records as host CSR arrays (indptr, indices, data) with equal columns summed,
    and the per-Gaussian totals over level 0 (device, float64).
    """
    b = buffers
    counts = b.zeros("merge.counts", n, np.int64)
    k.count_records[n_tiles, THREADS](rec_start, rec_count, rec_gauss, counts)
    row_start = b.array("merge.row_start", n + 1, np.int64)
    exclusive_scan(counts, row_start)
    m = _scalar(row_start, n)
    cursor = b.array("merge.cursor", n, np.int64)
    if n:
        cursor.copy_to_device(row_start[:n])
    cols = b.array("merge.cols", m, np.int32)
    weights = b.array("merge.weights", m, np.float32)
    k.scatter_records[n_tiles, THREADS](rec_start, rec_count, rec_gauss, rec_col, rec_weight, cursor, cols, weights)
    row_length = b.array("merge.row_length", n, np.int64)
    total = cuda.device_array(n, np.float64)
    indptr = b.array("merge.indptr", n + 1, np.int64)
    if n:
        k.sum_duplicates[_blocks(n), THREADS](row_start, cols, weights, level0_end, row_length, total)
    exclusive_scan(row_length, indptr)
    nnz = _scalar(indptr, n)
    indices = b.array("merge.indices", nnz, np.int32)
    data = b.array("merge.data", nnz, np.float32)
    if n:
        k.compact_rows[_blocks(n), THREADS](row_start, row_length, cols, weights, indptr, indices, data)
    return indptr.copy_to_host(), indices.copy_to_host(), data.copy_to_host(), total
