/* RGB-D slicing, each slice's masks and its fill's sources (defocus_cl.rgbd_device.device_slices):
 * what rgbd.slices_from_maps makes on the host, on a box of the frame, with the same decisions:
 * masks are bits (OR and max are exact, so any order of them gives the host's), the one float
 * comparison is the host's float32 subtraction and comparison, and the fill's straight colours
 * are its float32 divisions (correctly rounded where the device offers it).
 *
 * A box is h x w px at (y0, x0) in the W px wide frame; its planes are h x w, row-major.
 * Bits of the class plane (rgbd_box_class): OWN, NEAR (in nearer slices only, opaque), EDGE.
 * Bits of the result plane (rgbd_slice_masks): BEHIND (the fill's holes), CONT (the
 * continuation), SRC (the fill's sources), FALLBACK (its sources where SRC has none).
 */
#pragma OPENCL EXTENSION cl_khr_fp64 : enable
#pragma OPENCL FP_CONTRACT OFF

#define OWN 1
#define NEAR 2
#define EDGE 4
#define BEHIND 1
#define CONT 2
/* farther than any line: a distance that no radius reaches */
#define FAR_AWAY (1 << 30)

/* the first and last row of a column in which each of bits 0..3 is set (h and -1 where none),
 * for the bounding boxes of masks: the host reduces a box's columns' extents */
static void extend(const int y, const uchar b, int *first, int *last)
{
    for (int k = 0; k < 4; k++)
        if ((b >> k) & 1) {
            first[k] = min(first[k], y);
            last[k] = y;
        }
}

static void store_extents(__global int *ext, const int x, const int *first, const int *last)
{
    for (int k = 0; k < 4; k++) {
        ext[(size_t)8 * x + 2 * k] = first[k];
        ext[(size_t)8 * x + 2 * k + 1] = last[k];
    }
}

/* One work-item per column of the box (h x w at (y0, x0) in the frame): the extents (first
 * and last row, 8 ints a column) of bit 0, a pixel in nearer slices only (both levels < m) and
 * opaque; bit 1, a pixel on a depth edge; bit 2, a pixel of slice m (its front or back level). */
__kernel void rgbd_nearer_extents(__global const char *front, __global const char *back,
                                  __global const uchar *opaque, __global const uchar *edge, const int m,
                                  const int W, const int y0, const int x0, const int h, const int w,
                                  __global int *ext)
{
    const int x = get_global_id(0);
    if (x >= w)
        return;
    int first[4] = {h, h, h, h}, last[4] = {-1, -1, -1, -1};
    for (int y = 0; y < h; y++) {
        const size_t p = (size_t)(y0 + y) * W + (x0 + x);
        const int fr = front[p], bk = back[p];
        const uchar b = (uchar)((fr < m && bk < m && opaque[p]) | ((edge[p] != 0) << 1) | ((fr == m || bk == m) << 2));
        extend(y, b, first, last);
    }
    store_extents(ext, x, first, last);
}

/* One work-item per pixel of the box and of R px either side of each row: its class bits, in a
 * plane w + 2R px wide whose R px either side of the box are empty (the row passes below read
 * their windows there without a bound check). */
__kernel void rgbd_box_class(__global const char *front, __global const char *back,
                             __global const uchar *opaque, __global const uchar *edge, const int W, const int y0,
                             const int x0, const int h, const int w, const int m, const int R,
                             __global uchar *cls)
{
    const int xp = get_global_id(0), y = get_global_id(1);
    if (xp >= w + 2 * R || y >= h)
        return;
    const int x = xp - R;
    const size_t q = (size_t)y * (w + 2 * R) + xp;
    if (x < 0 || x >= w) {
        cls[q] = 0;
        return;
    }
    const size_t p = (size_t)(y0 + y) * W + (x0 + x);
    const int fr = front[p], bk = back[p];
    const int own = fr == m || bk == m;
    const int near = fr < m && bk < m && opaque[p];
    cls[q] = (uchar)(own | (near << 1) | ((edge[p] != 0) << 2));
}

/* The same layout for the occluder test's maximum, on the h x w box at (y0, x0) of the frame:
 * each pixel's radius as float32 where it is on a depth edge, -inf elsewhere and either side. */
__kernel void rgbd_edge_radii(__global const uchar *edge, __global const double *coc, const int W, const int y0,
                              const int x0, const int h, const int w, const int R, __global float *edge_c)
{
    const int xp = get_global_id(0), y = get_global_id(1);
    if (xp >= w + 2 * R || y >= h)
        return;
    const int x = xp - R;
    const size_t q = (size_t)y * (w + 2 * R) + xp;
    float v = -INFINITY;
    if (x >= 0 && x < w) {
        const size_t p = (size_t)(y0 + y) * W + (x0 + x);
        if (edge[p])
            v = (float)coc[p];
    }
    edge_c[q] = v;
}

/* One work-item per pixel of an h x w mask plane: output bit k (k = 0, 1) is input bit s_k
 * dilated by r_k px along the row, from a plane whose rows have R >= r_k empty px either side
 * (pitch w + 2R).  A row pass then a column pass (rgbd_dilate_cols) dilate by a square, as
 * _rgbd_masks._dilate does: a loop over the window, the same for every work-item, whose reads
 * neighbouring work-items share (in cache, and in vectors on a CPU). */
__kernel void rgbd_dilate_rows(__global const uchar *src, const int R, const int h, const int w, const int s0,
                               const int r0, const int s1, const int r1, __global uchar *dst)
{
    const int x = get_global_id(0), y = get_global_id(1);
    if (x >= w || y >= h)
        return;
    const size_t c = (size_t)y * (w + 2 * R) + R + x;
    uchar b0 = 0, b1 = 0;
    for (int d = -r0; d <= r0; d++)
        b0 |= src[c + d];
    for (int d = -r1; d <= r1; d++)
        b1 |= src[c + d];
    dst[(size_t)y * w + x] = (uchar)(((b0 >> s0) & 1) | (((b1 >> s1) & 1) << 1));
}

/* The column pass of rgbd_dilate_rows: one work-item per column of an h x w plane, output bit
 * k (k = 0, 1) input bit s_k dilated by r_k px along the column (nothing set beyond its top and
 * bottom), from the distance to the nearest set pixel above and below (two scans, two steps a
 * pixel whatever the radius; neighbouring work-items read neighbouring bytes). */
__kernel void rgbd_dilate_cols(__global const uchar *src, const int h, const int w, const int s0, const int r0,
                               const int s1, const int r1, __global uchar *dst)
{
    const int x = get_global_id(0);
    if (x >= w)
        return;
    int last0 = -FAR_AWAY, last1 = -FAR_AWAY;
    for (int y = 0; y < h; y++) {
        const size_t p = (size_t)y * w + x;
        const uchar v = src[p];
        if ((v >> s0) & 1)
            last0 = y;
        if ((v >> s1) & 1)
            last1 = y;
        dst[p] = (uchar)((y - last0 <= r0) | ((y - last1 <= r1) << 1));
    }
    int next0 = FAR_AWAY, next1 = FAR_AWAY;
    for (int y = h - 1; y >= 0; y--) {
        const size_t p = (size_t)y * w + x;
        const uchar v = src[p];
        if ((v >> s0) & 1)
            next0 = y;
        if ((v >> s1) & 1)
            next1 = y;
        dst[p] = (uchar)(dst[p] | (next0 - y <= r0) | ((next1 - y <= r1) << 1));
    }
}

/* One work-item per pixel of an h x w plane: the largest value within r px along the row, from
 * a plane whose rows have R >= r px of -inf either side (pitch w + 2R); a row pass then a
 * column pass (rgbd_max_cols) give _rgbd_masks._max_box (a maximum is exact in any order). */
__kernel void rgbd_max_rows(__global const float *src, const int R, const int h, const int w, const int r,
                            __global float *dst)
{
    const int x = get_global_id(0), y = get_global_id(1);
    if (x >= w || y >= h)
        return;
    const size_t c = (size_t)y * (w + 2 * R) + R + x;
    float v = -INFINITY;
    for (int d = -r; d <= r; d++) {   /* no NaN here (radii are finite): a select, which vectorizes */
        const float u = src[c + d];
        v = u > v ? u : v;
    }
    dst[(size_t)y * w + x] = v;
}

/* The column pass of rgbd_max_rows: one work-item per column of an h x w plane, the largest
 * value within r px along it (-inf beyond it), by van Herk and Gil-Werman's blocks of 2r + 1
 * (three steps a pixel whatever the radius): the suffix maxima of each block first, then each
 * output the larger of its window's suffix in its first block and prefix in its last. */
__kernel void rgbd_max_cols(__global const float *src, const int h, const int w, const int r, __global float *dst)
{
    const int x = get_global_id(0);
    if (x >= w)
        return;
    const int k = 2 * r + 1, np = h + 2 * r;   /* the column padded by r each side, in blocks of k */
    float run = -INFINITY;
    for (int j = np - 1; j >= 0; j--) {
        const int i = j - r;
        const float v = (i >= 0 && i < h) ? src[(size_t)i * w + x] : -INFINITY;
        run = (j == np - 1 || j % k == k - 1) ? v : fmax(run, v);
        if (j < h)
            dst[(size_t)j * w + x] = run;   /* the window of output j starts at padded j */
    }
    run = -INFINITY;
    for (int j = 0; j < np; j++) {
        const int i = j - r;
        const float v = (i >= 0 && i < h) ? src[(size_t)i * w + x] : -INFINITY;
        run = j % k == 0 ? v : fmax(run, v);
        if (j >= k - 1) {   /* padded j ends the window of output j - 2r */
            const size_t o = (size_t)(j - k + 1) * w + x;
            dst[o] = fmax(dst[o], run);
        }
    }
}

/* One work-item per pixel of the class plane (pitch w + 2R, as rgbd_box_class): the seeds of
 * the fill, a depth edge in nearer slices within EDGE_WINDOW of the slice's own pixels (bit 0
 * of own_grown, h x w), in a plane of that pitch (empty either side of the rows). */
__kernel void rgbd_seeds(__global const uchar *cls, __global const uchar *own_grown, const int R, const int h,
                         const int w, __global uchar *seeds)
{
    const int xp = get_global_id(0), y = get_global_id(1);
    if (xp >= w + 2 * R || y >= h)
        return;
    const int x = xp - R;
    const size_t q = (size_t)y * (w + 2 * R) + xp;
    seeds[q] = (uchar)(x >= 0 && x < w && (cls[q] & (NEAR | EDGE)) == (NEAR | EDGE)
                       && (own_grown[(size_t)y * w + x] & 1));
}

/* One work-item per pixel of the box: the fill's holes (BEHIND: within reach of a seed, in
 * nearer slices) and the continuation before the occluder test (CONT: within reach of the
 * slice's own pixels, in nearer slices, not hidden), as slices_from_maps makes them.  cls: the
 * class plane (pitch w + 2R); own_grown: bit 1 the own pixels dilated by the reach; seeds_grown:
 * bit 1 the seeds dilated by the reach. */
__kernel void rgbd_slice_masks(__global const uchar *cls, const int R, __global const uchar *own_grown,
                               __global const uchar *seeds_grown, const int h, const int w, __global uchar *masks)
{
    const int x = get_global_id(0), y = get_global_id(1);
    if (x >= w || y >= h)
        return;
    const size_t q = (size_t)y * w + x;
    const int near = (cls[(size_t)y * (w + 2 * R) + R + x] & NEAR) != 0;
    const int behind = (seeds_grown[q] & 2) && near;
    const int cont = (own_grown[q] & 2) && near && !behind;
    masks[q] = (uchar)(behind | (cont << 1));
}

/* One work-item per pixel of the rh x rw box at (ry0, rx0) of the h x w box (that holds every
 * CONT pixel): the occluder test.  A nearer pixel within reach of a depth edge at most 2 tol
 * behind it is not this surface continued: CONT is kept where near_edge (the largest edge
 * radius within reach, rh x rw) is below the pixel's radius less tol2, in float32. */
__kernel void rgbd_occluders(__global const float *near_edge, const int ry0, const int rx0, const int rh,
                             const int rw, __global const double *coc, const int W, const int y0, const int x0,
                             const int w, const float tol2, __global uchar *masks)
{
    const int x = get_global_id(0), y = get_global_id(1);
    if (x >= rw || y >= rh)
        return;
    const size_t q = (size_t)(ry0 + y) * w + (rx0 + x);
    const uchar mk = masks[q];
    const float c = (float)coc[(size_t)(y0 + ry0 + y) * W + (x0 + rx0 + x)];
    if ((mk & CONT) && !(near_edge[(size_t)y * rw + x] < c - tol2))
        masks[q] = (uchar)(mk & ~CONT);
}

/* One work-item per pixel of the box: the fill's sources, SRC = (own and not within 1 of a
 * seed) or CONT, and FALLBACK = own or CONT (cls: the class plane, pitch w + 2R; seeds_grown
 * bit 0: the seeds dilated by 1). */
__kernel void rgbd_slice_sources(__global const uchar *cls, const int R, __global const uchar *seeds_grown,
                                 const int h, const int w, __global uchar *masks)
{
    const int x = get_global_id(0), y = get_global_id(1);
    if (x >= w || y >= h)
        return;
    const size_t q = (size_t)y * w + x;
    const uchar mk = masks[q];
    const int own = cls[(size_t)y * (w + 2 * R) + R + x] & OWN;
    const int cont = (mk & CONT) != 0;
    const int src = (own && !(seeds_grown[q] & 1)) || cont;
    const int fallback = own || cont;
    masks[q] = (uchar)(mk | (src << 2) | (fallback << 3));
}

/* One work-item per column of the h x w box at (y0, x0) of a mask plane pw px wide: the
 * extents of bits 0..3 (first and last row, 8 ints a column; the host reads the boxes). */
__kernel void rgbd_mask_extents(__global const uchar *plane, const int pw, const int y0, const int x0,
                                const int h, const int w, __global int *ext)
{
    const int x = get_global_id(0);
    if (x >= w)
        return;
    int first[4] = {h, h, h, h}, last[4] = {-1, -1, -1, -1};
    for (int y = 0; y < h; y++)
        extend(y, plane[(size_t)(y0 + y) * pw + (x0 + x)], first, last);
    store_extents(ext, x, first, last);
}

/* One work-item per pixel of the fill's box (h x w at (fy0, fx0) in the frame, at (my0, mx0) in
 * the mask plane pw px wide): level 0 of its push-pull pyramid, four planes (the weighted
 * straight colours and the weight).  The slice's pixel: the photo where it is continued, else
 * its own share of it (1 - t where m is its front level, the back weight where m is its back
 * level); its straight colour; weighted by bit `source` of the masks (SRC, or FALLBACK where
 * the box has no SRC). */
__kernel void rgbd_fill_sources(__global const char *front, __global const char *back,
                                __global const float *t32, __global const float *gain32,
                                __global const float *rgba32, const int W, const int fy0, const int fx0,
                                __global const uchar *masks, const int pw, const int my0, const int mx0,
                                const int h, const int w, const int m, const int source,
                                __global float *lvl)
{
    const int x = get_global_id(0), y = get_global_id(1);
    if (x >= w || y >= h)
        return;
    const size_t p = (size_t)(fy0 + y) * W + (fx0 + x);
    const size_t o = (size_t)y * w + x;
    const size_t n = (size_t)h * w;
    const uchar mk = masks[(size_t)(my0 + y) * pw + (mx0 + x)];
    const float4 px = vload4(p, rgba32);
    float4 r = (float4)(0.0f);
    if (mk & CONT)
        r = px;
    else if (front[p] == m)
        r = px * (1.0f - t32[p]);
    else if (back[p] == m)
        r = px * gain32[p];
    const float a = r.w;
    const float wt = ((mk >> source) & 1) ? 1.0f : 0.0f;
    lvl[o] = (a > 0.0f ? r.x / a : 0.0f) * wt;
    lvl[n + o] = (a > 0.0f ? r.y / a : 0.0f) * wt;
    lvl[2 * n + o] = (a > 0.0f ? r.z / a : 0.0f) * wt;
    lvl[3 * n + o] = wt;
}
