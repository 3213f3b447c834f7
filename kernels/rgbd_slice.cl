/* RGB-D slicing, the per-pixel pass (defocus_cl.rgbd_device): every pixel's two levels and
 * the weights of their shares (Slicing.assign and the shares of rgbd._host_maps, the same
 * float64 operations in the same order, so the same bits), whether it is opaque, whether it
 * is on a depth edge, and which of its two shares is non-zero; then, per tile and per row and
 * column, a bit per level present.
 *
 * No contraction: a fused multiply-add would round differently from the host's two roundings.
 * RGBD_PIX_DOUBLE: the photo is float64 (else float32); its alpha is read as the host reads it.
 * The edge split (rgbd_edges.cl) runs first where it is on: rgbd_maps then reads its pixels.
 */
#pragma OPENCL EXTENSION cl_khr_fp64 : enable
#pragma OPENCL FP_CONTRACT OFF

#ifdef RGBD_PIX_DOUBLE
typedef double pix_t;
typedef double4 pix4_t;
#else
typedef float pix_t;
typedef float4 pix4_t;
#endif

/* how many of the n ascending values a[] are <= c (numpy's searchsorted, side="right"): a loop
 * of the same length for every pixel, so that neighbouring work-items run it together */
static int count_le(__global const double *a, const int n, const double c)
{
    int k = 0;
    for (int q = 0; q < n; q++)
        k += a[q] <= c;
    return k;
}

/* any of the four float32 channels of p * w non-zero (-0.0 counts as zero, NaN as non-zero) */
static int share_nonzero(const float4 p, const float w)
{
    const float4 s = p * w;
    return s.x != 0.0f || s.y != 0.0f || s.z != 0.0f || s.w != 0.0f;
}

/* One work-item per pixel (x, y).  levels/snapped: the n levels; first/last/lower/upper: per
 * cluster its first and last level and its smallest and largest value (nc clusters); edge_step:
 * one value, 2 tolerance (a buffer: a float64 scalar argument is not portable). */
__kernel void rgbd_maps(__global const double *coc, __global const pix_t *rgba,
                        __global const double *levels, __global const uchar *snapped,
                        __global const int *first, __global const int *last,
                        __global const double *lower, __global const double *upper,
                        const int nc, const int n, __global const double *edge_step, const int window,
                        const int W, const int H, __global const uchar *busy, const int tile,
                        const int tiles_x,
                        __global char *front, __global char *back, __global float *t32,
                        __global float *gain32, __global uchar *opaque, __global uchar *edge,
                        __global uchar *nonzero, __global const uchar *done, const int use_done,
                        __global float *rgba32, const int write32)
{
    const int x = get_global_id(0), y = get_global_id(1);
    if (x >= W || y >= H)
        return;
    const size_t p = (size_t)y * W + x;
    const double c = coc[p];
    /* Slicing.assign */
    const int k = clamp(count_le(lower, nc, c) - 1, 0, nc - 1);
    const int f = first[k], l = last[k];
    const int i = min(max(count_le(levels, n, c) - 1, f), max(l - 1, f));
    const int j = min(i + 1, l);
    const int run = (j > i) && !snapped[i];
    double t = run ? (c - levels[i]) / (levels[j] - levels[i]) : 0.0;
    t = fmin(fmax(t, 0.0), 1.0);
    int fr = (run && t >= 1.0) ? j : i;
    int bk = (run && t > 0.0 && t < 1.0) ? j : fr;
    if (bk == fr)
        t = 0.0;
    if (c > upper[k] && k + 1 < nc) {   /* a value in a gap between clusters: the nearest level, whole */
        const int nxt = first[k + 1];
        const int g = fabs(levels[nxt] - c) < fabs(c - levels[l]) ? nxt : l;
        fr = g;
        bk = g;
        t = 0.0;
    }
    /* the shares: the back level's weight, P t / (1 - a (1 - t)) over P.  A pixel the edge
     * split gave to its far surface (done) is read from the float32 photo it wrote; every other
     * one is written there where the slices need a float32 copy of the photo (write32). */
    const int split = use_done && done[p] == 2;
#ifdef RGBD_PIX_DOUBLE
    const pix4_t pp = split ? convert_double4(vload4(p, rgba32)) : vload4(p, rgba);
#else
    const pix4_t pp = split ? vload4(p, rgba32) : vload4(p, rgba);
#endif
    if (write32 && !split)
        vstore4(convert_float4(pp), p, rgba32);
    const double alpha = (double)pp.w;
    const double denom = 1.0 - alpha * (1.0 - t);
    const double back_alpha = denom > 0.0 ? alpha * t / denom : 1.0;
    const double gain = alpha > 0.0 ? back_alpha / alpha : 0.0;
    const float tf = (float)t, gf = (float)gain;
    front[p] = (char)fr;
    back[p] = (char)bk;
    t32[p] = tf;
    gain32[p] = gf;
    opaque[p] = alpha >= 1.0;
    /* a depth edge: c rises by more than edge_step within `window` px (edges replicated).  Only
     * a busy tile (rgbd_edges.cl's rgbd_edge_busy: its radii and its neighbours' span more than
     * edge_step) can hold one, so the window is read there only. */
    int e = 0;
    if (busy[(size_t)(y / tile) * tiles_x + x / tile]) {
        double hi = c;
        for (int dy = -window; dy <= window; dy++) {
            const size_t row = (size_t)clamp(y + dy, 0, H - 1) * W;
            for (int dx = -window; dx <= window; dx++)
                hi = fmax(hi, coc[row + clamp(x + dx, 0, W - 1)]);
        }
        e = (hi - c) > edge_step[0];
    }
    edge[p] = (uchar)e;
    /* which shares are non-zero, on the float32 photo the slices are made of */
    const float4 px = convert_float4(pp);
    nonzero[p] = (uchar)(share_nonzero(px, 1.0f - tf) | ((bk != fr && share_nonzero(px, gf)) << 1));
}

/* One work-item per tile of `tile` px: a bit per level that is a front or back level there. */
__kernel void rgbd_tile_bits(__global const char *front, __global const char *back, const int W,
                             const int H, const int tile, const int tiles_x, const int tiles_y,
                             __global ulong *bits)
{
    const int tx = get_global_id(0), ty = get_global_id(1);
    if (tx >= tiles_x || ty >= tiles_y)
        return;
    ulong b = 0;
    const int y1 = min(H, (ty + 1) * tile), x1 = min(W, (tx + 1) * tile);
    for (int y = ty * tile; y < y1; y++) {
        const size_t row = (size_t)y * W;
        for (int x = tx * tile; x < x1; x++)
            b |= ((ulong)1 << front[row + x]) | ((ulong)1 << back[row + x]);
    }
    bits[(size_t)ty * tiles_x + tx] = b;
}

/* One work-item per row (axis 0) or column (axis 1): a bit per level whose share is non-zero
 * in it. */
__kernel void rgbd_share_bits(__global const char *front, __global const char *back,
                              __global const uchar *nonzero, const int W, const int H, const int axis,
                              __global ulong *bits)
{
    const int q = get_global_id(0);
    const int count = axis == 0 ? H : W, len = axis == 0 ? W : H;
    if (q >= count)
        return;
    ulong b = 0;
    for (int r = 0; r < len; r++) {
        const size_t p = axis == 0 ? (size_t)q * W + r : (size_t)r * W + q;
        const uchar nz = nonzero[p];
        if (nz & 1)
            b |= (ulong)1 << front[p];
        if (nz & 2)
            b |= (ulong)1 << back[p];
    }
    bits[q] = b;
}

/* The clusters of coc_slices without a sort: work-item q of Q reads pixels q, q + Q, ... and
 * keeps, per bin k of width `width` from origin[0] (k = floor((c - origin) / width), clamped
 * to 0..nb - 1), the least and the greatest finite radius it saw, in lo/hi[k * Q + q] (+inf /
 * -inf where none).  Bins of half the largest gap within a cluster hold no gap that breaks
 * one, and bins follow the values' order, so the clusters are runs of bins (docs/rgbd.md §6). */
__kernel void rgbd_bin_range(__global const double *coc, const int n, __global const double *origin,
                             __global const double *width, const int nb, __global double *lo,
                             __global double *hi)
{
    const int q = get_global_id(0), Q = get_global_size(0);
    for (int k = 0; k < nb; k++) {
        lo[(size_t)k * Q + q] = INFINITY;
        hi[(size_t)k * Q + q] = -INFINITY;
    }
    const double o = origin[0], w = width[0];
    for (int p = q; p < n; p += Q) {
        const double c = coc[p];
        if (!isfinite(c))
            continue;
        const int k = nb > 1 ? clamp((int)floor((c - o) / w), 0, nb - 1) : 0;
        const size_t s = (size_t)k * Q + q;
        lo[s] = fmin(lo[s], c);
        hi[s] = fmax(hi[s], c);
    }
}
