/* convolve_spans.cl -- O(r) gather convolution: row spans + fractional taps.
 *
 * Math.  out[y][x] = wspan * sum_s SPAN(y + dy_s, x + a_s .. x + b_s)
 *                  + sum_t w_t * P[y + dy_t][x + dx_t]        (zero padding)
 * SPAN is read from the compensated prefix pair (hi, lo) written by
 * convolve_prefix.cl:  (hi[c1] - hi[c0]) + (lo[c1] - lo[c0]), c1 = x+b+h+1,
 * c0 = x+a+h.  All spans share one weight (the full-coverage weight of an
 * area-coverage kernel); the host demotes other spans to taps.
 *
 * Buffers (row-major, float4 = premultiplied RGBA):
 *   src  H*W          the image (taps read it; guarded at the borders)
 *   hi, lo  (round_up(H, 2) + 2h) * pitch, pitch >= round_up(W, 16) + 2h + 1
 *   dst  H*W          output (dst != src)
 *   spans  int4 (dy, a, b, 0) per span;  taps int2 (dy, dx) + float w per tap
 *   ty, tx  bounds of |dy|, |dx| over the taps (selects the unguarded path)
 * With nspans = 0 this is the direct convolution (small or arbitrary
 * kernels, and each 1-D pass of a separable kernel); hi/lo are then not read.
 * One work-item computes a strip of 16 pixels x rows_per_item rows, 2 rows
 * at a time, with 8 float16 accumulators per table (explicit vector code is
 * what PoCL turns into AVX; scalar code runs ~15x slower).  Global size
 * (ceil(W/16), ceil(H/rows_per_item)) rounded up to the work-group; every
 * read is inside its buffer (padding or guards), every write is guarded.
 *
 * -D switches:
 *   DC_UNALIGNED_VEC  1: load/store float16 through a 16-byte aligned
 *                     typedef (one vector move on CPUs; vload16 is an
 *                     out-of-line call in PoCL 3.0); 0 (default): vload16.
 *   DC_WIDE           1: ask clang for 512-bit vectors (min_vector_width);
 *                     0 (default) leaves the compiler's choice.
 * Launched by defocus_cl.backends.cl_convolve.ConvolutionEngine._spans.
 */
#ifndef DC_UNALIGNED_VEC
#define DC_UNALIGNED_VEC 0
#endif
#ifndef DC_WIDE
#define DC_WIDE 0
#endif

#if DC_UNALIGNED_VEC
typedef float16 dc_f16u __attribute__((aligned(16)));
#define LD16(p) (*(__global const dc_f16u *)(p))
#define ST16(p, v) (*(__global dc_f16u *)(p) = (v))
#else
#define LD16(p) vload16(0, (__global const float *)(p))
#define ST16(p, v) vstore16((v), 0, (__global float *)(p))
#endif
#if DC_WIDE
#define DC_ATTR __attribute__((min_vector_width(512)))
#else
#define DC_ATTR
#endif

/* guarded load of the 4 pixels (yy, xx .. xx+3): zero outside the image */
inline float16 dc_load16_guarded(__global const float4 *src, int H, int W, int yy, int xx)
{
    float4 v[4];
    for (int k = 0; k < 4; ++k) {
        int xk = xx + k;
        bool ok = (yy >= 0) && (yy < H) && (xk >= 0) && (xk < W);
        int yc = clamp(yy, 0, H - 1), xc = clamp(xk, 0, W - 1);
        float4 t = src[(size_t)yc * W + xc];
        v[k] = ok ? t : (float4)(0.0f);
    }
    return (float16)(v[0], v[1], v[2], v[3]);
}

#define DC_SPAN(o) ((LD16(hb + (o)) - LD16(ha + (o))) + (LD16(lb + (o)) - LD16(la + (o))))

inline void dc_store_strip(__global float4 *dst, int H, int W, int y, int x0,
                           float16 a0, float16 a1, float16 a2, float16 a3)
{
    if (y >= H)
        return;
    __global float4 *d = dst + (size_t)y * W + x0;
    if (x0 + 16 <= W) {
        ST16(d, a0); ST16(d + 4, a1); ST16(d + 8, a2); ST16(d + 12, a3);
    } else {
        float4 r[16] = {a0.s0123, a0.s4567, a0.s89ab, a0.scdef, a1.s0123, a1.s4567, a1.s89ab, a1.scdef,
                        a2.s0123, a2.s4567, a2.s89ab, a2.scdef, a3.s0123, a3.s4567, a3.s89ab, a3.scdef};
        for (int i = 0; i < 16; ++i)
            if (x0 + i < W)
                d[i] = r[i];
    }
}

__kernel DC_ATTR void convolve_spans(__global const float4 *src, __global const float4 *hi,
                                     __global const float4 *lo, __global float4 *dst,
                                     int H, int W, int h, int pitch, int rows_per_item, int ty, int tx,
                                     __global const int4 *spans, int nspans, float wspan,
                                     __global const int2 *taps, __global const float *tapw, int ntaps)
{
    int x0 = get_global_id(0) * 16;
    int ys = get_global_id(1) * rows_per_item;
    if (x0 >= W || ys >= H)
        return;
    int ye = min(ys + rows_per_item, H);
    bool xin = (x0 - tx >= 0) && (x0 + 16 + tx <= W);
    for (int y0 = ys; y0 < ye; y0 += 2) {
        /* spans: S = sum of span sums (all share wspan) */
        float16 s00 = 0.0f, s01 = 0.0f, s02 = 0.0f, s03 = 0.0f;
        float16 s10 = 0.0f, s11 = 0.0f, s12 = 0.0f, s13 = 0.0f;
        size_t base = (size_t)(y0 + h) * pitch + (size_t)(x0 + h);
        for (int i = 0; i < nspans; ++i) {
            int4 t = spans[i];
            size_t r0 = (size_t)((ptrdiff_t)base + (ptrdiff_t)t.x * pitch);
            __global const float4 *hb = hi + r0 + t.z + 1, *ha = hi + r0 + t.y;
            __global const float4 *lb = lo + r0 + t.z + 1, *la = lo + r0 + t.y;
            s00 += DC_SPAN(0); s01 += DC_SPAN(4); s02 += DC_SPAN(8); s03 += DC_SPAN(12);
            hb += pitch; ha += pitch; lb += pitch; la += pitch;
            s10 += DC_SPAN(0); s11 += DC_SPAN(4); s12 += DC_SPAN(8); s13 += DC_SPAN(12);
        }
        /* fractional taps */
        float16 t00 = 0.0f, t01 = 0.0f, t02 = 0.0f, t03 = 0.0f;
        float16 t10 = 0.0f, t11 = 0.0f, t12 = 0.0f, t13 = 0.0f;
        if (xin && y0 - ty >= 0 && y0 + 1 + ty < H) {
            __global const float4 *pc = src + (size_t)y0 * W + x0;
            for (int i = 0; i < ntaps; ++i) {
                int2 t = taps[i];
                float w = tapw[i];
                __global const float4 *p = pc + (ptrdiff_t)t.x * W + t.y;
                t00 += w * LD16(p); t01 += w * LD16(p + 4); t02 += w * LD16(p + 8); t03 += w * LD16(p + 12);
                p += W;
                t10 += w * LD16(p); t11 += w * LD16(p + 4); t12 += w * LD16(p + 8); t13 += w * LD16(p + 12);
            }
        } else {
            for (int i = 0; i < ntaps; ++i) {
                int2 t = taps[i];
                float w = tapw[i];
                int yy = y0 + t.x, xx = x0 + t.y;
                t00 += w * dc_load16_guarded(src, H, W, yy, xx);
                t01 += w * dc_load16_guarded(src, H, W, yy, xx + 4);
                t02 += w * dc_load16_guarded(src, H, W, yy, xx + 8);
                t03 += w * dc_load16_guarded(src, H, W, yy, xx + 12);
                t10 += w * dc_load16_guarded(src, H, W, yy + 1, xx);
                t11 += w * dc_load16_guarded(src, H, W, yy + 1, xx + 4);
                t12 += w * dc_load16_guarded(src, H, W, yy + 1, xx + 8);
                t13 += w * dc_load16_guarded(src, H, W, yy + 1, xx + 12);
            }
        }
        dc_store_strip(dst, H, W, y0, x0, wspan * s00 + t00, wspan * s01 + t01,
                       wspan * s02 + t02, wspan * s03 + t03);
        dc_store_strip(dst, H, W, y0 + 1, x0, wspan * s10 + t10, wspan * s11 + t11,
                       wspan * s12 + t12, wspan * s13 + t13);
    }
}
