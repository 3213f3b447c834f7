/* The push-pull fill of RGB-D slicing (defocus_cl.rgbd_device.push_pull): the pyramid of
 * _rgbd_masks._push_pull, a kernel per level, in float32 with the host's operations in the
 * host's order (no contraction; divisions correctly rounded where the device offers it), so
 * its pixels are the host's.
 *
 * A level is four planes of h x w floats: the weighted colours S0, S1, S2 and the weight W
 * (level 0 is made by rgbd_masks.cl's rgbd_fill_sources); a fill (`val`) is three planes.
 * The last step up, to level 0, is made only where the fill is laid (rgbd_fill_up).
 */
#pragma OPENCL FP_CONTRACT OFF

/* The next level: means of 2 x 2 blocks (zero beyond an odd edge), ((a + b) + c) + d then a
 * quarter, as the host sums them. */
__kernel void rgbd_pp_halve(__global const float *src, const int h, const int w, __global float *dst,
                            const int h2, const int w2)
{
    const int x = get_global_id(0), y = get_global_id(1);
    if (x >= w2 || y >= h2)
        return;
    const int down = 2 * y + 1 < h, right = 2 * x + 1 < w;
    const size_t n = (size_t)h * w;
    const size_t n2 = (size_t)h2 * w2;
    const size_t p = (size_t)(2 * y) * w + 2 * x;
    for (int k = 0; k < 4; k++) {
        __global const float *s = src + k * n;
        const float x00 = s[p];
        const float x10 = down ? s[p + w] : 0.0f;
        const float x01 = right ? s[p + 1] : 0.0f;
        const float x11 = down && right ? s[p + w + 1] : 0.0f;
        dst[k * n2 + (size_t)y * w2 + x] = 0.25f * (((x00 + x10) + x01) + x11);
    }
}

/* The coarsest level with no hole: val_k = S_k / W. */
__kernel void rgbd_pp_top(__global const float *lvl, const int n, __global float *val)
{
    const int p = get_global_id(0);
    if (p >= n)
        return;
    const float w = lvl[(size_t)3 * n + p];
    for (int k = 0; k < 3; k++)
        val[(size_t)k * n + p] = w > 0.0f ? lvl[(size_t)k * n + p] / w : 0.0f;
}

/* The coarse fill upsampled to h rows, the first half of the host's smooth_up: repeated,
 * then [1 2 1] / 4 along the columns (edges replicated; fewer than 3 rows: as repeated).  A
 * row of it depends on the fine column only through its coarse one, so it is kept at the
 * coarse width: rows (3, h, wc). */
__kernel void rgbd_pp_rows(__global const float *coarse, const int hc, const int wc, const int h,
                           __global float *rows)
{
    const int jc = get_global_id(0), i = get_global_id(1);
    if (jc >= wc || i >= h)
        return;
    const size_t nc = (size_t)hc * wc;
    const size_t n = (size_t)h * wc;
    for (int k = 0; k < 3; k++) {
        __global const float *v = coarse + k * nc;
        const float c = v[(size_t)(i / 2) * wc + jc];
        float y = c;
        if (h >= 3) {
            const float u = v[(size_t)(max(i - 1, 0) / 2) * wc + jc];
            const float l = v[(size_t)(min(i + 1, h - 1) / 2) * wc + jc];
            y = 0.25f * (u + l) + 0.5f * c;
        }
        rows[k * n + (size_t)i * wc + jc] = y;
    }
}

/* Up one level: a pixel keeps its own mean in proportion to its weight (clamped to 1) and
 * takes the coarser fill for the rest, upsampled (rgbd_pp_rows, then [1 2 1] / 4 along the
 * row, edges replicated; fewer than 3 columns: as repeated). */
__kernel void rgbd_pp_up(__global const float *lvl, const int h, const int w, __global const float *rows,
                         const int wc, __global float *val)
{
    const int j = get_global_id(0), i = get_global_id(1);
    if (j >= w || i >= h)
        return;
    const size_t n = (size_t)h * w;
    const size_t nr = (size_t)h * wc;
    const size_t p = (size_t)i * w + j;
    const size_t r = (size_t)i * wc;
    const float wt = lvl[3 * n + p];
    const float a = fmin(fmax(wt, 0.0f), 1.0f);
    const int pos = wt > 0.0f;
    const float inv = pos ? wt : 1.0f;
    const int jl = max(j - 1, 0) / 2, jm = j / 2, jr = min(j + 1, w - 1) / 2;
    for (int k = 0; k < 3; k++) {
        __global const float *y = rows + k * nr + r;
        const float own = pos ? lvl[k * n + p] / inv : 0.0f;
        const float up = w >= 3 ? 0.25f * (y[jl] + y[jr]) + 0.5f * y[jm] : y[jm];
        val[k * n + p] = a * own + (1.0f - a) * up;
    }
}

/* Whether a level has holes (a weight <= 0), without a wait per level: work-item q of Q reads
 * the weights q, q + Q, ... of the level's n and writes holes[base + q]. */
__kernel void rgbd_pp_holes(__global const float *lvl, const int n, const int base, const int Q,
                            __global uchar *holes)
{
    const int q = get_global_id(0);
    if (q >= Q)
        return;
    uchar any = 0;
    for (int p = q; p < n; p += Q)
        any |= lvl[(size_t)3 * n + p] <= 0.0f;
    holes[base + q] = any;
}

/* The last step up (rgbd_pp_up, the same operations) only where the fill is laid: one
 * work-item per pixel of the hh x hw box of the hidden pixels, at (oy, ox) in level 0 (lvl,
 * h x w) and at (my0, mx0) in the mask plane pw px wide (rgbd_masks.cl: bit 0 hidden).  `fill`:
 * rgbd_pp_rows of level 1 at level 0's h rows (wc wide), or, where up is 0 (a level 0 with no
 * coarser level), level 0's own fill.  Out: the fill, opaque, where the pixel is hidden (zero
 * elsewhere: the slice reads only those). */
__kernel void rgbd_fill_up(__global const float *lvl, const int h, const int w, __global const float *fill,
                           const int wc, const int up, const int oy, const int ox, __global const uchar *masks,
                           const int pw, const int my0, const int mx0, const int hh, const int hw,
                           __global float *out)
{
    const int x = get_global_id(0), y = get_global_id(1);
    if (x >= hw || y >= hh)
        return;
    const size_t o = (size_t)y * hw + x;
    if (!(masks[(size_t)(my0 + y) * pw + (mx0 + x)] & 1)) {
        vstore4((float4)(0.0f), o, out);
        return;
    }
    const int i = oy + y, j = ox + x;
    const size_t n = (size_t)h * w;
    const size_t p = (size_t)i * w + j;
    float v[3];
    if (!up) {
        for (int k = 0; k < 3; k++)
            v[k] = fill[k * n + p];
    } else {
        const size_t nr = (size_t)h * wc;
        const size_t r = (size_t)i * wc;
        const float wt = lvl[3 * n + p];
        const float a = fmin(fmax(wt, 0.0f), 1.0f);
        const int pos = wt > 0.0f;
        const float inv = pos ? wt : 1.0f;
        const int jl = max(j - 1, 0) / 2, jm = j / 2, jr = min(j + 1, w - 1) / 2;
        for (int k = 0; k < 3; k++) {
            __global const float *yy = fill + k * nr + r;
            const float own = pos ? lvl[k * n + p] / inv : 0.0f;
            const float u = w >= 3 ? 0.25f * (yy[jl] + yy[jr]) + 0.5f * yy[jm] : yy[jm];
            v[k] = a * own + (1.0f - a) * u;
        }
    }
    vstore4((float4)(v[0], v[1], v[2], 1.0f), o, out);
}
