/* convolve_prefix.cl -- compensated (double-single) row prefix sums.
 *
 * Math.  For every padded row yp in [0, rows) (image row y = yp - h, rows
 * outside the image are all zero) and padded column j in [0, pitch):
 *
 *     R[yp][j] = sum_{x < j - h} P[y][x]          (exclusive prefix, zero padded)
 *
 * stored as an unevaluated sum hi + lo of two float32 (|lo| <= ulp(hi)/2).
 * A row span sum over image columns [x + a, x + b] is then
 *
 *     (hi[x+b+h+1] - hi[x+a+h]) + (lo[x+b+h+1] - lo[x+a+h])
 *
 * where the hi difference is exact (Sterbenz) whenever it would cancel, so
 * the span keeps float32 relative accuracy even next to HDR highlights
 * (a plain float32 prefix is 30-100 % wrong there).  Where P is zero over a
 * span both pairs are bit-identical and the span is exactly 0.
 *
 * Accumulation: TwoSum error-free addition every pixel, the running pair is
 * renormalised every 8 pixels (keeps the dependency chain short) and every
 * stored pair is renormalised with TwoSum.
 *
 * Buffers.  src: H*W float4, row-major (premultiplied RGBA).  hi, lo:
 * rows*pitch float4, row-major, row yp = image row yp - h.
 * Launch: 1-D, one work-item per padded row, global size >= rows (guarded).
 *
 * -D switches: none.
 * Launched by defocus_cl.backends.cl_convolve.ConvolutionEngine._prefix.
 */

#define DC_TWO_SUM(a, b, s, e) do { s = (a) + (b); float4 bb_ = s - (a); \
    e = ((a) - (s - bb_)) + ((b) - bb_); } while (0)

__kernel void convolve_prefix(__global const float4 *src, __global float4 *hi_out,
                              __global float4 *lo_out, int H, int W, int h,
                              int pitch, int rows)
{
    int yp = get_global_id(0);
    if (yp >= rows)
        return;
    int y = yp - h;
    __global float4 *ph = hi_out + (size_t)yp * pitch;
    __global float4 *pl = lo_out + (size_t)yp * pitch;
    if (y < 0 || y >= H) {
        for (int j = 0; j < pitch; ++j) {
            ph[j] = (float4)(0.0f);
            pl[j] = (float4)(0.0f);
        }
        return;
    }
    __global const float4 *row = src + (size_t)y * W;
    /* columns j <= h: prefix of nothing */
    int j = 0;
    int jmax_zero = min(h, pitch - 1);
    for (; j <= jmax_zero; ++j) {
        ph[j] = (float4)(0.0f);
        pl[j] = (float4)(0.0f);
    }
    /* j in (h, h + W]: R[j] = sum_{x < j-h}; after the image the row total */
    float4 s = (float4)(0.0f), c = (float4)(0.0f);
    int x = 0;
    while (j < pitch) {
        int n = min(8, min(W - x, pitch - j));
        if (n <= 0)
            break;
        for (int k = 0; k < n; ++k) {
            float4 v = row[x + k];
            float4 t, e;
            DC_TWO_SUM(s, v, t, e);
            s = t;
            c += e;
            float4 sh, sl;
            DC_TWO_SUM(s, c, sh, sl);
            ph[j + k] = sh;
            pl[j + k] = sl;
        }
        float4 nh, nl;
        DC_TWO_SUM(s, c, nh, nl);
        s = nh;
        c = nl;
        x += n;
        j += n;
    }
    for (; j < pitch; ++j) {
        ph[j] = s;
        pl[j] = c;
    }
}
