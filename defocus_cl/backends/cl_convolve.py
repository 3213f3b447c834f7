"""OpenCL convolution engine: same-size, zero-padded gather convolution of
float4 RGBA images with a :class:`~defocus_cl.aperture.Footprint`.

``out[y, x] = sum_{dy, dx} F[dy + h, dx + h] * P[y + dy, x + dx]`` (zero
outside the image), colour and alpha in one pass, float32 on the device with
float64 weights rounded to float32 *after* their float64 normalisation.

Paths (chosen per footprint, see :meth:`ConvolutionEngine.plan`):

* ``identity`` - a buffer copy, bit for bit.
* ``separable`` - two 1-D passes (Gaussian), through one scratch image.
* ``spans`` - O(r): every kernel row is a run of the common full-coverage
  weight (a row span, read from compensated double-single row prefix sums
  that ``kernels/convolve_layout.cl`` writes) plus a few fractional taps
  (``kernels/convolve_spans.cl``).  Span sums of non-negative data keep
  float32 relative accuracy next to HDR highlights, and are exactly 0 where
  the support is 0.
* ``direct`` - every non-zero weight as a tap (the spans kernel without
  spans); chosen when the cost model says it is faster (small radii), never
  for more than ``MAX_DIRECT`` taps.

Both tap paths read a quarter-interleaved, zero-padded copy of the image
(``kernels/convolve_layout.cl``): aligned float16 loads, no border guards.
On CPUs the spans kernel works on tiles of 64 j x 32 rows (16 for large footprints) and runs the
kernel rows in chunks of 16 (see :meth:`ConvolutionEngine.tiling` and ``kernels/convolve_spans.cl``):
loads, not arithmetic, bound it, and a chunk keeps the rows in use between
reuses in L1/L2.  Every path sums each chunk (rows ``|dy|`` in ``ACC_CHUNK``)
from zero, span sums and weighted taps apart, the disk's equal-weight taps
(``(+-dx, +-dy)``) and span rows (``+-dy``) added before their one multiply:
short float32 sums keep HDR dark pixels within ~3e-7 relative (docs/design.md
§5).  GPUs: one 2-row x 1-j register block per work-item (96 floats of
accumulators), neighbouring work-items on neighbouring float16.

Buffers: ``src``/``dst`` hold ``H*W`` float4 (premultiplied RGBA, row-major); ``src`` may
be a window of a larger image read in place (``src_pitch``, ``src_origin``: the layout pass
reads it there).  :meth:`ConvolutionEngine.beta` writes ``H*W`` float32 (one value per pixel).

Fused composite (``fuse=`` a :class:`FusedComposite`, ``convolve_spans.cl``'s ``DC_FUSE``):
the last stage does the coombs step into an accumulator instead of storing the convolved
image (the separable path's second pass; a chunk-outer sweep does it over each finished
tile, whose sums are then in a ``partial`` scratch plane).
"""
from __future__ import annotations

import hashlib
import os
from dataclasses import dataclass, field

import numpy as np

from .._cache import LRU
from .cl_launch import CONVOLVE_BETA, CONVOLVE_LAYOUT, CONVOLVE_SPANS
from .cl_runtime import round_up

__all__ = ["ConvolutionEngine", "ConvolutionPlan", "FusedComposite"]


# Cost model (time per output pixel, in units of one tap = one aligned float16
# load + FMA).  From microbenchmarks on PoCL 3.0 / 2-core Rocket Lake Xeon:
# the kernels are load-bound (~1.3 zmm loads per cycle), a span is 4 loads,
# the layout+prefix pass costs about 40 taps.  No on-device calibration yet.
DEFAULT_COSTS = {"tap": 1.0, "span": 4.0, "prefix": 40.0}
#: seconds per cost unit and pixel on a CPU device, host to host: the planner's yardstick against
#: the FFT engine (``dc.blur`` of 512^2 and 2048^2 RGBA at r = 4 to 96 on the project's 2-core
#: AMD EPYC with Intel's OpenCL; benchmarks/results/bench_fft.md, section 3)
CPU_SECONDS_PER_UNIT = 1.65e-10

#: the direct path is never chosen for more taps than this: a float32 sum of n
#: equal small terms drifts ~n*eps/4 (HDR dark pixels need 1e-5)
MAX_DIRECT = 512

#: spans no longer than this are cheaper as taps
MIN_SPAN = 4


@dataclass
class ConvolutionPlan:
    """What :meth:`ConvolutionEngine.convolve` runs for one footprint (plain data)."""

    path: str                     # "identity" | "separable" | "spans" | "direct"
    half: int
    n_spans: int = 0
    n_taps: int = 0
    span_weight: float = 0.0
    cost: dict = field(default_factory=dict)
    # device tables, filled lazily: name -> cl.Buffer
    buffers: dict = field(default_factory=dict, repr=False)
    host: dict = field(default_factory=dict, repr=False)


def _footprint_key(fp):
    w = np.ascontiguousarray(fp.weights, dtype=np.float64)
    return (fp.kind, w.shape, hashlib.blake2b(w.tobytes(), digest_size=16).digest())


def _span_decomposition(fp):
    """Spans sharing one weight plus fractional taps (host float64 -> float32 tables)."""
    rows = fp.rows
    weights = [r[3] for r in rows if r[2] - r[1] + 1 > MIN_SPAN]
    if not weights:
        return None
    vals, counts = np.unique(np.asarray(weights, dtype=np.float64), return_counts=True)
    wspan = float(vals[np.argmax(counts)])
    spans, tdy, tdx, tw = [], [], [], []
    for (dy, lo, hi, w, tap_dx, tap_w) in rows:
        if hi - lo + 1 > MIN_SPAN and w == wspan:
            spans.append((dy, lo, hi, 0))
        elif hi >= lo:
            for dx in range(lo, hi + 1):
                tdy.append(dy), tdx.append(dx), tw.append(w)
        for dx, wt in zip(tap_dx, tap_w):
            tdy.append(dy), tdx.append(int(dx)), tw.append(float(wt))
    spans = np.asarray(spans, dtype=np.int32).reshape(-1, 4)
    spans = np.ascontiguousarray(spans[np.argsort(spans[:, 0], kind="stable")])
    return (wspan, spans,
            np.asarray(tdy, dtype=np.int64), np.asarray(tdx, dtype=np.int64),
            np.asarray(tw, dtype=np.float64))


def _direct_taps(weights):
    h = weights.shape[0] // 2
    dy, dx = np.nonzero(weights)
    return dy - h, dx - h, weights[dy, dx]


#: kernel rows |dy| per accumulation chunk at most (the kernel sums each chunk's spans and taps
#: from zero before adding them to the total: shorter float32 sums, see convolve_spans.cl)
ACC_CHUNK = 8


def _grouped_tables(spans, dy, dx, w, chunk):
    """Device tables of convolve_spans.cl for chunks of ``chunk`` values of ``|dy|``.

    ``spans``: (n, >= 3) int (dy, a, b); taps (dy, dx, w) float64.  Spans at ``dy`` and
    ``-dy`` with the same (a, b) become a pair; taps of one chunk with equal float32 weights
    become groups of 4 (then 2, then 1), members ordered by (|dy|, dy, dx).  Returns
    ``(spans int4, taps int8, tapw float32, chunks int8, nchunks)``."""
    chunk = max(int(chunk), 1)
    spans = np.asarray(spans, np.int64).reshape(-1, np.asarray(spans).shape[-1] if np.size(spans) else 4)[:, :3]
    dy = np.asarray(dy, np.int64).reshape(-1)
    dx = np.asarray(dx, np.int64).reshape(-1)
    w32 = np.asarray(w, np.float64).reshape(-1).astype(np.float32)
    keep = w32 != 0
    dy, dx, w32 = dy[keep], dx[keep], w32[keep]
    cs = np.abs(spans[:, 0]) // chunk if len(spans) else np.zeros(0, np.int64)
    ct = np.abs(dy) // chunk
    n_chunks = int(max([0] + list(cs + 1) + list(ct + 1)))
    sp_rows, tap_rows, tap_w, table = [], [], [], []
    for c in range(n_chunks):
        entry = [0] * 8
        # span pairs, then singles
        mine = [tuple(int(v) for v in sp) for sp, cc in zip(spans, cs) if cc == c]
        left = set(range(len(mine)))
        pairs, singles = [], []
        for i, (y, a, b) in enumerate(mine):
            if i not in left or y <= 0:
                continue
            j = next((k for k in left if k != i and mine[k] == (-y, a, b)), None)
            if j is not None:
                pairs.append((y, a, b, -y))
                left -= {i, j}
        singles = [(mine[i][0], mine[i][1], mine[i][2], 0) for i in sorted(left)]
        entry[0] = len(sp_rows)
        sp_rows += sorted(pairs)
        entry[1] = len(sp_rows)
        sp_rows += sorted(singles)
        # tap groups of equal weight
        sel = np.nonzero(ct == c)[0]
        groups = {}
        for i in sorted(sel, key=lambda i: (abs(dy[i]), dy[i], dx[i])):
            groups.setdefault(float(w32[i]), []).append((int(dy[i]), int(dx[i])))
        by_size = {4: [], 2: [], 1: []}
        for wt, mem in groups.items():
            k = 0
            for size in (4, 2, 1):
                while len(mem) - k >= size:
                    by_size[size].append((wt, mem[k:k + size]))
                    k += size
        for slot, size in zip((2, 3, 4), (4, 2, 1)):
            entry[slot] = len(tap_rows)
            for wt, mem in sorted(by_size[size], key=lambda g: (abs(g[1][0][0]), g[1][0])):
                row = [0] * 8
                for m, (y, x) in enumerate(mem):
                    row[2 * m], row[2 * m + 1] = y, x
                tap_rows.append(row)
                tap_w.append(wt)
        if entry[0] == len(sp_rows) and entry[2] == len(tap_rows):
            continue  # an empty chunk
        table.append(entry)
    table.append([len(sp_rows), 0, len(tap_rows), 0, 0, 0, 0, 0])
    sp = np.asarray(sp_rows, np.int32).reshape(-1, 4)
    tp = np.asarray(tap_rows, np.int32).reshape(-1, 8)
    return (np.ascontiguousarray(sp), np.ascontiguousarray(tp), np.asarray(tap_w, np.float32),
            np.ascontiguousarray(np.asarray(table, np.int32)), len(table) - 1)


@dataclass(frozen=True)
class FusedComposite:
    """Where a fused convolution's last stage puts its result (``convolve_spans.cl``,
    ``DC_FUSE``): the coombs step ``acc <- v' + (1 - v'.a) acc`` with ``v' = v / beta`` when
    ``beta`` is given, over the region of ``size = (h, w)`` at ``src_at = (x, y)`` of the
    convolved image and ``at = (x, y)`` of ``acc`` (``acc_pitch`` pixels per row; ``beta``: a
    float32 buffer of the convolved image's ``H*W`` pixels)."""

    acc: object
    acc_pitch: int
    at: tuple
    src_at: tuple
    size: tuple
    beta: object = None

    def args(self) -> tuple:
        """The kernel's ``acc ... reg_h`` arguments."""
        (ax, ay), (sx, sy), (h, w) = self.at, self.src_at, self.size
        beta = self.beta if self.beta is not None else self.acc  # not read without has_beta
        return (self.acc, int(self.acc_pitch), int(ax), int(ay), beta, int(self.beta is not None),
                int(sx), int(sy), int(w), int(h))


class ConvolutionEngine:
    """Convolution of float4 device images with aperture footprints.

    Parameters
    ----------
    runtime : CLRuntime
        Supplies the context, queue and the kernel cache.
    costs : dict, optional
        Cost model used to pick ``spans`` or ``direct`` (see ``DEFAULT_COSTS``).
    """

    def __init__(self, runtime, *, costs: dict | None = None,
                 max_plans: int = 64, tiling: tuple | None = None):
        self.runtime = runtime
        self._plans = LRU(max_plans)
        self._scratch: dict = {}
        #: called with the bytes a scratch buffer is about to grow by, before it grows (the
        #: backend frees buffers it holds for reuse so that its device total stays bounded)
        self.before_grow = None
        self.costs = dict(DEFAULT_COSTS if costs is None else costs)
        self._tiling_arg = tiling
        self.last_path = None
        self._cl = None

    # ------------------------------------------------------------------ setup
    @property
    def cl(self):
        """pyopencl (asked of the runtime once: each ask looks for bundled drivers again)."""
        if self._cl is None:
            self._cl = self.runtime.cl
        return self._cl

    def _is_cpu(self) -> bool:
        return self.runtime.is_cpu

    def _options(self):
        # 512-bit vectors: CPU devices only
        return ("-DDC_WIDE=1",) if self._is_cpu() else ()

    def _buffer(self, name, nbytes):
        """Scratch buffer of at least ``nbytes`` (grown, never shrunk)."""
        cur = self._scratch.get(name)
        if cur is None or cur.size < nbytes:
            if self.before_grow is not None:
                self.before_grow(max(int(nbytes), 16) - (0 if cur is None else cur.size))
            if cur is not None:
                self._scratch.pop(name).release()
            cur = self.cl.Buffer(self.runtime.context, self.cl.mem_flags.READ_WRITE, max(int(nbytes), 16))
            self._scratch[name] = cur
        return cur

    def _upload(self, arr):
        cl = self.cl
        arr = np.ascontiguousarray(arr)
        if arr.size == 0:
            arr = np.zeros(4, dtype=arr.dtype)
        return cl.Buffer(self.runtime.context, cl.mem_flags.READ_ONLY | cl.mem_flags.COPY_HOST_PTR,
                         hostbuf=arr)

    @property
    def scratch_bytes(self) -> int:
        """Device bytes of the cached scratch buffers."""
        return int(sum(b.size for b in self._scratch.values()))

    def release(self):
        """Drop cached plans and scratch buffers."""
        self._plans.clear()
        self._scratch.clear()

    # ------------------------------------------------------------------ plans
    def plan(self, footprint) -> ConvolutionPlan:
        """The (cached) plan for ``footprint``: path, table sizes, estimated cost."""
        key = _footprint_key(footprint)
        p = self._plans.get(key)
        if p is None:
            p = self._make_plan(footprint)
            self._plans.put(key, p)
        return p

    def _make_plan(self, fp) -> ConvolutionPlan:
        w = np.asarray(fp.weights, dtype=np.float64)
        if w.ndim != 2 or w.shape[0] != w.shape[1] or w.shape[0] % 2 != 1:
            raise ValueError(f"footprint weights must be a square odd-sized 2-D array, got shape {w.shape}")
        if not np.all(np.isfinite(w)) or np.any(w < 0):
            raise ValueError("footprint weights must be finite and non-negative")
        h = w.shape[0] // 2
        if fp.kind == "identity" or (h == 0 and w[0, 0] == 1.0):
            return ConvolutionPlan("identity", 0)
        c = self.costs
        if fp.kind == "separable" and fp.w1d is not None:
            g = np.asarray(fp.w1d, dtype=np.float64)
            gh = g.size // 2
            k = np.arange(-gh, gh + 1)
            nz = g != 0
            rows = (np.zeros(nz.sum(), np.int64), k[nz], g[nz])
            cols = (k[nz], np.zeros(nz.sum(), np.int64), g[nz])
            return ConvolutionPlan("separable", gh, n_taps=2 * int(nz.sum()),
                                   cost={"separable": 2 * c["tap"] * nz.sum()},
                                   host={"rows": rows, "cols": cols})
        ddy, ddx, dw = _direct_taps(w)
        cost = {"direct": c["tap"] * ddy.size}
        dec = _span_decomposition(fp)
        host = {"direct": (ddy, ddx, dw)}
        if dec is not None:
            wspan, spans, tdy, tdx, tw = dec
            cost["spans"] = c["prefix"] + c["span"] * len(spans) + c["tap"] * tdy.size
            host["spans"] = spans
            host["taps"] = (tdy, tdx, tw)
            host["wspan"] = wspan
        else:
            wspan, spans = 0.0, np.zeros((0, 4), np.int32)
        # a float32 sum of more than MAX_DIRECT taps drifts past 1e-6 relative
        if dec is not None and (cost["spans"] < cost["direct"] or ddy.size > MAX_DIRECT):
            return ConvolutionPlan("spans", h, len(spans), int(tdy.size), float(np.float32(wspan)), cost, host=host)
        return ConvolutionPlan("direct", h, 0, int(ddy.size), float(np.float32(wspan)), cost, host=host)

    def seconds(self, shape, footprint) -> float:
        """Predicted seconds of a convolution of a ``shape = (h, w)`` image on a CPU device
        (:data:`CPU_SECONDS_PER_UNIT` times the plan's cost per pixel)."""
        p = self.plan(footprint)
        per_pixel = p.cost.get(p.path, 1.0) if p.path != "identity" else 1.0
        return float(shape[0]) * float(shape[1]) * per_pixel * CPU_SECONDS_PER_UNIT

    def _grouped(self, p: ConvolutionPlan, name, chunk):
        """Device tables (spans, taps, tapw, chunks, nchunks) of table ``name`` for ``chunk``
        values of |dy| per accumulation chunk (cached on the plan)."""
        key = ("grouped", name, chunk)
        b = p.buffers.get(key)
        if b is None:
            spans = p.host["spans"] if name == "taps" else np.zeros((0, 4), np.int32)
            sp, tp, tw, ch, n = _grouped_tables(spans, *p.host[name], chunk)
            b = p.buffers[key] = (self._upload(sp), self._upload(tp), self._upload(tw), self._upload(ch), n)
        return b

    # ------------------------------------------------------------------ launch
    def _check(self, src, dst, height, width, src_pitch=None, src_origin=0):
        H, W = int(height), int(width)
        if H < 1 or W < 1:
            raise ValueError(f"image size must be at least 1x1, got {height}x{width}")
        pitch = W if src_pitch is None else int(src_pitch)
        if pitch < W or int(src_origin) < 0:
            raise ValueError(f"src_pitch must be >= the width {W} and src_origin >= 0, got src_pitch={src_pitch!r}, "
                             f"src_origin={src_origin!r}")
        need = H * W * 16
        if dst is not None and (dst is src or dst == src):
            raise ValueError("dst must be a different buffer from src")
        for nm, b, n in (("src", src, (int(src_origin) + (H - 1) * pitch + W) * 16), ("dst", dst, need)):
            if b is not None and b.size < n:
                raise ValueError(f"{nm} holds {b.size} bytes, {H}x{W} float4 needs {n}"
                                 + (f" (pitch {pitch}, origin {src_origin})" if nm == "src" and n != need else ""))
        return H, W, pitch

    #: CPU tiling (tile_j, tile_rows, chunk_rows, chunk_outer) for footprints up to
    #: ``SMALL_HALF`` rows from the centre, up to ``LARGE_HALF`` and beyond: loads bound the spans
    #: kernel, so a larger footprint runs its kernel rows in chunks swept over a short, wide
    #: tile whose input rows and partial sums stay in L1/L2 (measured: benchmarks/bench_conv_tiling.py,
    #: benchmarks/results/bench_conv_tiling.md).
    SMALL_HALF = 3
    LARGE_HALF = 32
    CPU_TILING = ((4, 4, 1 << 30, 0), (64, 32, 16, 1), (64, 16, 16, 1))
    GPU_TILING = (1, 2, 2 * ACC_CHUNK, 0)

    def tiling(self, half=0):
        """(tile_j, tile_rows, chunk_rows, chunk_outer) of the spans kernel."""
        if self._tiling_arg is not None:
            t = tuple(self._tiling_arg)
        elif self._is_cpu():
            t = self.CPU_TILING[0 if half <= self.SMALL_HALF else (1 if half < self.LARGE_HALF else 2)]
            env = os.environ.get("DEFOCUS_CL_CONV_TILE")  # tuning only
            if env:
                t = tuple(int(v) for v in env.split(","))
        else:
            t = self.GPU_TILING
        tj, tr, ck = t[:3]
        outer = int(t[3]) if len(t) > 3 else 0
        br, bj = self._block()
        return (round_up(max(int(tj), bj), bj), round_up(max(int(tr), br), br), max(int(ck), 1), 1 if outer else 0)

    def _block(self):
        """(rows, j) of the spans kernel's register block: CPU 4 x 2 (2-3 float16 accumulators
        each, in 32 zmm registers), GPU 2 x 1 (96 floats per work-item, coalesced j)."""
        return (4, 2) if self._is_cpu() else (2, 1)

    def _acc_chunk(self, h):
        """|dy| values per accumulation chunk: half the tiling's chunk of kernel rows, at most
        ACC_CHUNK, or all h + 1 when that is within 1.5 chunks (r=8: one chunk of 9, not 8 + 1:
        a chunk-outer sweep pays a dst round trip per chunk; measured 4-10 % at r=8).  Other
        balancings moved the HDR error (r=32 in chunks of 9: 4.3e-7 against 2.6e-7 in 8s)."""
        c = min(max(self.tiling(h)[2] // 2, 1), ACC_CHUNK)
        return h + 1 if 2 * (h + 1) <= 3 * c else c

    def _taps(self, lay, hl, dst, H, W, Q, h, pitch, tables, wspan, wait_for, triple=0, fuse=None):
        tj, tr, _, outer = self.tiling(h)
        br, bj = self._block()
        opts = self._options() + (f"-DDC_TILE_J={tj}", f"-DDC_CHUNK_OUTER={outer}", f"-DDC_TRIPLE={triple}",
                                  f"-DDC_BR={br}", f"-DDC_BJ={bj}") + (("-DDC_FUSE=1",) if fuse is not None else ())
        wsh = np.float32(wspan)
        wsl = np.float32(float(wspan) - float(wsh))
        spans, taps, tapw, chunks, nchunks = tables
        if fuse is None:
            tail = (dst, 0, 0, 0, dst, 0, 0, 0, 0, 0)  # not read (DC_FUSE 0)
        else:
            # the partial sums between chunks (a chunk-outer sweep) need a plane; else dst is not touched
            if dst is None:
                dst = self._buffer("partial", H * W * 16) if outer else fuse.acc
            tail = fuse.args()
        return CONVOLVE_SPANS(self.runtime, (-(-Q // tj), -(-H // tr)), lay, hl, dst, H, W, Q, h, pitch, tr,
                              spans, wsh, wsl, taps, tapw, chunks, nchunks, *tail, options=opts, wait_for=wait_for)

    @staticmethod
    def _layout_geometry(H, W, h):
        """``(Q, rows, pitch, bytes)`` of the padded layout of an ``H x W`` image for half-width
        ``h``: ``Q`` float16 columns (4 pixels each), ``rows`` x ``pitch`` of them."""
        Q = -(-W // 4)
        rows = round_up(H, 4) + 2 * h
        pitch = round_up(Q, 4) + 2 * h + 1
        return Q, rows, pitch, rows * pitch * 64

    @classmethod
    def scratch_estimate(cls, shape, footprint) -> dict:
        """Upper bound of the scratch :meth:`convolve` caches for an image of ``shape`` and this
        footprint, by buffer: the spans path's layout with its prefix pair, the tap paths'
        layout, the separable path's intermediate image (whichever path the plan picks)."""
        if footprint.kind == "identity":
            return {}
        H, W = (int(v) for v in shape)
        nbytes = cls._layout_geometry(H, W, footprint.half)[3]
        # "partial": a fused convolution's partial sums between chunks (CPU chunk-outer tiling)
        if footprint.kind == "separable":
            return {"layout": nbytes, "separable_tmp": H * W * 16, "partial": H * W * 16}
        return {"layout": nbytes, "layout_prefix": 3 * nbytes, "partial": H * W * 16}

    def _layout(self, src, H, W, h, want_prefix, wait_for, src_pitch=None, src_origin=0):
        """Quarter-interleaved padded copy (and prefix pair) of ``src`` (row ``y`` at pixel
        ``src_origin + y * src_pitch``, default ``y * W``); see convolve_layout.cl."""
        Q, rows, pitch, nbytes = self._layout_geometry(H, W, h)
        if want_prefix:
            # lay, hi, lo interleaved (stride 3): a span end and the taps
            # beside it share pages and neighbouring lines
            lay = hl = self._buffer("layout_prefix", 3 * nbytes)
        else:
            lay = hl = self._buffer("layout", nbytes)
        # CPUs: streaming stores (the layout is written once, read by the next kernel)
        ev = CONVOLVE_LAYOUT(self.runtime, (rows,), src, W if src_pitch is None else int(src_pitch), int(src_origin),
                             lay, H, W, Q, h, pitch, rows, int(bool(want_prefix)),
                             options=("-DDC_NT=1",) if self._is_cpu() else (), wait_for=wait_for)
        return lay, hl, Q, pitch, ev

    def convolve(self, src, dst, height, width, footprint, wait_for=None, *, path=None, src_pitch=None,
                 src_origin=0, fuse=None):
        """Enqueue ``dst = footprint * src`` (zero padding); returns the last event.

        ``src``/``dst``: distinct ``cl.Buffer`` of ``height*width`` float4; ``src`` may be a
        window of a larger image read in place: its row ``y`` starts at pixel ``src_origin +
        y * src_pitch`` of the buffer (default: ``src_pitch = width``, ``src_origin = 0``).
        ``fuse``: a :class:`FusedComposite`: the last stage writes the coombs step into its
        ``acc`` instead of ``dst`` (``dst`` may then be None; nothing is written to it).
        ``path`` forces ``"direct"`` or ``"spans"`` (tests, benchmarks).
        """
        H, W, src_pitch = self._check(src, dst, height, width, src_pitch, src_origin)
        if fuse is None and dst is None:
            raise ValueError("dst is None without fuse=: the convolution has nowhere to go")
        p = self.plan(footprint)
        if path is not None and path not in ("direct", "spans", "identity", "separable"):
            raise ValueError(f"path must be 'direct' or 'spans', got {path!r}")
        kind = p.path
        if path is not None and kind in ("direct", "spans"):
            kind = "spans" if (path == "spans" and "spans" in p.host) else "direct"
        self.last_path = kind
        cl = self.cl
        q = self.runtime.queue
        if kind == "identity":
            if fuse is not None:
                raise ValueError("an identity footprint has no convolution to fuse the composite into")
            if src_pitch == W and src_origin == 0:
                return cl.enqueue_copy(q, dst, src, byte_count=H * W * 16, wait_for=wait_for)
            return cl.enqueue_copy(q, dst, src, src_origin=(int(src_origin) * 16, 0, 0), dst_origin=(0, 0, 0),
                                   region=(W * 16, H, 1), src_pitches=(src_pitch * 16, 0), dst_pitches=(W * 16, 0),
                                   wait_for=wait_for)
        ck = self._acc_chunk(p.half)
        where = dict(src_pitch=src_pitch, src_origin=src_origin)
        if kind == "separable":
            tmp = self._buffer("separable_tmp", H * W * 16)
            h = p.half
            lay, _, Q, pitch, ev = self._layout(src, H, W, h, False, wait_for, **where)
            ev = self._taps(lay, lay, tmp, H, W, Q, h, pitch, self._grouped(p, "rows", ck), 0.0, [ev])
            lay, _, Q, pitch, ev = self._layout(tmp, H, W, h, False, [ev])
            return self._taps(lay, lay, dst, H, W, Q, h, pitch, self._grouped(p, "cols", ck), 0.0, [ev], fuse=fuse)
        if kind == "direct":
            lay, _, Q, pitch, ev = self._layout(src, H, W, p.half, False, wait_for, **where)
            return self._taps(lay, lay, dst, H, W, Q, p.half, pitch, self._grouped(p, "direct", ck), 0.0, [ev],
                              fuse=fuse)
        lay, hl, Q, pitch, ev = self._layout(src, H, W, p.half, True, wait_for, **where)
        return self._taps(lay, hl, dst, H, W, Q, p.half, pitch, self._grouped(p, "taps", ck), p.host["wspan"],
                          [ev], triple=1, fuse=fuse)

    def beta(self, dst, height, width, footprint, wait_for=None):
        """Enqueue ``dst = footprint * 1_image`` (the EPC normaliser); returns the event.

        ``dst``: ``cl.Buffer`` of ``height*width`` **float32** (one value per
        pixel, row-major).  Exactly 1.0 wherever the footprint lies inside
        the image.
        """
        H, W = int(height), int(width)
        if H < 1 or W < 1:
            raise ValueError(f"image size must be at least 1x1, got {height}x{width}")
        if dst.size < H * W * 4:
            raise ValueError(f"dst holds {dst.size} bytes, {H}x{W} float32 needs {H * W * 4}")
        p = self.plan(footprint)
        if "sat" not in p.host:
            w = np.asarray(footprint.weights, dtype=np.float64)
            n = w.shape[0]
            s = np.zeros((n + 1, n + 1))
            s[1:, 1:] = np.cumsum(np.cumsum(w, axis=0), axis=1)
            s_hi = s.astype(np.float32)
            s_lo = (s - s_hi.astype(np.float64)).astype(np.float32)
            p.host["sat"] = (s_hi, s_lo, n // 2)
        s_hi, s_lo, h = p.host["sat"]
        b = p.buffers.get("sat")
        if b is None:
            b = p.buffers["sat"] = (self._upload(s_hi), self._upload(s_lo))
        return CONVOLVE_BETA(self.runtime, (W, H), dst, H, W, h, b[0], b[1], wait_for=wait_for)
