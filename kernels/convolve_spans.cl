/* convolve_spans.cl -- O(r) gather convolution: row spans + fractional taps.
 *
 * Math.  out[y][x] = sum_s wspan * SPAN(y + dy_s; x + a_s .. x + b_s)
 *                  + sum_t w_t * P[y + dy_t][x + dx_t]        (zero padding)
 * with SPAN read from the compensated prefix pair of convolve_layout.cl:
 *     (hi[c1] - hi[c0]) + (lo[c1] - lo[c0]),  c1 = j+b+h+1, c0 = j+a+h,
 * DC_TRIPLE 1 (the spans path): L, hi and lo interleaved in one buffer,
 * lay = hl, element e of L at [3e], of hi at [3e + 1], of lo at [3e + 2];
 * DC_TRIPLE 0 (taps only): lay is L alone, hl is not read and there are no
 * spans (the span loop is compiled out).
 * All spans share one weight (the full-coverage weight of an area-coverage
 * kernel: the host demotes other spans to taps).  With nspans = 0 this is
 * the direct convolution (small or arbitrary kernels, and each 1-D pass of
 * a separable kernel); hi/lo are then not read.
 *
 * Buffers.  lay, hl: the quarter-interleaved padded layout of
 * convolve_layout.cl, rows*pitch elements of float16 (lane k of element (yp, jp) is
 * pixel (yp - h, k*Q + jp - h)), rows >= round_up(H, 4) + 2h, pitch >=
 * round_up(Q, 4) + 2h + 1.  dst: H*W float4, row-major (dst != src).
 * spans: int4 (dy, a, b, 0); taps: int2 (dy, dx) and float w, |dy|,|dx| <= h.
 *
 * Work.  The register block is 4 consecutive j (16 pixels, 4 per quarter)
 * x 4 rows, 16 float16 accumulators (more hide the FMA latency; fewer halve
 * the speed): explicit float16 code is what PoCL turns into full-width AVX.
 * One work-item owns a tile of 4*DC_TILE_JB j x tile_rows rows (both
 * multiples of 4) and runs the kernel rows in chunks (`chunks`: int2 (first
 * span, first tap) of each chunk, nchunks + 1 entries; spans and taps sorted
 * by dy), so the input rows live between reuses are (chunk + 3), not 2r + 4:
 *   DC_CHUNK_OUTER 0: band (4 rows) by band; within a band chunk by chunk,
 *                     sweeping the tile's j; partial sums between chunks in
 *                     private memory (DC_TILE_JB > 1) or dst (DC_TILE_JB 1);
 *   DC_CHUNK_OUTER 1: chunk by chunk, each swept over all the tile's bands
 *                     (consecutive bands share chunk - 1 input rows);
 *                     partial sums in dst.
 * dst holds only this work-item's own partial sums (tiles do not overlap),
 * so no synchronisation is needed.  Every read is inside the padded buffers
 * (rows < round_up(H, 4) + 2h, columns < round_up(Q, 4) + 2h + 1); every
 * write is guarded.  Global size (ceil(Q / (4*DC_TILE_JB)), ceil(H /
 * tile_rows)) rounded up to the work-group.
 *
 * -D switches:
 *   DC_WIDE  1: ask clang for 512-bit vectors (min_vector_width(512));
 *            0 (default) leaves the compiler's choice (256-bit on AVX-512
 *            CPUs, which halves throughput here).
 *   DC_TILE_JB  j blocks of 4 per work-item tile (default 1: the GPU shape).
 *   DC_CHUNK_OUTER  loop order, above (default 0).
 *   DC_TRIPLE  1: L/hi/lo interleaved (stride 3), above; 0 (default): L alone.
 * Launched by defocus_cl.backends.cl_convolve.ConvolutionEngine._taps.
 */
#ifndef DC_WIDE
#define DC_WIDE 0
#endif
#if DC_WIDE
#define DC_ATTR __attribute__((min_vector_width(512)))
#else
#define DC_ATTR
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

#ifndef DC_TRIPLE
#define DC_TRIPLE 0
#endif
/* element stride of L in lay: 3 when hi and lo sit between (the spans path), else 1 */
#if DC_TRIPLE
#define DC_LS 3
#else
#define DC_LS 1
#endif
/* a span from the hi/lo pair after element g (stride 3: L, hi, lo) */
#define DC_SPAN(g) ((hb[3 * (g)] - ha[3 * (g)]) + (hb[3 * (g) + 1] - ha[3 * (g) + 1]))

#ifndef DC_TILE_JB
#define DC_TILE_JB 1
#endif
#ifndef DC_CHUNK_OUTER
#define DC_CHUNK_OUTER 0
#endif

__kernel DC_ATTR void convolve_spans(__global const float16 *lay, __global const float16 *hl,
                                     __global float4 *dst,
                                     int H, int W, int Q, int h, int pitch, int tile_rows,
                                     __global const int4 *spans, float wspan,
                                     __global const int2 *taps, __global const float *tapw,
                                     __global const int2 *chunks, int nchunks)
{
    int jt = get_global_id(0) * (4 * DC_TILE_JB);
    int yt = get_global_id(1) * tile_rows;
    if (jt >= Q || yt >= H)
        return;
    int ye = yt + tile_rows < H ? yt + tile_rows : H;
    int njb = (Q - jt + 3) / 4 < DC_TILE_JB ? (Q - jt + 3) / 4 : DC_TILE_JB;
#if DC_TILE_JB > 1 && !DC_CHUNK_OUTER
    /* partial sums of the tile's 4-row band between kernel-row chunks
     * (private memory: L1 on CPUs) */
    float16 acc[DC_TILE_JB * 16];
#endif
#if DC_CHUNK_OUTER
    for (int c = 0; c < nchunks; ++c)
    for (int y0 = yt; y0 < ye; y0 += 4) {
#else
    for (int y0 = yt; y0 < ye; y0 += 4)
    for (int c = 0; c < nchunks; ++c) {
#endif
        int s0 = chunks[c].x, s1 = chunks[c + 1].x;
        int t0 = chunks[c].y, t1 = chunks[c + 1].y;
        for (int jb = 0; jb < njb; ++jb) {
        int j0 = jt + 4 * jb;
        ptrdiff_t base = (ptrdiff_t)(y0 + h) * pitch + (j0 + h);
        /* 16 accumulators: 4 rows x 4 j (each j = 4 pixels, one per quarter) */
        float16 a00 = 0.0f, a01 = 0.0f, a02 = 0.0f, a03 = 0.0f;
        float16 a10 = 0.0f, a11 = 0.0f, a12 = 0.0f, a13 = 0.0f;
        float16 a20 = 0.0f, a21 = 0.0f, a22 = 0.0f, a23 = 0.0f;
        float16 a30 = 0.0f, a31 = 0.0f, a32 = 0.0f, a33 = 0.0f;
#if DC_TILE_JB > 1 && !DC_CHUNK_OUTER
        __private float16 *ap = acc + 16 * jb;
        if (c > 0) {
            a00 = ap[0]; a01 = ap[1]; a02 = ap[2]; a03 = ap[3];
            a10 = ap[4]; a11 = ap[5]; a12 = ap[6]; a13 = ap[7];
            a20 = ap[8]; a21 = ap[9]; a22 = ap[10]; a23 = ap[11];
            a30 = ap[12]; a31 = ap[13]; a32 = ap[14]; a33 = ap[15];
        }
#else
        if (c > 0) {
#define DC_IROW(Y, A0, A1, A2, A3) \
            A0 = dc_load(dst, H, W, Q, Y, j0); A1 = dc_load(dst, H, W, Q, Y, j0 + 1); \
            A2 = dc_load(dst, H, W, Q, Y, j0 + 2); A3 = dc_load(dst, H, W, Q, Y, j0 + 3)
            DC_IROW(y0, a00, a01, a02, a03);
            DC_IROW(y0 + 1, a10, a11, a12, a13);
            DC_IROW(y0 + 2, a20, a21, a22, a23);
            DC_IROW(y0 + 3, a30, a31, a32, a33);
#undef DC_IROW
        }
#endif
#if DC_TRIPLE  /* spans exist only on the spans path (the taps-only paths pass none) */
        for (int i = s0; i < s1; ++i) {
            int4 t = spans[i];
            ptrdiff_t r0 = base + (ptrdiff_t)t.x * pitch;
            __global const float16 *hb = hl + 3 * (r0 + t.z + 1) + 1;
            __global const float16 *ha = hl + 3 * (r0 + t.y) + 1;
#define DC_SROW(A0, A1, A2, A3) \
            A0 += wspan * DC_SPAN(0); A1 += wspan * DC_SPAN(1); \
            A2 += wspan * DC_SPAN(2); A3 += wspan * DC_SPAN(3); \
            hb += 3 * pitch; ha += 3 * pitch
            DC_SROW(a00, a01, a02, a03);
            DC_SROW(a10, a11, a12, a13);
            DC_SROW(a20, a21, a22, a23);
            DC_SROW(a30, a31, a32, a33);
#undef DC_SROW
        }
#endif
        for (int i = t0; i < t1; ++i) {
            int2 t = taps[i];
            float w = tapw[i];
            __global const float16 *p = lay + DC_LS * (base + (ptrdiff_t)t.x * pitch + t.y);
#define DC_TROW(A0, A1, A2, A3) \
            A0 += w * p[0]; A1 += w * p[DC_LS]; A2 += w * p[2 * DC_LS]; A3 += w * p[3 * DC_LS]; \
            p += DC_LS * pitch
            DC_TROW(a00, a01, a02, a03);
            DC_TROW(a10, a11, a12, a13);
            DC_TROW(a20, a21, a22, a23);
            DC_TROW(a30, a31, a32, a33);
#undef DC_TROW
        }
#if DC_TILE_JB > 1 && !DC_CHUNK_OUTER
        if (c + 1 < nchunks) {
            ap[0] = a00; ap[1] = a01; ap[2] = a02; ap[3] = a03;
            ap[4] = a10; ap[5] = a11; ap[6] = a12; ap[7] = a13;
            ap[8] = a20; ap[9] = a21; ap[10] = a22; ap[11] = a23;
            ap[12] = a30; ap[13] = a31; ap[14] = a32; ap[15] = a33;
            continue;
        }
#endif
#define DC_OROW(Y, A0, A1, A2, A3) \
        dc_store(dst, H, W, Q, Y, j0, A0); dc_store(dst, H, W, Q, Y, j0 + 1, A1); \
        dc_store(dst, H, W, Q, Y, j0 + 2, A2); dc_store(dst, H, W, Q, Y, j0 + 3, A3)
        DC_OROW(y0, a00, a01, a02, a03);
        DC_OROW(y0 + 1, a10, a11, a12, a13);
        DC_OROW(y0 + 2, a20, a21, a22, a23);
        DC_OROW(y0 + 3, a30, a31, a32, a33);
#undef DC_OROW
        }
    }
}
