"""Candidate silhouettes scored in one compiled call: turn, place, project, fill, match.

The posture search scores ~50-100 (candidate, camera) pairs per frame. Rendering masks and
handing them to the matcher costs Python round trips, big temporaries and a per-pixel
inner loop over 81 shifts; here every pair is one parallel iteration that

1. turns the prototype's pre-skinned vertices about the vertical, moves them to G and
   projects them (pinhole + OpenCV k1 k2 p1 p2 k3 distortion, the pixel-centre convention
   of `project_scaled`),
2. fills its silhouette into a bit-packed mask (one bit per pixel, 64 pixels per word)
   from the outline of its front-facing triangles (`estimator/posture/render/fill.py`),
3. counts |S_p and S_o| for every shift with AND + popcount against the observed mask,
   pre-shifted once per frame for each horizontal shift,
4. with `search.contour_weight`, mixes in the contour term at the chosen shift
   (`estimator/posture/contour.py`): the candidate's outline and its dilations ANDed with the
   observed outline's distance bands (`pack_bands`: packed once, shifted when read).

Postures that differ in one arm only (the steps beyond the dictionary try an arm's variants
by the dozen) fill only that arm's faces, over the rest of the body filled once per camera
(`LimbFaces`).

The counts are integers, so the scores are the same numbers `best_shift_scores` gives on
the masks `RasterRenderer` draws (tests/test_render.py checks equality). Written by hand
because no library offers a batched silhouette rasteriser with popcount matching.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass

import numba
import numpy as np
from llvmlite import ir
from numba import njit, prange, types
from numba.extending import intrinsic

from estimator.camera import Camera
from estimator.posture.contour import contour_score_from_hits, mixed_score
from estimator.posture.render.fill import MeshEdges, fill_bits
from estimator.posture.similarity import measure_code, score_from_counts


@intrinsic
def _ctpop(typingctx, x):
    """The CPU's population count (LLVM ctpop; one instruction where the CPU has popcnt)."""
    sig = types.int64(types.uint64)

    def codegen(context, builder, signature, args):
        fn = builder.module.declare_intrinsic("llvm.ctpop", [ir.IntType(64)])
        return builder.call(fn, args)

    return sig, codegen


@njit(cache=True, inline="always")
def _popcount(x: np.uint64) -> int:
    return _ctpop(x)  # type: ignore[call-arg]  # numba supplies the typing context


#: Layout of a packed camera: R (9), t (3), fx fy cx cy skew, k1 k2 p1 p2 k3, scale.
CAMERA_PACK = 23


@njit(cache=True, nogil=True, error_model="numpy")
def project_into(
    verts: np.ndarray, yaw: float, offset: np.ndarray, cam: np.ndarray, roi_xy: np.ndarray, out: np.ndarray
) -> None:
    """Pixel coordinates (2, V) float32 (x row, y row; relative to the window's corner) of
    `verts` (3, V) float32 (x, y, z rows) body-frame metres turned by `yaw` about +Y and
    moved by `offset` (3,), in the camera packed as `pack_camera` does, at its matching
    scale; NaN behind the camera. Same convention as `project_scaled`: u' = (u + 0.5) *
    scale - 0.5.

    Coordinates in rows and numpy's error model (no ZeroDivisionError check, which kept
    LLVM from vectorising the loop; a point behind the camera gets NaN either way) let the
    loop run on SIMD lanes: several times faster than a vertex at a time with the same arithmetic
    per vertex (`make bench` row a; OpenCV's pixels to float32 precision,
    tests/test_render.py)."""
    c, s = np.cos(yaw), np.sin(yaw)
    r00, r01, r02, r10, r11, r12, r20, r21, r22 = cam[0], cam[1], cam[2], cam[3], cam[4], cam[5], cam[6], cam[7], cam[8]
    t0, t1, t2 = cam[9], cam[10], cam[11]
    fx, fy, cx, cy, skew = cam[12], cam[13], cam[14], cam[15], cam[16]
    k1, k2, p1, p2, k3 = cam[17], cam[18], cam[19], cam[20], cam[21]
    sc = cam[22]
    o0, o1, o2 = offset[0], offset[1], offset[2]
    x0, y0 = np.float32(roi_xy[0]), np.float32(roi_xy[1])
    nan = np.float32(np.nan)
    for i in range(verts.shape[1]):
        bx, by, bz = np.float64(verts[0, i]), np.float64(verts[1, i]), np.float64(verts[2, i])
        wx = c * bx + s * bz + o0
        wy = by + o1
        wz = -s * bx + c * bz + o2
        X = r00 * wx + r01 * wy + r02 * wz + t0
        Y = r10 * wx + r11 * wy + r12 * wz + t1
        Z = r20 * wx + r21 * wy + r22 * wz + t2
        x, y = X / Z, Y / Z
        r2 = x * x + y * y
        radial = 1 + r2 * (k1 + r2 * (k2 + r2 * k3))
        xd = x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
        yd = y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
        u = fx * xd + skew * yd + cx
        v = fy * yd + cy
        ahead = Z > 1e-6
        out[0, i] = (np.float32((u + 0.5) * sc - 0.5) - x0) if ahead else nan
        out[1, i] = (np.float32((v + 0.5) * sc - 0.5) - y0) if ahead else nan


@njit(cache=True, parallel=True, nogil=True)
def project_batch(verts: np.ndarray, cam: np.ndarray, roi_xy: np.ndarray) -> np.ndarray:
    """(B, 2, V) float32 window pixels of world vertices (B, 3, V) float32."""
    B, V = verts.shape[0], verts.shape[2]
    out = np.empty((B, 2, V), np.float32)
    zero = np.zeros(3)
    for b in prange(B):
        project_into(verts[b], 0.0, zero, cam, roi_xy, out[b])
    return out


def project_points(points: np.ndarray, cam: np.ndarray) -> np.ndarray:
    """(N, 2) float32 pixels at the packed camera's matching scale of world points (N, 3)
    (few points: one compiled call instead of a dozen numpy ones)."""
    out = np.empty((2, points.shape[0]), np.float32)
    project_into(np.ascontiguousarray(points.T, dtype=np.float32), 0.0, np.zeros(3), cam, np.zeros(2, np.int64), out)
    return out.T


@njit(cache=True, nogil=True, error_model="numpy")
def match_shifts(
    bits: np.ndarray, obs_shifted: np.ndarray, obs_total: float, area_r: float, s: int, measure: int
) -> tuple:
    """Best (area score, dx, dy) of one candidate's bits over the (2s+1)^2 shifts. (numpy's
    error model: 0 < |S_p| < |R| is tested before the divisions, so Python's zero checks
    in the shifts' loop are left out.)"""
    H, nw = bits.shape
    n_shift = 2 * s + 1
    # The candidate's non-empty words, listed once: every shift then runs a tight loop
    # over ~2 words per row instead of testing every word of the window 81 times.
    rows = np.empty(H * nw, np.int64)
    cols = np.empty(H * nw, np.int64)
    vals = np.empty(H * nw, np.uint64)
    k = 0
    area_p = 0
    for y in range(H):
        for w in range(nw):
            m = bits[y, w]
            if m:
                rows[k], cols[k], vals[k] = y, w, m
                area_p += _popcount(m)
                k += 1
    if area_p == 0 or area_p >= area_r:
        return -2.0, 0, 0
    ap = float(area_p)
    best, bdx, bdy = -2.0, 0, 0
    for dy in range(n_shift):
        for dx in range(n_shift):
            obs = obs_shifted[dx]
            ov = 0
            for i in range(k):
                ov += _popcount(vals[i] & obs[rows[i] + dy, cols[i]])
            v = score_from_counts(float(ov), ap, obs_total, area_r, measure)
            if v > best:
                best, bdx, bdy = v, dx - s, dy - s
    return best, bdx, bdy


@njit(cache=True, nogil=True, inline="always")
def _neighbours(x: np.ndarray, y: int, w: int) -> tuple:
    """Word w of row y of `x` read one pixel to the left and one to the right (bit i holds
    pixel i - 1, resp. i + 1; pixels outside the rows read empty)."""
    nw = x.shape[1]
    v = x[y, w]
    left = v << np.uint64(1)
    right = v >> np.uint64(1)
    if w > 0:
        left |= x[y, w - 1] >> np.uint64(63)
    if w + 1 < nw:
        right |= x[y, w + 1] << np.uint64(63)
    return left, right


@njit(cache=True, nogil=True, error_model="numpy")
def _dilate_rows(
    x: np.ndarray, out: np.ndarray, last: np.uint64, s: int, H: int, lo: int, hi: int, against: np.ndarray
) -> int:
    """out := x dilated by the 3x3 square, clipped to the window (`last`: the last word's
    pixels inside it), where x is empty outside rows lo..hi: only rows lo - 1 .. hi + 1 of
    `out` are written, and it must be empty elsewhere. x, `out` and `against` are the
    window's H rows of words padded to stride s: a row's words, then one empty word, with
    an empty row above and below. Returns |out & against|.

    One column of words at a time, down its rows: each word's horizontal 3-tap is made
    once and kept for the two rows after it, so the vertical 3-tap needs no second pass
    over a scratch row set, nor its stores and loads. The padding makes every word's
    neighbours plain reads; rows lo - 2 and hi + 2 are empty, so their taps are zero."""
    one = np.uint64(1)
    top = np.uint64(63)
    ones = ~np.uint64(0)
    nw = s - 1
    r0, r1 = max(lo - 1, 0), min(hi + 1, H - 1)
    hits = 0
    for w in range(nw):
        mask = last if w == nw - 1 else ones
        i = (r0 + 1) * s + w  # row r0's word w
        above = np.uint64(0)
        v = x[i]
        here = (v | (v << one) | (x[i - 1] >> top) | (v >> one) | (x[i + 1] << top)) & mask
        for _ in range(r0, r1 + 1):
            j = i + s
            v = x[j]
            below = (v | (v << one) | (x[j - 1] >> top) | (v >> one) | (x[j + 1] << top)) & mask
            d = above | here | below
            out[i] = d
            hits += _popcount(d & against[i])
            above, here = here, below
            i = j
    return hits


@njit(cache=True, nogil=True, error_model="numpy")
def _contour_term(bits: np.ndarray, bands: np.ndarray, outline_o: float, ix: int, iy: int, width: int) -> float:
    """`estimator.posture.contour`'s e of one candidate's bits at the shift of indices (ix, iy)
    against the observed bands (tau, rows, words) of `pack_bands`: band k holds the
    window's pixels within k of the observed outline, band 0 the outline.

    The sums over k of the two directions' hits, counted where they can change: a word of
    the candidate's outline inside band k is inside every band after it (the bands are
    nested), and the outline dilated k times is empty more than k rows from the outline's
    rows, so neither is read further; once the dilated outline holds every observed
    outline pixel, it holds them for every k after, so it is not dilated further."""
    H, nw = bits.shape
    tau = bands.shape[0]
    one = np.uint64(1)
    last = ~np.uint64(0) if width % 64 == 0 else (one << np.uint64(width % 64)) - one
    # The outline in `_dilate_rows`'s padded rows, grown there band by band.
    s = nw + 1
    grown = np.zeros((H + 2) * s, np.uint64)
    first_row, last_row = H, -1
    outline_p = 0
    near_p = 0
    for y in range(H):
        for w in range(nw):
            v = bits[y, w]
            if v:
                left, right = _neighbours(bits, y, w)
                up = bits[y - 1, w] if y > 0 else np.uint64(0)
                down = bits[y + 1, w] if y + 1 < H else np.uint64(0)
                v &= ~(left & right & up & down)
                if v:
                    grown[(y + 1) * s + w] = v
                    first_row = min(first_row, y)
                    last_row = y
                    n = _popcount(v)
                    outline_p += n
                    for k in range(tau):
                        hit = v & _band_word(bands[k], y + iy, w, ix)
                        if hit == v:  # inside band k, so inside every band after it
                            near_p += (tau - k) * n
                            break
                        near_p += _popcount(hit)
    near_o = 0
    if last_row >= 0:
        # The observed outline at this shift, padded, inside the window (the candidate's
        # outline never reaches past `last`, so the bits beyond it would never count).
        observed = np.zeros((H + 2) * s, np.uint64)
        observed_o = 0
        for y in range(H):
            for w in range(nw):
                i = (y + 1) * s + w
                o = _band_word(bands[0], y + iy, w, ix)
                if w == nw - 1:
                    o &= last
                observed[i] = o
                observed_o += _popcount(o)
                near_o += _popcount(grown[i] & o)
        within = near_o  # observed outline pixels within k of the candidate's, k = 0 here
        other = np.zeros((H + 2) * s, np.uint64)
        lo, hi = first_row, last_row
        for k in range(1, tau):
            if within == observed_o:  # all within k - 1, so within every k after it
                near_o += within * (tau - k)
                break
            within = _dilate_rows(grown, other, last, s, H, lo, hi, observed)
            near_o += within
            grown, other = other, grown
            lo, hi = max(lo - 1, 0), min(hi + 1, H - 1)
    return contour_score_from_hits(float(near_p), float(outline_p), float(near_o), outline_o, tau)


@njit(cache=True, parallel=True, nogil=True)
def _score_all(
    proto_verts: np.ndarray,
    protos: np.ndarray,
    yaws: np.ndarray,
    offsets: np.ndarray,
    still: np.ndarray,
    faces: np.ndarray,
    edge_ends: np.ndarray,
    edge_faces: np.ndarray,
    edge_signs: np.ndarray,
    cams: np.ndarray,
    rois: np.ndarray,
    obs_shifted: np.ndarray,
    obs_totals: np.ndarray,
    s: int,
    measure: int,
    bands: np.ndarray,
    outline_totals: np.ndarray,
    contour_weight: float,
    best: np.ndarray,
    sdx: np.ndarray,
    sdy: np.ndarray,
) -> None:
    """Each candidate's score and best shift in each camera into `best`, `sdx`, `sdy`
    (B, C). `still` (C, rows, words), or empty: each candidate's bits start from it
    (`_fill_still`: the faces its postures share, for postures that differ in one limb,
    `LimbFaces`), and `faces` are then the limb's. (The outputs come allocated: in a
    parallel function every array made outside the prange loop is a parallel region of its
    own, each costing a wake-up of the threads, more than a small set's views.)"""
    B, C = protos.shape[0], cams.shape[0]
    V = proto_verts.shape[2]
    for k in prange(B * C):
        b, c = k // C, k % C
        W, H = rois[c, 2], rois[c, 3]
        px = np.empty((2, V), np.float32)
        project_into(proto_verts[protos[b]], yaws[b], offsets[b], cams[c], rois[c, :2], px)
        nw = (W + 63) // 64
        bits = np.zeros((H, nw), np.uint64) if still.shape[0] == 0 else still[c, :H, :nw].copy()
        fill_bits(px, faces, edge_ends, edge_faces, edge_signs, bits, W)
        v, dx, dy = match_shifts(bits, obs_shifted[c], obs_totals[c], float(W * H), s, measure)
        if contour_weight > 0.0 and v > -2.0:
            e = _contour_term(bits, bands[c], outline_totals[c], dx + s, dy + s, W)
            v = mixed_score(v, e, contour_weight)
        best[b, c] = v
        sdx[b, c] = dx
        sdy[b, c] = dy


@njit(cache=True, nogil=True)
def _fill_still(
    verts: np.ndarray,
    yaw: float,
    offset: np.ndarray,
    faces: np.ndarray,
    edge_ends: np.ndarray,
    edge_faces: np.ndarray,
    edge_signs: np.ndarray,
    cams: np.ndarray,
    rois: np.ndarray,
    out: np.ndarray,
) -> None:
    """`out` (C, rows, words): in each camera's window, `verts` (3, V) turned by `yaw`,
    moved by `offset`, filled with `faces` only (`LimbFaces.still`)."""
    px = np.empty((2, verts.shape[1]), np.float32)
    for c in range(cams.shape[0]):
        project_into(verts, yaw, offset, cams[c], rois[c, :2], px)
        fill_bits(px, faces, edge_ends, edge_faces, edge_signs, out[c, : rois[c, 3]], rois[c, 2])


def pack_camera(camera: Camera, scale: float) -> np.ndarray:
    """The CAMERA_PACK numbers `project_into` reads; distortion models up to k3 only."""
    if not supports(camera):
        raise ValueError(f"camera {camera.name}: the fused scorer supports distortion up to k3 only")
    k = np.zeros(5)
    k[: min(5, camera.dist.size)] = camera.dist[:5]
    K = camera.K
    return np.concatenate(
        [camera.R.ravel(), camera.t, [K[0, 0], K[1, 1], K[0, 2], K[1, 2], K[0, 1]], k, [scale]]
    ).astype(np.float64)


def supports(camera: Camera) -> bool:
    return not (camera.dist.size > 5 and np.any(camera.dist[5:] != 0))


def _check_fits(shape: tuple[int, ...], max_height: int, words: int) -> None:
    H, W = shape
    if max_height < H or words < (W + 63) // 64:
        raise ValueError(f"observed window {W}x{H} does not fit {words} words x {max_height} rows")


def pack_observed(observed: np.ndarray, s: int, max_height: int, words: int) -> tuple[np.ndarray, float]:
    """(2s+1, max_height + 2s, words) uint64: the observed window, padded by s with empty
    pixels, bit-packed once per horizontal shift (bit x of shift dx holds pixel x + dx - s);
    and the number of observed pixels in the window."""
    obs = np.ascontiguousarray(observed, dtype=np.bool_)
    _check_fits(obs.shape, max_height, words)
    out = np.zeros((2 * s + 1, max_height + 2 * s, words), np.uint64)
    return out, float(_pack_shifts(obs, s, out))


@njit(cache=True, nogil=True)
def _pack_shifts(obs: np.ndarray, s: int, out: np.ndarray) -> int:
    """Fill `out` as `pack_observed` describes; returns the number of set pixels. Each row
    is packed once with s empty pixels on its left, and every shift is read out of that
    bit string a word at a time (compiled: per-shift numpy packing cost more than the
    scoring of small candidate sets)."""
    H, W = obs.shape
    words = out.shape[2]
    padded_words = (W + 2 * s + 63) // 64 + 1
    row = np.zeros(padded_words, np.uint64)
    total = 0
    one = np.uint64(1)
    last = ~np.uint64(0) if W % 64 == 0 else (one << np.uint64(W % 64)) - one
    full_words = (W + 63) // 64
    for y in range(H):
        row[:] = 0
        for x in range(W):
            if obs[y, x]:
                j = x + s
                row[j >> 6] |= one << np.uint64(j & 63)
                total += 1
        for dx in range(2 * s + 1):
            sh = np.uint64(dx & 63)
            base = dx >> 6
            for w in range(full_words):
                v = row[base + w] >> sh
                if sh != 0:
                    v |= row[base + w + 1] << (np.uint64(64) - sh)
                if w == full_words - 1:
                    v &= last
                out[dx, y + s, w] = v
        for w in range(full_words, words):
            for dx in range(2 * s + 1):
                out[dx, y + s, w] = 0
    return total


def pack_bands(distance: np.ndarray, tau: int, s: int, max_height: int, words: int) -> tuple[np.ndarray, float]:
    """(tau, max_height + 2s, words + 2s / 64 + 1) uint64: band k (the window's pixels
    within k of the observed outline, from a window of `observed_contour_distance`) as
    bit-packed rows padded by s empty pixels on every side (bit j of row y + s holds
    pixel (j - s, y)); and the outline's pixels in the window. Unlike the silhouette's,
    a band is read at one shift per candidate, so it is not packed once per horizontal
    shift: `_band_word` shifts a word when it is read."""
    d = np.ascontiguousarray(distance, dtype=np.uint8)
    _check_fits(d.shape, max_height, words)
    out = np.zeros((tau, max_height + 2 * s, words + (2 * s >> 6) + 1), np.uint64)
    return out, float(_pack_band_rows(d, s, out))


@njit(cache=True, nogil=True)
def _pack_band_rows(distance: np.ndarray, s: int, out: np.ndarray) -> int:
    """Fill `out` as `pack_bands` describes; returns the outline's pixel count (band 0)."""
    H, W = distance.shape
    one = np.uint64(1)
    total = 0
    for y in range(H):
        for x in range(W):
            v = distance[y, x]
            if v == 0:
                total += 1
            j = x + s
            bit = one << np.uint64(j & 63)
            for k in range(v, out.shape[0]):
                out[k, y + s, j >> 6] |= bit
    return total


@njit(cache=True, nogil=True, inline="always")
def _band_word(band: np.ndarray, row: int, w: int, ix: int) -> np.uint64:
    """Word w of a `pack_bands` row read at horizontal shift index ix: bit x holds the
    band's pixel x + ix - s (as word w of `pack_observed`'s shift ix)."""
    base = w + (ix >> 6)
    sh = np.uint64(ix & 63)
    v = band[row, base] >> sh
    if sh != 0:
        v |= band[row, base + 1] << (np.uint64(64) - sh)
    return v


_NO_BANDS = np.zeros((0, 0, 0, 0), np.uint64)


_NO_TOTALS = np.zeros(0)
_NO_STILL = np.zeros((0, 0, 0), np.uint64)


@dataclass(frozen=True)
class FusedViews:
    """One frame's cameras, windows R and packed observations for `FusedScorer.score`."""

    names: tuple[str, ...]
    cams: np.ndarray  # (C, CAMERA_PACK)
    rois: np.ndarray  # (C, 4) int64 x0 y0 w h
    obs_shifted: np.ndarray  # (C, 2s+1, Hmax+2s, words) uint64
    obs_totals: np.ndarray  # (C,)
    shift_px: int
    measure: int  # `estimator.posture.similarity.MEASURES` code: 0 eq. 4-5, 1 intersection over union
    # The contour term (`estimator.posture.contour`; weight 0: off): the observed bands
    # (C, tau, Hmax+2s, words+2s/64+1) uint64 (`pack_bands`) and |C_o| in each R.
    contour_bands: np.ndarray
    outline_totals: np.ndarray
    contour_weight: float


@dataclass(frozen=True)
class LimbFaces:
    """A mesh's faces split for postures that differ in one limb only (an arm's variants):
    `moving`, the faces with a vertex the limb's joints move, and `still`, the others, each
    with its edges (`MeshEdges`). A silhouette is the union of its front-facing triangles,
    and `fill_bits` fills the union of any set of them, so the two parts' fills ORed are
    the whole mesh's: `still` is filled once per camera and each posture fills `moving`
    alone (tests/test_render.py checks the scores are equal)."""

    moving: np.ndarray  # (F_m, 3) int32 vertex indices of the whole mesh
    moving_edges: MeshEdges
    still: np.ndarray  # (F_s, 3) int32
    still_edges: MeshEdges

    @staticmethod
    def of(faces: np.ndarray, moved: np.ndarray) -> LimbFaces:
        """The split of `faces` (F, 3) by `moved` (V,) bool, the vertices the limb moves."""
        faces = np.ascontiguousarray(faces, dtype=np.int32)
        if moved.ndim != 1 or (faces.size and faces.max() >= moved.size):
            raise ValueError(f"moved must be (V,) bool over the mesh's vertices, got shape {moved.shape}")
        moving = moved[faces].any(axis=1)
        part = [np.ascontiguousarray(faces[m]) for m in (moving, ~moving)]
        return LimbFaces(part[0], MeshEdges.of(part[0]), part[1], MeshEdges.of(part[1]))


class FusedScorer:
    """Scores (prototype, yaw, offset) candidates against observed masks, all cameras in one
    compiled call. `proto_vertices` (P, V, 3) metres: body-frame meshes, root at the origin
    (kept as (P, 3, V) float32, coordinates in rows, for the projection's SIMD loop)."""

    def __init__(self, faces: np.ndarray, proto_vertices: np.ndarray) -> None:
        self.faces = np.ascontiguousarray(faces, dtype=np.int32)
        self.edges = MeshEdges.of(self.faces)
        self.proto_xyz = np.ascontiguousarray(np.asarray(proto_vertices, dtype=np.float32).transpose(0, 2, 1))

    def posed_as(self, vertices: np.ndarray) -> FusedScorer:
        """The same mesh with other body-frame vertices (B, V, 3) metres as its rows (postures
        that are no prototype, e.g. arm recombinations); faces and edges are shared."""
        if vertices.ndim != 3 or vertices.shape[1:] != (self.proto_xyz.shape[2], 3):
            raise ValueError(f"vertices must be (B, {self.proto_xyz.shape[2]}, 3), got {vertices.shape}")
        out = copy.copy(self)
        out.proto_xyz = np.ascontiguousarray(np.asarray(vertices, dtype=np.float32).transpose(0, 2, 1))
        return out

    @staticmethod
    def views(
        cameras: list[Camera],
        scale: float,
        rois: list[tuple[int, int, int, int]],
        observed: list[np.ndarray],
        shift_px: int,
        packs: list[np.ndarray | None] | None = None,
        similarity: str = "paper",
        contour: tuple[list[np.ndarray], int, float] | None = None,
    ) -> FusedViews:
        """Pack one frame's observations (each (h, w) bool in its window R); `packs`: the
        cameras already packed at `scale` (`pack_camera`), to save doing it per call;
        `similarity`: the measure they are scored with (`estimator.posture.similarity.MEASURES`);
        `contour`: (each R's window of `estimator.posture.contour.observed_contour_distance`,
        tau, weight) for the contour term."""
        s = int(shift_px)
        given = packs if packs is not None else [None] * len(cameras)
        hmax = max(r[3] for r in rois)
        words = max((r[2] + 63) // 64 for r in rois)
        packed = [pack_observed(o, s, hmax, words) for o in observed]
        bands, outline_totals, weight = _NO_BANDS, _NO_TOTALS, 0.0
        if contour is not None and contour[2] > 0:
            distances, tau, weight = contour
            per_cam = [pack_bands(d, tau, s, hmax, words) for d in distances]
            bands = np.stack([b[0] for b in per_cam])
            outline_totals = np.array([b[1] for b in per_cam])
        return FusedViews(
            tuple(c.name for c in cameras),
            np.stack([pack_camera(c, scale) if p is None else p for c, p in zip(cameras, given, strict=True)]),
            np.array(rois, dtype=np.int64).reshape(-1, 4),
            np.stack([p[0] for p in packed]),
            np.array([p[1] for p in packed]),
            s,
            measure_code(similarity),
            bands,
            outline_totals,
            float(weight),
        )

    def score(
        self,
        views: FusedViews,
        protos: np.ndarray,
        yaws: np.ndarray,
        offsets: np.ndarray,
        limb: LimbFaces | None = None,
    ) -> tuple[np.ndarray, np.ndarray]:
        """Scores (B, C) float64 (the similarity at the best shift, with the contour term
        mixed in where the views carry one) and best shifts
        (B, C, 2) int (dx, dy) matching pixels.

        Args:
            protos: (B,) prototype indices; yaws: (B,) radians about +Y; offsets: (B, 3)
                metres, world position of each root.
            limb: where the B postures differ only in the faces `limb.moving` (one yaw
                and offset, the other vertices the same): their other faces are drawn
                once. The caller vouches for it; the scores are then those without it.
        """
        protos = np.ascontiguousarray(protos, dtype=np.int64)
        yaws = np.ascontiguousarray(yaws, dtype=np.float64).reshape(protos.size)
        offsets = np.ascontiguousarray(offsets, dtype=np.float64).reshape(protos.size, 3)
        B, C = protos.size, views.cams.shape[0]
        if limb is not None and (np.any(yaws != yaws[:1]) or np.any(offsets != offsets[:1])):
            raise ValueError("postures scored by one limb's faces need one yaw and one offset")
        best = np.full((B, C), -2.0)
        dx = np.zeros((B, C), np.int64)
        dy = np.zeros((B, C), np.int64)
        v = views
        # The still faces are filled on one thread, so the split pays where the postures
        # outnumber the threads that would otherwise fill them whole.
        if limb is None or numba.get_num_threads() >= B:
            e = self.edges
            _score_all(
                self.proto_xyz, protos, yaws, offsets, _NO_STILL, self.faces, e.ends, e.faces, e.signs, v.cams, v.rois,
                v.obs_shifted, v.obs_totals, v.shift_px, v.measure, v.contour_bands, v.outline_totals,
                v.contour_weight, best, dx, dy,
            )  # fmt: skip
        else:
            words = (v.rois[:, 2] + 63) // 64
            still = np.zeros((C, int(v.rois[:, 3].max()), int(words.max())), np.uint64)
            e = limb.still_edges
            _fill_still(
                self.proto_xyz[protos[0]], yaws[0], offsets[0], limb.still, e.ends, e.faces, e.signs, v.cams, v.rois,
                still,
            )  # fmt: skip
            e = limb.moving_edges
            _score_all(
                self.proto_xyz, protos, yaws, offsets, still, limb.moving, e.ends, e.faces, e.signs, v.cams, v.rois,
                v.obs_shifted, v.obs_totals, v.shift_px, v.measure, v.contour_bands, v.outline_totals,
                v.contour_weight, best, dx, dy,
            )  # fmt: skip
        return best, np.stack([dx, dy], axis=-1)
