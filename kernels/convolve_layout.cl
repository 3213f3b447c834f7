/* convolve_layout.cl -- quarter-interleaved, zero-padded copy of an image and
 * its compensated (double-single) row prefix sums, for convolve_spans.cl.
 *
 * Layout.  The image (H x W float4, row-major, premultiplied RGBA) is cut
 * into 4 vertical quarters of Q = ceil(W/4) columns.  Lane k (float4 k of a
 * float16) of padded element (yp, jp) holds pixel
 *     L[yp][jp].k = P[yp - h][k*Q + jp - h]     (0 outside the image)
 * for yp in [0, rows), jp in [0, pitch): every quarter carries a halo of h
 * columns (its neighbours' pixels, or zeros at the image border) and h zero
 * rows above and below.  A tap at (dy, dx) for 4 output pixels x = k*Q + j
 * is then one aligned float16 load L[y+dy+h][j+dx+h]: no guards, no
 * cache-line splits (an unaligned float16 load split cost PoCL 2x).
 *
 * Prefix.  When `want_prefix` is non-zero, also, per lane,
 *     R[yp][jp] = sum_{jp' < jp} L[yp][jp']      (exclusive prefix)
 * as an unevaluated sum hi + lo of float16 with |lo| <= ulp(hi)/2 (TwoSum
 * every element, the running pair renormalised every 8 elements, each
 * stored pair renormalised).  A span over output columns j+a .. j+b is
 *     (hi[j+b+h+1] - hi[j+a+h]) + (lo[j+b+h+1] - lo[j+a+h]),
 * whose hi difference is exact (Sterbenz) whenever it cancels: float32
 * relative accuracy next to HDR highlights (a plain float32 running sum is
 * 30-100 % wrong there), and exactly 0 where the data are 0.
 *
 * Buffers: src: the H x W image inside a larger row-major float4 array, row y
 * at src + src_origin + y * src_pitch (pixels; a window of a host layer read
 * in place, or the whole image: src_origin 0, src_pitch W); lay: rows*pitch
 * float16, or with want_prefix
 * rows*pitch triples (L, hi, lo) of float16, interleaved: element e of L is
 * lay[3e], of hi lay[3e + 1], of lo lay[3e + 2] (a span end, its hi and lo
 * and the fractional taps beside it share pages and neighbouring lines:
 * ~20 % faster at r >= 32 than three separate images).  Launch: 1-D, one work-item per padded row,
 * global size >= rows (guarded).
 * -D switches:
 *   DC_NT  1: non-temporal stores (__builtin_nontemporal_store: the layout is
 *          written once and exceeds the caches; skips the read-for-ownership
 *          of every line written); 0 (default): plain stores (GPUs).
 * Launched by defocus_cl.backends.cl_convolve.ConvolutionEngine (its layout step) through
 * cl_launch.CONVOLVE_LAYOUT.
 */

#define DC_TWO_SUM(a, b, s, e) do { s = (a) + (b); float16 bb_ = s - (a); \
    e = ((a) - (s - bb_)) + ((b) - bb_); } while (0)

#ifndef DC_NT
#define DC_NT 0
#endif
#if DC_NT
#define DC_ST(p, v) __builtin_nontemporal_store((v), (p))
#else
#define DC_ST(p, v) (*(p) = (v))
#endif

inline float4 dc_pix(__global const float4 *row, int W, int x)
{
    int xc = x < 0 ? 0 : (x >= W ? W - 1 : x);
    float4 v = row[xc];
    return (x >= 0 && x < W) ? v : (float4)(0.0f);
}

__kernel void convolve_layout(__global const float4 *src, const int src_pitch, const long src_origin,
                              __global float16 *lay,
                              int H, int W, int Q, int h, int pitch, int rows,
                              int want_prefix)
{
    int yp = get_global_id(0);
    if (yp >= rows)
        return;
    int y = yp - h;
    /* want_prefix: lay, hi, lo of element j interleaved (stride 3) */
    int st = want_prefix ? 3 : 1;
    __global float16 *pd = lay + (size_t)yp * pitch * st;
    /* with want_prefix, hi and lo of element j follow its L: pd[3j + 1], pd[3j + 2] */
    __global float16 *ph = pd + 1;
    __global float16 *pl = pd + 2;
    if (y < 0 || y >= H) {
        for (int j = 0; j < pitch; ++j) {
            DC_ST(pd + st * j, (float16)(0.0f));
            if (want_prefix) {
                DC_ST(ph + 3 * j, (float16)(0.0f));
                DC_ST(pl + 3 * j, (float16)(0.0f));
            }
        }
        return;
    }
    __global const float4 *row = src + src_origin + (ptrdiff_t)y * src_pitch;
    float16 s = (float16)(0.0f), c = (float16)(0.0f);
    for (int j0 = 0; j0 < pitch; j0 += 8) {
        int n = pitch - j0 < 8 ? pitch - j0 : 8;
        for (int t = 0; t < n; ++t) {
            int j = j0 + t;
            int x = j - h;
            float16 v = (float16)(dc_pix(row, W, x), dc_pix(row, W, x + Q),
                                  dc_pix(row, W, x + 2 * Q), dc_pix(row, W, x + 3 * Q));
            if (want_prefix) {
                float16 sh, sl;
                DC_TWO_SUM(s, c, sh, sl);
                DC_ST(ph + 3 * j, sh);
                DC_ST(pl + 3 * j, sl);
                float16 u, e;
                DC_TWO_SUM(s, v, u, e);
                s = u;
                c += e;
            }
            DC_ST(pd + st * j, v);
        }
        if (want_prefix) {
            float16 nh, nl;
            DC_TWO_SUM(s, c, nh, nl);
            s = nh;
            c = nl;
        }
    }
}
