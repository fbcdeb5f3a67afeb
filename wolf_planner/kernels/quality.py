"""numba kernels of wolf_planner.quality (the compiled path of `ObservationQuality`).

- `range_ratio`: `range_image_smoothness` after the angles (no ufunc.at, no 9 gathers of
  (M,) arrays: one scatter into the occupied rows of the image, one 3-wide azimuth pass).
- `tagged_keys` + `cell_runs`: the scan's packed cell keys tagged with their well bit, so one
  numpy sort and a run count replace np.unique(return_inverse) and two bincounts.
- `merge_cells`: the sorted store merge (replaces searchsorted and three np.insert).

Each kernel repeats the float arithmetic of the numpy reference it replaces operation for
operation (same divisions, floors, min/max with NaN propagating like np.minimum/np.maximum,
no fast-math), so the outputs are bit-for-bit the same; tests/test_quality.py compares them.
Trigonometry stays in numpy (its SIMD arcsin/arctan2 may differ from libm by an ulp).
"""

from __future__ import annotations

import numba
import numpy as np


@numba.njit(cache=True, nogil=True, inline="always")
def _min(a: float, b: float) -> float:  # pragma: no cover (compiled)
    """np.minimum(a, b): the smaller value, NaN if either is NaN."""
    return b if (b < a or b != b) else a


@numba.njit(cache=True, nogil=True, inline="always")
def _max(a: float, b: float) -> float:  # pragma: no cover (compiled)
    """np.maximum(a, b): the larger value, NaN if either is NaN."""
    return b if (b > a or b != b) else a


@numba.njit(cache=True, nogil=True)
def range_ratio(
    el: np.ndarray,
    az: np.ndarray,
    ranges: np.ndarray,
    n_az: int,
    az_bin: float,
    el_bin: float,
    n_el: int,
) -> np.ndarray:  # pragma: no cover (compiled)
    """(M,) min/max range ratio over each return's 3x3 range-image neighbourhood.

    el, az (M,) degrees, ranges (M,) m; bins as in `quality.range_image_smoothness`
    (azimuth bin az_bin deg wrapping over n_az bins, elevation bin el_bin deg clipped to
    n_el rows). The image is a flat (rows, n_az + 2) grid over only the rows the returns
    occupy, plus an empty row either side and a copy of the opposite edge column either side
    (the azimuth wrap); the 3x3 min / max / count is taken as a 3-wide azimuth pass over the
    grid, then a 3-tall elevation pass per return. Every neighbourhood holds the same bins as
    in the reference (n_az < 3 repeats bins there too), and min/max/sum of integers are exact
    in any order, so the ratios are the same.
    """
    m = ranges.shape[0]
    out = np.zeros(m)
    if m == 0:
        return out
    width = n_az + 2
    cell, row_lo, row_hi = _image_cells(el, az, n_az, az_bin, el_bin, n_el, width)
    size = (row_hi - row_lo + 3) * width
    cell += (1 - row_lo) * width + 1  # grid row 0 and column 0 are the padding
    lo, hi, count = _bin_ranges(cell, ranges, size)
    _wrap_columns(lo, hi, count, width)
    lo3, hi3, count3 = _azimuth_pass(lo, hi, count, width)
    for q in range(m):
        c = cell[q]
        n = count3[c - width] + count3[c] + count3[c + width]
        if n > 1:  # a lone return has no neighbours to vouch for a smooth surface: ratio 0
            a = _min(_min(lo3[c - width], lo3[c]), lo3[c + width])
            b = _max(_max(hi3[c - width], hi3[c]), hi3[c + width])
            out[q] = a / _max(b, 1e-9)
    return out


@numba.njit(cache=True, nogil=True)
def _image_cells(
    el: np.ndarray, az: np.ndarray, n_az: int, az_bin: float, el_bin: float, n_el: int, width: int
) -> tuple[np.ndarray, int, int]:  # pragma: no cover (compiled)
    """(M,) unpadded flat bins row * width + column of the returns (the reference's floors,
    clip and wrap; the modulo only where the floor left [0, n_az), it is slow), and the
    lowest and highest row."""
    m = el.shape[0]
    cell = np.empty(m, dtype=np.int64)
    row_lo, row_hi = n_el, -1
    for q in range(m):
        a = np.int64(np.floor((az[q] + 180.0) / az_bin))
        if a < 0 or a >= n_az:
            a %= n_az
        e = min(max(np.int64(np.floor((el[q] + 90.0) / el_bin)), 0), n_el - 1)
        row_lo = min(row_lo, e)
        row_hi = max(row_hi, e)
        cell[q] = e * width + a
    return cell, row_lo, row_hi


@numba.njit(cache=True, nogil=True)
def _bin_ranges(
    cell: np.ndarray, ranges: np.ndarray, size: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:  # pragma: no cover (compiled)
    """Per grid bin (size,): min range (inf if empty), max range (-inf), number of returns."""
    lo = np.full(size, np.inf)
    hi = np.full(size, -np.inf)
    count = np.zeros(size, dtype=np.int64)
    for q in range(cell.shape[0]):
        c = cell[q]
        lo[c] = _min(lo[c], ranges[q])
        hi[c] = _max(hi[c], ranges[q])
        count[c] += 1
    return lo, hi, count


@numba.njit(cache=True, nogil=True)
def _wrap_columns(
    lo: np.ndarray, hi: np.ndarray, count: np.ndarray, width: int
) -> None:  # pragma: no cover (compiled)
    """Fill each row's padding columns with its opposite edge column (azimuth wraps)."""
    for b in range(0, lo.shape[0], width):
        left, right = b + width - 2, b + 1
        lo[b], hi[b], count[b] = lo[left], hi[left], count[left]
        lo[b + width - 1], hi[b + width - 1] = lo[right], hi[right]
        count[b + width - 1] = count[right]


@numba.njit(cache=True, nogil=True)
def _azimuth_pass(
    lo: np.ndarray, hi: np.ndarray, count: np.ndarray, width: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:  # pragma: no cover (compiled)
    """Min / max / sum over each bin and its two azimuth neighbours (padding columns left
    unset: no return sits there)."""
    lo3 = np.empty_like(lo)
    hi3 = np.empty_like(hi)
    count3 = np.empty_like(count)
    for b in range(0, lo.shape[0], width):
        for j in range(b + 1, b + width - 1):
            lo3[j] = _min(_min(lo[j - 1], lo[j]), lo[j + 1])
            hi3[j] = _max(_max(hi[j - 1], hi[j]), hi[j + 1])
            count3[j] = count[j - 1] + count[j] + count[j + 1]
    return lo3, hi3, count3


@numba.njit(cache=True, nogil=True)
def tagged_keys(
    points: np.ndarray, cell_size: float, well: np.ndarray, bits: int
) -> tuple[np.ndarray, bool]:  # pragma: no cover (compiled)
    """(K,) uint64 `key << 1 | well` of world points (K, 3) float64 on cells of cell_size m,
    key = `quality._pack(floor(p / cell_size))`, and True; (empty, False) as soon as a cell
    index is outside +-2^(bits-1) (or NaN), where the packing would differ from the
    reference's."""
    k = points.shape[0]
    out = np.empty(k, dtype=np.uint64)
    off = 1 << (bits - 1)
    for q in range(k):
        key = np.uint64(0)
        for a in range(3):
            f = np.floor(points[q, a] / cell_size)
            if not (-off <= f < off):
                return out[:0], False
            key = (key << np.uint64(bits)) | np.uint64(np.int64(f) + off)
        out[q] = (key << np.uint64(1)) | np.uint64(well[q])
    return out, True


@numba.njit(cache=True, nogil=True)
def cell_runs(
    tagged: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:  # pragma: no cover (compiled)
    """Sorted (K,) uint64 `key << 1 | well` -> (U,) int64 unique keys, (U,) returns per key,
    (U,) well returns per key (what np.unique + np.bincount give on the untagged keys)."""
    k = tagged.shape[0]
    keys = np.empty(k, dtype=np.int64)
    seen = np.empty(k, dtype=np.int64)
    well = np.empty(k, dtype=np.int64)
    u = -1
    prev = np.uint64(0)
    for q in range(k):
        t = tagged[q]
        key = t >> np.uint64(1)
        if u < 0 or key != prev:
            u += 1
            keys[u] = np.int64(key)
            seen[u] = 0
            well[u] = 0
            prev = key
        seen[u] += 1
        well[u] += np.int64(t & np.uint64(1))
    return keys[: u + 1], seen[: u + 1], well[: u + 1]


@numba.njit(cache=True, nogil=True)
def merge_cells(
    keys: np.ndarray,
    seen: np.ndarray,
    well: np.ndarray,
    new_keys: np.ndarray,
    seen_add: np.ndarray,
    well_add: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:  # pragma: no cover (compiled)
    """Merge one scan's cell counts (sorted unique new_keys (U,) with seen_add, well_add) into
    the sorted store (keys, seen, well (N,)) in one pass.

    Returns the merged store arrays and (U,) bool: the cell is new or became well observed
    (what ObservationQuality.update's searchsorted / np.insert path computes)."""
    n, u = keys.shape[0], new_keys.shape[0]
    out_keys = np.empty(n + u, dtype=np.int64)
    out_seen = np.empty(n + u, dtype=np.int64)
    out_well = np.empty(n + u, dtype=np.int64)
    changed = np.empty(u, dtype=np.bool_)
    i = m = 0
    for j in range(u):
        while i < n and keys[i] < new_keys[j]:
            out_keys[m], out_seen[m], out_well[m] = keys[i], seen[i], well[i]
            i += 1
            m += 1
        if i < n and keys[i] == new_keys[j]:
            out_keys[m], out_seen[m] = keys[i], seen[i] + seen_add[j]
            out_well[m] = well[i] + well_add[j]
            changed[j] = well[i] <= 0 and well_add[j] > 0
            i += 1
        else:
            out_keys[m], out_seen[m], out_well[m] = new_keys[j], seen_add[j], well_add[j]
            changed[j] = True
        m += 1
    for r in range(i, n):
        out_keys[m], out_seen[m], out_well[m] = keys[r], seen[r], well[r]
        m += 1
    return out_keys[:m], out_seen[:m], out_well[:m], changed
