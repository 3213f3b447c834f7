/* convolve_spans.cl -- O(r) gather convolution: row spans + grouped taps.
 *
 * Math.  out[y][x] = wspan * sum_s SPAN(y + dy_s; x + a_s .. x + b_s)
 *                  + sum_t w_t * P[y + dy_t][x + dx_t]        (zero padding)
 * with SPAN read from the compensated prefix pair of convolve_layout.cl:
 *     (hi[c1] - hi[c0]) + (lo[c1] - lo[c0]),  c1 = j+b+h+1, c0 = j+a+h.
 * All spans share one weight (the full-coverage weight of an area-coverage
 * kernel: the host demotes other spans to taps), passed as a float32 pair
 * wsh + wsl (wsh = float32(wspan), wsl = float32(wspan - wsh)).
 *
 * Grouping (docs/design.md §5, accuracy).  The kernel rows are cut into
 * chunks (by |dy|: rows dy and -dy always share a chunk).  Within a chunk
 *   - a span pair (int4 dy, a, b, dy2) adds SPAN(dy) + SPAN(dy2): the disk's
 *     rows dy and -dy have the same (a, b);
 *   - a tap group (int8: up to 4 offsets (dy, dx)) shares one weight w and
 *     adds w * ((p0 + p1) + (p2 + p3)): the disk's four-fold symmetry,
 *     (+-dx, +-dy) carry equal weights;
 * the span sums S (unweighted) and the weighted taps T of a chunk are
 * accumulated separately, from zero, and only then added to the running
 * total:  total += (wsl * S + T) + wsh * S.
 * A float32 sum of n terms drifts ~sqrt(n) eps; cutting one sum of
 * (2r+1) spans + 4r taps into short per-chunk sums of like terms keeps the
 * HDR dark pixels (1e-3 next to 1e4 highlights) within ~3e-7 relative
 * (one running sum: 1e-6 at r=8, 1.5e-6 at r=32).
 * With no spans (DC_TRIPLE 0) this is the direct convolution (small or
 * arbitrary kernels, and each 1-D pass of a separable kernel).
 *
 * Tables.  Per chunk c, chunks[c] = int8 (sp, ss, tq, tp, ts, 0, 0, 0):
 * span pairs [sp, ss), single spans [ss, chunks[c+1].s0), tap groups of 4
 * [tq, tp), of 2 [tp, ts), of 1 [ts, chunks[c+1].s2); nchunks + 1 entries.
 * spans: int4 (dy, a, b, dy2) (dy2 unused for singles); taps: int8
 * (dy0, dx0, dy1, dx1, dy2, dx2, dy3, dx3) (unused slots 0), tapw float.
 * |dy|, |dx| <= h.
 *
 * Buffers.  lay, hl: the quarter-interleaved padded layout of
 * convolve_layout.cl, rows*pitch elements of float16 (lane k of element
 * (yp, jp) is pixel (yp - h, k*Q + jp - h)), rows >= round_up(H, 4) + 2h,
 * pitch >= round_up(Q, 4) + 2h + 1.  DC_TRIPLE 1 (the spans path): L, hi
 * and lo interleaved in one buffer, lay = hl, element e of L at [3e], of hi
 * at [3e + 1], of lo at [3e + 2]; DC_TRIPLE 0 (taps only): lay is L alone,
 * hl is not read.  dst: H*W float4, row-major (dst != src).
 *
 * Work.  A register block is DC_BJ consecutive j (4 pixels each, one per
 * quarter) x DC_BR rows, two float16 accumulators (S, T) per j and row (T
 * only without spans), plus the running total in band-outer order: CPU
 * 4 x 2 (16-24 float16 in 32 zmm registers), GPU 2 x 1 (96 floats: within
 * an NVIDIA thread's 255 registers; neighbouring work-items read
 * neighbouring float16, coalesced).  One work-item owns a tile of
 * DC_TILE_J j x tile_rows rows (tile_rows a multiple of DC_BR):
 *   DC_CHUNK_OUTER 0: block by block, all chunks per block, the total in
 *                     registers (GPU; small CPU footprints: one chunk);
 *   DC_CHUNK_OUTER 1: chunk by chunk, each swept over all the tile's
 *                     blocks (consecutive bands share the chunk's input rows
 *                     in L1/L2); the total in dst between chunks.
 * dst holds only this work-item's own partial sums (tiles do not overlap),
 * so no synchronisation is needed.  Every read is inside the padded buffers
 * (rows < round_up(H, 4) + 2h, columns < round_up(Q, 4) + 2h + 1); every
 * write is guarded.  Global size (ceil(Q / DC_TILE_J), ceil(H /
 * tile_rows)) rounded up to the work-group.  Indices in ptrdiff_t.
 *
 * Fused coombs step (DC_FUSE 1).  The final write of each output pixel
 * (y, x) inside the region [reg_x0, reg_x0 + reg_w) x [reg_y0, reg_y0 + reg_h)
 * is not a store to dst but the back-to-front step of composite.cl on acc
 * (pitch acc_pitch pixels, the region at (acc_x0, acc_y0) there), with the
 * same arithmetic:
 *     v'  = has_beta ? (beta > 0 ? v / beta : 0) : v      (beta: H*W floats)
 *     a   = clamp(v'.w, 0, 1);  acc = (v'.xyz, a) + (1 - a) acc
 * so the convolved layer is never read back from memory.  Pixels outside the
 * region are dropped.  DC_CHUNK_OUTER 0: the step is the block's final write,
 * dst is not touched.  DC_CHUNK_OUTER 1: dst holds the tile's sums (a scratch
 * plane), and once its last chunk is done the work-item sweeps its tile row by
 * row, quarter by quarter, while the sums are in L1/L2, and does the step there.
 * DC_FUSE 0 (default): the acc, beta and region arguments are not read.
 *
 * -D switches:
 *   DC_FUSE  1: the final write is the fused coombs step above; 0 (default) a store.
 *   DC_WIDE  1: ask clang for 512-bit vectors (min_vector_width(512));
 *            0 (default) leaves the compiler's choice.
 *   DC_TILE_J  j per work-item tile, a multiple of DC_BJ (default DC_BJ).
 *   DC_CHUNK_OUTER  loop order, above (default 0).
 *   DC_TRIPLE  1: L/hi/lo interleaved (stride 3) and spans; 0 (default): L alone.
 *   DC_BR, DC_BJ  register block rows (2 or 4) and j (1, 2 or 4; default 2 x 1).
 * Launched by defocus_cl.backends.cl_convolve.ConvolutionEngine (its tap step) through
 * cl_launch.CONVOLVE_SPANS.
 */
#ifndef DC_WIDE
#define DC_WIDE 0
#endif
#if DC_WIDE
#define DC_ATTR __attribute__((min_vector_width(512)))
#else
#define DC_ATTR
#endif
#ifndef DC_TRIPLE
#define DC_TRIPLE 0
#endif
#ifndef DC_FUSE
#define DC_FUSE 0
#endif
#ifndef DC_TILE_J
#define DC_TILE_J DC_BJ
#endif
#ifndef DC_CHUNK_OUTER
#define DC_CHUNK_OUTER 0
#endif
#ifndef DC_BR
#define DC_BR 2
#endif
#ifndef DC_BJ
#define DC_BJ 1
#endif

/* element stride of L in lay: 3 when hi and lo sit between (the spans path), else 1 */
#if DC_TRIPLE
#define DC_LS 3
#else
#define DC_LS 1
#endif

/* DC_EACH(M): M(R, J) for every row R < DC_BR and j J < DC_BJ of the block */
#if DC_BJ == 1
#define DC_ROWJ(M, R) M(R, 0)
#elif DC_BJ == 2
#define DC_ROWJ(M, R) M(R, 0) M(R, 1)
#elif DC_BJ == 4
#define DC_ROWJ(M, R) M(R, 0) M(R, 1) M(R, 2) M(R, 3)
#else
#error "DC_BJ must be 1, 2 or 4"
#endif
#if DC_BR == 2
#define DC_EACH(M) DC_ROWJ(M, 0) DC_ROWJ(M, 1)
#elif DC_BR == 4
#define DC_EACH(M) DC_ROWJ(M, 0) DC_ROWJ(M, 1) DC_ROWJ(M, 2) DC_ROWJ(M, 3)
#else
#error "DC_BR must be 2 or 4"
#endif

inline void dc_store(__global float4 *dst, int H, int W, int Q, int y, int j, float16 v)
{
    if (y >= H || j >= Q)
        return;
    __global float4 *d = dst + (size_t)y * W + j;
    d[0] = v.s0123;
    if (j + Q < W) d[Q] = v.s4567;
    if (j + 2 * Q < W) d[2 * Q] = v.s89ab;
    if (j + 3 * Q < W) d[3 * Q] = v.scdef;
}

/* the partial sum dc_store wrote (zeros where dc_store writes nothing) */
inline float16 dc_load(__global const float4 *dst, int H, int W, int Q, int y, int j)
{
    float16 v = (float16)(0.0f);
    if (y >= H || j >= Q)
        return v;
    __global const float4 *d = dst + (size_t)y * W + j;
    v.s0123 = d[0];
    if (j + Q < W) v.s4567 = d[Q];
    if (j + 2 * Q < W) v.s89ab = d[2 * Q];
    if (j + 3 * Q < W) v.scdef = d[3 * Q];
    return v;
}

#if DC_FUSE
/* composite.cl's coombs step for pixel (x, y) of the convolved image, value v */
inline void dc_coombs(__global float4 *acc, int acc_pitch, int acc_x0, int acc_y0,
                      __global const float *beta, int has_beta,
                      int reg_x0, int reg_y0, int reg_w, int reg_h, int W, int y, int x, float4 v)
{
    const int rx = x - reg_x0, ry = y - reg_y0;
    if (x >= W || rx < 0 || rx >= reg_w || ry < 0 || ry >= reg_h)
        return;
    if (has_beta) {
        const float b = beta[(size_t)y * W + x];
        v = (b > 0.0f) ? v / b : (float4)(0.0f);
    }
    const float a = clamp(v.w, 0.0f, 1.0f);
    __global float4 *d = acc + (size_t)(acc_y0 + ry) * acc_pitch + acc_x0 + rx;
    *d = (float4)(v.xyz, a) + (1.0f - a) * *d;
}

/* the final value of the 4 pixels of element (y, j): the coombs step of each */
inline void dc_final(__global float4 *acc, int acc_pitch, int acc_x0, int acc_y0,
                     __global const float *beta, int has_beta,
                     int reg_x0, int reg_y0, int reg_w, int reg_h, int H, int W, int Q, int y, int j, float16 v)
{
    if (y >= H || j >= Q || y < reg_y0 || y >= reg_y0 + reg_h)
        return;
#define DC_PX(k, lanes) dc_coombs(acc, acc_pitch, acc_x0, acc_y0, beta, has_beta, reg_x0, reg_y0, reg_w, reg_h, \
                                  W, y, j + (k) * Q, v.lanes)
    DC_PX(0, s0123);
    DC_PX(1, s4567);
    DC_PX(2, s89ab);
    DC_PX(3, scdef);
#undef DC_PX
}
#define DC_PUT(last, y, j, v) do { if (last) dc_final(acc, acc_pitch, acc_x0, acc_y0, beta, has_beta, reg_x0, \
        reg_y0, reg_w, reg_h, H, W, Q, y, j, v); else dc_store(dst, H, W, Q, y, j, v); } while (0)
#else
#define DC_PUT(last, y, j, v) dc_store(dst, H, W, Q, y, j, v)
#endif

/* offset of block element (R, J) from a row pointer: in hl (stride 3) / in lay (stride DC_LS) */
#define DC_O3(R, J) ((R) * p3 + 3 * (J))
#define DC_OL(R, J) ((R) * pl + DC_LS * (J))
/* a span from the hi/lo pair at block element (R, J): b, a point at hi */
#define DC_SPAN(b, a, R, J) ((b[DC_O3(R, J)] - a[DC_O3(R, J)]) + (b[DC_O3(R, J) + 1] - a[DC_O3(R, J) + 1]))

#define DC_DECL(R, J) float16 T##R##J = 0.0f; DC_DECL_S(R, J)
#if DC_TRIPLE
#define DC_DECL_S(R, J) float16 S##R##J = 0.0f;
#define DC_CHUNK_SUM(R, J) ((wsl * S##R##J + T##R##J) + wsh * S##R##J)
#else
#define DC_DECL_S(R, J)
#define DC_CHUNK_SUM(R, J) (T##R##J)
#endif

/* one chunk's spans and taps into S, T of the block at `base` (element index of (y0 + h, j0 + h)) */
#if DC_TRIPLE
#define DC_CHUNK_SPANS                                                                    \
        for (int i = s0; i < s1; ++i) {                                                   \
            int4 t = spans[i];                                                            \
            __global const float16 *b1 = hl + 3 * (base + (ptrdiff_t)t.x * pitch + t.z + 1) + 1; \
            __global const float16 *a1 = hl + 3 * (base + (ptrdiff_t)t.x * pitch + t.y) + 1;     \
            __global const float16 *b2 = hl + 3 * (base + (ptrdiff_t)t.w * pitch + t.z + 1) + 1; \
            __global const float16 *a2 = hl + 3 * (base + (ptrdiff_t)t.w * pitch + t.y) + 1;     \
            DC_EACH(DC_SP2)                                                               \
        }                                                                                 \
        for (int i = s1; i < s2; ++i) {                                                   \
            int4 t = spans[i];                                                            \
            __global const float16 *b1 = hl + 3 * (base + (ptrdiff_t)t.x * pitch + t.z + 1) + 1; \
            __global const float16 *a1 = hl + 3 * (base + (ptrdiff_t)t.x * pitch + t.y) + 1;     \
            DC_EACH(DC_SP1)                                                               \
        }
#define DC_SP2(R, J) S##R##J += DC_SPAN(b1, a1, R, J) + DC_SPAN(b2, a2, R, J);
#define DC_SP1(R, J) S##R##J += DC_SPAN(b1, a1, R, J);
#else
#define DC_CHUNK_SPANS
#endif
#define DC_CHUNK_TAPS                                                                     \
        for (int i = t0; i < t1; ++i) {                                                   \
            int8 t = taps[i];                                                             \
            float w = tapw[i];                                                            \
            __global const float16 *p0 = lay + DC_LS * (base + (ptrdiff_t)t.s0 * pitch + t.s1); \
            __global const float16 *p1 = lay + DC_LS * (base + (ptrdiff_t)t.s2 * pitch + t.s3); \
            __global const float16 *p2 = lay + DC_LS * (base + (ptrdiff_t)t.s4 * pitch + t.s5); \
            __global const float16 *p3_ = lay + DC_LS * (base + (ptrdiff_t)t.s6 * pitch + t.s7); \
            DC_EACH(DC_T4)                                                                \
        }                                                                                 \
        for (int i = t1; i < t2; ++i) {                                                   \
            int8 t = taps[i];                                                             \
            float w = tapw[i];                                                            \
            __global const float16 *p0 = lay + DC_LS * (base + (ptrdiff_t)t.s0 * pitch + t.s1); \
            __global const float16 *p1 = lay + DC_LS * (base + (ptrdiff_t)t.s2 * pitch + t.s3); \
            DC_EACH(DC_T2)                                                                \
        }                                                                                 \
        for (int i = t2; i < t3; ++i) {                                                   \
            int8 t = taps[i];                                                             \
            float w = tapw[i];                                                            \
            __global const float16 *p0 = lay + DC_LS * (base + (ptrdiff_t)t.s0 * pitch + t.s1); \
            DC_EACH(DC_T1)                                                                \
        }
#define DC_T4(R, J) T##R##J += w * ((p0[DC_OL(R, J)] + p1[DC_OL(R, J)]) + (p2[DC_OL(R, J)] + p3_[DC_OL(R, J)]));
#define DC_T2(R, J) T##R##J += w * (p0[DC_OL(R, J)] + p1[DC_OL(R, J)]);
#define DC_T1(R, J) T##R##J += w * p0[DC_OL(R, J)];

#define DC_CHUNK_RANGES(c)                                                                \
        int s0 = chunks[c].s0, s1 = chunks[c].s1, s2 = chunks[(c) + 1].s0;                \
        int t0 = chunks[c].s2, t1 = chunks[c].s3, t2 = chunks[c].s4, t3 = chunks[(c) + 1].s2; \
        (void)s0; (void)s1; (void)s2

__kernel DC_ATTR void convolve_spans(__global const float16 *lay, __global const float16 *hl,
                                     __global float4 *dst,
                                     int H, int W, int Q, int h, int pitch, int tile_rows,
                                     __global const int4 *spans, float wsh, float wsl,
                                     __global const int8 *taps, __global const float *tapw,
                                     __global const int8 *chunks, int nchunks,
                                     __global float4 *acc, int acc_pitch, int acc_x0, int acc_y0,
                                     __global const float *beta, int has_beta,
                                     int reg_x0, int reg_y0, int reg_w, int reg_h)
{
    int jt = get_global_id(0) * DC_TILE_J;
    int yt = get_global_id(1) * tile_rows;
    if (jt >= Q || yt >= H)
        return;
    int ye = yt + tile_rows < H ? yt + tile_rows : H;
    int je = jt + DC_TILE_J < Q ? jt + DC_TILE_J : Q;
    const ptrdiff_t p3 = 3 * (ptrdiff_t)pitch, pl = DC_LS * (ptrdiff_t)pitch;
    (void)p3;
#if !DC_FUSE
    (void)acc; (void)acc_pitch; (void)acc_x0; (void)acc_y0; (void)beta; (void)has_beta;
    (void)reg_x0; (void)reg_y0; (void)reg_w; (void)reg_h;
#endif
#if DC_CHUNK_OUTER
    for (int c = 0; c < nchunks; ++c) {
        DC_CHUNK_RANGES(c);
        for (int y0 = yt; y0 < ye; y0 += DC_BR)
        for (int j0 = jt; j0 < je; j0 += DC_BJ) {
            ptrdiff_t base = (ptrdiff_t)(y0 + h) * pitch + (j0 + h);
            DC_EACH(DC_DECL)
            DC_CHUNK_SPANS
            DC_CHUNK_TAPS
#define DC_OUT(R, J) { float16 v = DC_CHUNK_SUM(R, J); \
                if (c > 0) v = dc_load(dst, H, W, Q, y0 + R, j0 + J) + v; \
                dc_store(dst, H, W, Q, y0 + R, j0 + J, v); }
            DC_EACH(DC_OUT)
#undef DC_OUT
        }
    }
#if DC_FUSE
    /* the tile's final sums, still in L1/L2: the coombs step of each pixel into acc, row by
     * row and quarter by quarter (runs of DC_TILE_J consecutive pixels: streamed loads where
     * a read of acc per block element stalled the sweep, 10-15 % on PoCL at r = 8) */
    for (int y = yt; y < ye; ++y)
        for (int k = 0; k < 4; ++k)
            for (int j = jt; j < je; ++j) {
                const int x = j + k * Q;
                if (x < W)
                    dc_coombs(acc, acc_pitch, acc_x0, acc_y0, beta, has_beta, reg_x0, reg_y0, reg_w, reg_h,
                              W, y, x, dst[(size_t)y * W + x]);
            }
#endif
#else
    for (int y0 = yt; y0 < ye; y0 += DC_BR)
    for (int j0 = jt; j0 < je; j0 += DC_BJ) {
        ptrdiff_t base = (ptrdiff_t)(y0 + h) * pitch + (j0 + h);
#define DC_DTOT(R, J) float16 A##R##J = 0.0f;
        DC_EACH(DC_DTOT)
#undef DC_DTOT
        for (int c = 0; c < nchunks; ++c) {
            DC_CHUNK_RANGES(c);
            DC_EACH(DC_DECL)
            DC_CHUNK_SPANS
            DC_CHUNK_TAPS
#define DC_ADD(R, J) A##R##J += DC_CHUNK_SUM(R, J);
            DC_EACH(DC_ADD)
#undef DC_ADD
        }
#define DC_OUT(R, J) DC_PUT(1, y0 + R, j0 + J, A##R##J);
        DC_EACH(DC_OUT)
#undef DC_OUT
    }
#endif
}
