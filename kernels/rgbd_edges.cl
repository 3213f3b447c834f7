/* RGB-D slicing, the edge split of the device path (defocus_cl.rgbd_device.device_split): the
 * mixed pixels of _matte.split_edges, found and split with its float64 operations in its order
 * (no contraction; sums of three in NumPy's order, ((a + b) + c); its clip, minimum and maximum),
 * so the same pixels split and the same colours.
 *
 * The W x H frame: radii coc (float64, changed in place at the split pixels by rgbd_edge_apply),
 * the photo rgba (float32, or float64 with RGBD_PIX_DOUBLE; its alpha read as the host reads it).
 * consts: [2 tolerance, the least contrast that splits] (a buffer: a float64 scalar argument is
 * not portable).  Tiles of `tile` px, tiles_x across.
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

/* One work-item per tile: the least and the greatest radius in it. */
__kernel void rgbd_edge_tiles(__global const double *coc, const int W, const int H, const int tile,
                              const int tiles_x, const int tiles_y, __global double *tmin, __global double *tmax)
{
    const int tx = get_global_id(0), ty = get_global_id(1);
    if (tx >= tiles_x || ty >= tiles_y)
        return;
    const int y1 = min(H, (ty + 1) * tile), x1 = min(W, (tx + 1) * tile);
    double lo = INFINITY, hi = -INFINITY;
    for (int y = ty * tile; y < y1; y++) {
        const size_t row = (size_t)y * W;
        for (int x = tx * tile; x < x1; x++) {
            lo = fmin(lo, coc[row + x]);
            hi = fmax(hi, coc[row + x]);
        }
    }
    tmin[(size_t)ty * tiles_x + tx] = lo;
    tmax[(size_t)ty * tiles_x + tx] = hi;
}

/* One work-item per tile: whether the radii of it and its eight neighbours (edges replicated)
 * span more than 2 tolerance (only such tiles can hold a depth edge). */
__kernel void rgbd_edge_busy(__global const double *tmin, __global const double *tmax, const int tiles_x,
                             const int tiles_y, __global const double *consts, __global uchar *busy)
{
    const int tx = get_global_id(0), ty = get_global_id(1);
    if (tx >= tiles_x || ty >= tiles_y)
        return;
    double lo = INFINITY, hi = -INFINITY;
    for (int dy = -1; dy <= 1; dy++)
        for (int dx = -1; dx <= 1; dx++) {
            const size_t t = (size_t)clamp(ty + dy, 0, tiles_y - 1) * tiles_x + clamp(tx + dx, 0, tiles_x - 1);
            lo = fmin(lo, tmin[t]);
            hi = fmax(hi, tmax[t]);
        }
    busy[(size_t)ty * tiles_x + tx] = hi - lo > consts[0];
}

static int is_opaque(__global const pix_t *rgba, const size_t p)
{
    return (double)rgba[(size_t)4 * p + 3] >= 1.0;
}

/* the least and the greatest radius of the 3 x 3 neighbourhood of (x, y), edges replicated */
static double2 neighbours(__global const double *coc, const int W, const int H, const int x, const int y)
{
    const double own = coc[(size_t)y * W + x];
    double lo = own, hi = own;
    for (int dy = -1; dy <= 1; dy++)
        for (int dx = -1; dx <= 1; dx++) {
            if (!dy && !dx)
                continue;
            const double v = coc[(size_t)clamp(y + dy, 0, H - 1) * W + clamp(x + dx, 0, W - 1)];
            lo = fmin(lo, v);
            hi = fmax(hi, v);
        }
    return (double2)(lo, hi);
}

/* Work-item (i, t): pixel i of busy tile tiles[t]: mixed (1) where it is opaque and a neighbour
 * is more than 2 tolerance nearer or farther. */
__kernel void rgbd_edge_mixed(__global const double *coc, __global const pix_t *rgba, const int W, const int H,
                              __global const int *tiles, const int nt, const int tile, const int tiles_x,
                              __global const double *consts, __global uchar *mixed)
{
    const int i = get_global_id(0), t = get_global_id(1);
    if (i >= tile * tile || t >= nt)
        return;
    const int tt = tiles[t];
    const int y = (tt / tiles_x) * tile + i / tile, x = (tt % tiles_x) * tile + i % tile;
    if (y >= H || x >= W)
        return;
    const size_t p = (size_t)y * W + x;
    const double step = consts[0], own = coc[p];
    const double2 n = neighbours(coc, W, H, x, y);
    const int far = own - n.x > step;
    const int near = (n.y - own > step) && !far;
    mixed[p] = (uchar)(is_opaque(rgba, p) && (far || near));
}

/* One work-item per busy tile: how many of its pixels are mixed. */
__kernel void rgbd_edge_count(__global const uchar *mixed, const int W, const int H, __global const int *tiles,
                              const int nt, const int tile, const int tiles_x, __global int *counts)
{
    const int t = get_global_id(0);
    if (t >= nt)
        return;
    const int tt = tiles[t];
    const int ty = tt / tiles_x, tx = tt % tiles_x;
    const int y1 = min(H, (ty + 1) * tile), x1 = min(W, (tx + 1) * tile);
    int k = 0;
    for (int y = ty * tile; y < y1; y++)
        for (int x = tx * tile; x < x1; x++)
            k += mixed[(size_t)y * W + x];
    counts[t] = k;
}

/* One work-item per busy tile: its mixed pixels' rows and columns from offsets[t] on, in the
 * host's order (tile by tile, row-major in a tile). */
__kernel void rgbd_edge_list(__global const uchar *mixed, const int W, const int H, __global const int *tiles,
                             const int nt, const int tile, const int tiles_x, __global const int *offsets,
                             __global int *ys, __global int *xs)
{
    const int t = get_global_id(0);
    if (t >= nt)
        return;
    const int tt = tiles[t];
    const int ty = tt / tiles_x, tx = tt % tiles_x;
    const int y1 = min(H, (ty + 1) * tile), x1 = min(W, (tx + 1) * tile);
    int k = offsets[t];
    for (int y = ty * tile; y < y1; y++)
        for (int x = tx * tile; x < x1; x++)
            if (mixed[(size_t)y * W + x]) {
                ys[k] = y;
                xs[k] = x;
                k++;
            }
}

static double3 colour(__global const pix_t *rgba, const size_t p)
{
    const pix4_t v = vload4(p, rgba);
    return (double3)((double)v.x, (double)v.y, (double)v.z);
}

/* NumPy's sum over the last axis of three: ((a + b) + c) */
static double sum3(const double3 v)
{
    return (v.x + v.y) + v.z;
}

/* NumPy's clip of floats: max(x, lo) then min(., hi), NaN kept */
static double clip1(const double x, const double lo, const double hi)
{
    const double y = (isnan(x) || x > lo) ? x : lo;
    return (isnan(y) || y < hi) ? y : hi;
}

static double3 clip3(const double3 x, const double3 lo, const double3 hi)
{
    return (double3)(clip1(x.x, lo.x, hi.x), clip1(x.y, lo.y, hi.y), clip1(x.z, lo.z, hi.z));
}

/* a pixel on the side of `target`: its radius within 2 tolerance of it, opaque, and (clean)
 * not mixed itself */
static int on_side(__global const double *coc, __global const pix_t *rgba, __global const uchar *mixed,
                   const size_t q, const double target, const double step, const int clean)
{
    return fabs(coc[q] - target) <= step && is_opaque(rgba, q) && !(clean && mixed[q]);
}

/* The split of each mixed pixel (ys[i], xs[i]), i < N.  dy/dx: the n_off offsets of the search
 * window, nearest first (_matte._offsets).  Out per pixel: split (0: left whole), its far colour
 * (3 float64), its far and near radii, and the near share laid over it (premultiplied RGBA,
 * float32). */
__kernel void rgbd_edge_split(__global const double *coc, __global const pix_t *rgba,
                              __global const uchar *mixed, const int W, const int H, __global const int *ys,
                              __global const int *xs, const int N, __global const int *dy,
                              __global const int *dx, const int n_off, __global const double *consts,
                              __global uchar *split, __global double *far_colour, __global double *c_far,
                              __global double *c_near, __global float *share)
{
    const int i = get_global_id(0);
    if (i >= N)
        return;
    const int y = ys[i], x = xs[i];
    const size_t p = (size_t)y * W + x;
    const double step = consts[0], own = coc[p];
    const double2 nb = neighbours(coc, W, H, x, y);
    const int far = own - nb.x > step;
    const double cn = far ? nb.x : own, cf = far ? own : nb.y;
    /* the nearest clean pixel of each surface */
    long iF = -1, iB = -1;
    for (int k = 0; k < n_off && (iF < 0 || iB < 0); k++) {
        const int yy = y + dy[k], xx = x + dx[k];
        if (yy < 0 || yy >= H || xx < 0 || xx >= W)
            continue;
        const size_t q = (size_t)yy * W + xx;
        if (iF < 0 && on_side(coc, rgba, mixed, q, cn, step, 1))
            iF = (long)q;
        if (iB < 0 && on_side(coc, rgba, mixed, q, cf, step, 1))
            iB = (long)q;
    }
    const double3 P = colour(rgba, p);
    double3 F = iF >= 0 ? colour(rgba, (size_t)iF) : P, B = iB >= 0 ? colour(rgba, (size_t)iB) : P;
    /* a surface with no clean pixel near (a thin strand): its pixel in the window farthest in
     * colour from the other surface's (the pixel's own colour where that is unknown too) */
    for (int side = 0; side < 2; side++) {
        if (side == 0 ? iF >= 0 : iB >= 0)
            continue;
        const double target = side == 0 ? cn : cf;
        const double3 ref = side == 0 ? (iB >= 0 ? B : P) : F;
        long best = -1;
        double dist = -1.0;
        for (int k = -1; k < n_off; k++) {   /* the pixel itself, then the offsets */
            const int yy = k < 0 ? y : y + dy[k], xx = k < 0 ? x : x + dx[k];
            if (yy < 0 || yy >= H || xx < 0 || xx >= W)
                continue;
            const size_t q = (size_t)yy * W + xx;
            if (!on_side(coc, rgba, mixed, q, target, step, 0))
                continue;
            const double3 d = colour(rgba, q) - ref;
            const double dd = sum3(d * d);
            if (dd > dist) {
                best = (long)q;
                dist = dd;
            }
        }
        const double3 found = best >= 0 ? colour(rgba, (size_t)best) : P;
        if (side == 0)
            F = found;
        else
            B = found;
    }
    const double3 d = F - B;
    const double dd = sum3(d * d);
    if (!(dd > consts[1])) {
        split[i] = 0;
        return;
    }
    const double a = clip1(sum3((P - B) * d) / dd, 0.0, 1.0);
    /* the far colour: of a pixel mostly far, its own light less the near share; within the
     * colours of the far surface's clean pixels around it; no brighter than its light allows */
    double3 Bf = a < 0.5 ? (P - a * F) / (1.0 - a) : B;
    double3 lo = (double3)(INFINITY), hi = (double3)(-INFINITY);
    for (int k = -1; k < n_off; k++) {
        const int yy = k < 0 ? y : y + dy[k], xx = k < 0 ? x : x + dx[k];
        if (yy < 0 || yy >= H || xx < 0 || xx >= W)
            continue;
        const size_t q = (size_t)yy * W + xx;
        if (!on_side(coc, rgba, mixed, q, cf, step, 1))
            continue;
        const double3 v = colour(rgba, q);
        lo = fmin(lo, v);
        hi = fmax(hi, v);
    }
    if (!isfinite(lo.x)) {   /* no clean far pixel around: no bound */
        lo = (double3)(0.0);
        hi = (double3)(INFINITY);
    }
    Bf = clip3(Bf, lo, hi);
    if (a < 1.0) {
        const double3 cap = P / (1.0 - a);
        Bf = (double3)(fmin(Bf.x, cap.x), fmin(Bf.y, cap.y), fmin(Bf.z, cap.z));
    }
    const double3 ns = fmax(P - (1.0 - a) * Bf, (double3)(0.0));
    split[i] = 1;
    far_colour[3 * (size_t)i] = Bf.x;
    far_colour[3 * (size_t)i + 1] = Bf.y;
    far_colour[3 * (size_t)i + 2] = Bf.z;
    c_far[i] = cf;
    c_near[i] = cn;
    vstore4((float4)((float)ns.x, (float)ns.y, (float)ns.z, (float)a), i, share);
}

/* One work-item per mixed pixel: a split one becomes its far surface's, in the radii (in place)
 * and in the float32 photo the slices are made of (its far colour, opaque), and is marked 2 in
 * `done` (the mixed plane, read no more; rgbd_maps reads such a pixel from rgba32). */
__kernel void rgbd_edge_apply(__global const int *ys, __global const int *xs, __global const uchar *split,
                              __global const double *far_colour, __global const double *c_far, const int N,
                              const int W, __global double *coc, __global float *rgba32, __global uchar *done)
{
    const int i = get_global_id(0);
    if (i >= N || !split[i])
        return;
    const size_t p = (size_t)ys[i] * W + xs[i];
    const size_t f = 3 * (size_t)i;
    coc[p] = c_far[i];
    vstore4((float4)((float)far_colour[f], (float)far_colour[f + 1], (float)far_colour[f + 2], 1.0f), p, rgba32);
    done[p] = 2;
}
