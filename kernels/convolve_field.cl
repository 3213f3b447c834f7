/* convolve_field.cl -- the lens field's per-pixel disk kernel (docs/design.md §8).
 *
 * Math.  Output pixel x, at frame pixel (X, Y) = (xw + fx0, yw + fy0) (xw, yw its window
 * coordinates), has its own kernel: the region
 *     E  = { u : (u_x / rx)^2 + (u_y / ry)^2 <= 1 },  rx = |c|, ry = s |c|
 * (the disk, or with squeeze s the ellipse), and with vignetting also inside the disk
 *     V  = { u : |u - c o R| <= |c| R }
 * with c = c0 + gx X + gy Y, o = (o0x + kv X, o0y + kv Y) (frame coordinates, so that a render
 * in passes computes each pixel's kernel as the one-pass render does), R the support.
 * The output is the region's integral of the image, divided by its area:
 *   box (DC_RAY 0, area coverage):  int_region Ibox(x + u) du / area, Ibox the image constant
 *       over each unit pixel -- the exact coverage kernel's convolution;
 *   ray (DC_RAY 1, the rays' limit): int_region Ilin(x + u) du / area, Ilin the image's
 *       bilinear interpolant -- the convolution with the region smoothed by the tent.
 * Along x each chord of the region is integrated exactly from row prefix sums; along y the
 * integral is the midpoint rule on m sub-rows in each interval where the image is smooth in y,
 * clipped to the region's own rows [ylo, yhi] (so that a region smaller than a pixel is never
 * missed, and a cap is sampled where it is):
 *   box: the strip [dy - 1/2, dy + 1/2] of pixel row dy, read from image row yw + dy;
 *   ray: the interval [j, j + 1], its sub-rows reading rows yw + j and yw + j + 1 blended by
 *        their fraction y - j.
 * m is the least power of two with m^1.5 max(rmin, 1) >= K (at most m_max), rmin the least over the
 * pixel's segment (the DC_SEG frame pixels X0 .. X0 + DC_SEG - 1 of its row, X0 a multiple of
 * DC_SEG) of min(1, s) |c| (c is linear: the smaller |c| of the two ends, 0 where c changes sign
 * between them) and, with vignetting, of half the region's width along its shift, from below, at
 * the two ends: ((e + |c| R) - |c| R (|ox| + |oy|)) / 2, e = min(1, s) |c| (at least 0).  The planner measures the rule's L1 kernel error against a converged one and
 * picks K (defocus_cl/planner/field.py, PixelKernel).
 * Boundary.  Image rows and columns outside the window are zero.  epc != 0: the area is the
 * part of the region inside the window (the same rule over an image of ones), so the result
 * is divided by beta; else the full area.  The planner's window covers the kernel's reach
 * wherever it is not the frame's edge.
 * Identity.  box: a region within its own pixel (rx, ry <= 1/2) returns the pixel as it is;
 *   ray: |c| < DC_RAY_IDENT does.
 *
 * Prefix planes (prefix_rows, one work-item per window row from row0: the host makes only the rows
 * its region's kernels reach, FieldDisk.row_reach).  Per row, 12 planes of pitch
 * pad + ww + pad floats, column k (any integer in [-pad, ww + pad)) at offset pad + k:
 *   planes 0-3 hi, 4-7 lo: a compensated pair (Knuth's two-sum; FP_CONTRACT off) per channel of
 *     box: P(k) = sum_{i < k} I(i);   ray: Q(k) = int_{-1}^{k} Ilin  (Q(k) = 0 for k <= -1);
 *   planes 8-11: I(k), 0 outside [0, ww).
 * A chord end u (box: X + 1/2, ray: X, window coordinates) is read from any column k0 <=
 * floor(u) (the end's slots t = 0 .. D):
 *   box: G(u) = P(k0) + sum_t I(k0 + t) clamp(u - k0 - t, 0, 1);
 *   ray: H(u) = Q(k0) + sum_t [I(k0 + t) A(s_t) + I(k0 + t + 1) B(s_t)],
 *        s_t = clamp(u - k0 - t, 0, 1), A(s) = s - s^2 / 2, B(s) = s^2 / 2;
 * so a work-item whose lanes are consecutive pixels reads the same slots of consecutive
 * columns: contiguous loads, no gathers.  pad >= the largest chord reach + 2 DC_LANES + 4.
 *
 * Work.  convolve_field: a 2-D range (segments, rh); a work-item is DC_LANES consecutive
 * pixels of one row (DC_LANES 16: one segment, explicit float16 lanes, the CPU profile; 1: one
 * pixel, the GPU profile), starting at frame column sx0 + DC_LANES * get_global_id(0); pixels
 * outside the region [rx0, rx0 + rw) x [ry0, ry0 + rh) (window coordinates) are not written.
 * Buffers: img ww x wh float4 (the window, row-major); pre wh x 12 x (ww + 2 pad) floats; dst
 * rw x rh float4 (the region); need (has_need != 0) rw x rh bytes: a work-item none of whose
 * pixels is needed (0) writes zeros there and stops; tiles: tile_content's flags of the window's
 * 16 x 16 tiles: a work-item with no flagged tile within its largest reach (+ 2 px) writes
 * zeros (what its sums would give) and stops.
 * Kernel table (table_mode, runtime).  Without vignetting, and with c constant along rows (gx = 0:
 * a tilt about the horizontal axis alone) or along columns (gy = 0), every pixel of an output row
 * (column) has the same kernel, so its terms need computing once, not per work-item.  A first
 * launch (table_mode 1: one work-item per output row; 3: one per work-item column, any one row)
 * runs the same code and writes the terms (per image row dy: mode, kb0, ka0, nb, na, om and the
 * slot weights; per key: d0, d1, the area, and a flag), lane 0's for a row key (every lane's are
 * the same) and every lane's for a column key; the second (2, 4) reads them and does only the
 * loads.  The flag is 0 (the lanes' own path) where a row would be read sub-row by sub-row
 * (mode 2) or the rows outgrow the host's stride (tstride, floats per key).  With epc the
 * table serves only work-items whose chords stay inside the window (its area is the full
 * chords'; a row key also knows which rows are outside).  The result is the same arithmetic as
 * the lanes' own path.  table_mode 0: table is not read.
 * Levels of |c| (table_mode 5-7; no vignetting, a tilt about both axes).  The kernel is then |c|'s
 * alone, so the host gives levels L_0 < .. < L_{n-1} of |c| (levels[0 .. nlev), then per interval
 * [L_l, L_{l+1}] a flag, 1 where the planner blends it within its bound) and each lane's kernel is
 * the tent blend in |c| of the levels' kernels, each normalised by its own area (an approximation:
 * defocus_cl/planner/field.py bounds it).  Mode 5 (one work-item per level, every lane at |c| = L_l,
 * its K the host's level K) writes each level's terms as a row key does, for any row; mode 7 (one
 * work-item per group of two or three consecutive levels) moves their slots to common bases; mode 6
 * finds the levels l0 .. l1 its segment's |c| (clamped to [L_0, L_{n-1}]) spans and does one pass
 * of loads per image row from their group (a row whose moved slots exceed DC_SLOTS: one per
 * level).  An identity level (within its own pixel; ray: 0) adds its share of the pixel itself.
 * The lanes' own path instead where the span is more than DC_LEVELS levels, crosses an interval
 * not flagged, or (epc) a chord leaves the window.
 * -D switches: DC_RAY 0 (default) box, 1 ray; DC_LANES 1 (default) or 16; DC_LEVEL_BLEND 1: table_mode
 * 5-7 (the level blend) are built, 0 (default): they are not (its code would cost every other
 * build registers on a GPU).
 * Launched by OpenCLBackend.convolve_field (defocus_cl/backends/opencl_backend.py) through
 * cl_launch.PREFIX_ROWS and cl_launch.CONVOLVE_FIELD; its NumPy twin is
 * defocus_cl.lens_kernel.convolve_field.
 */
#pragma OPENCL FP_CONTRACT OFF
#ifndef DC_RAY
#define DC_RAY 0
#endif
#ifndef DC_LANES
#define DC_LANES 1
#endif
#ifndef DC_LEVEL_BLEND
#define DC_LEVEL_BLEND 0
#endif
#define DC_SEG 16
/* the ray kernel below this |c| is the identity (lens_kernel.RAY_IDENTITY): it is within 1.7 |c| of
 * it in L1, and a float32 chord that short loses its length to its ends' rounding (the kernel's
 * error grows as 1.2e-7 / |c|: 0.19 at 1e-6) */
#define DC_RAY_IDENT 1.0e-3f

#if DC_LANES == 16
/* 16 lanes.  No builtin takes or returns a 16-wide vector (where the compiler targets a core
 * without AVX-512 that changes the calling convention, and PyPI's PoCL 3.0 then returned the
 * upper half as garbage, tests/test_kernel_sources.py): sqrt and floor go float4 by float4;
 * min, max, abs and select are the vector ?: operator, no call at all (the quarter-wise
 * builtins cost a fifth of the kernel's time on Intel's runtime, AVX-512). */
typedef float16 vf;
typedef int16 vi;
#define DC_Q4(f, v) (vf)(f((v).s0123), f((v).s4567), f((v).s89ab), f((v).scdef))
inline vf vsqrt(vf v) { return DC_Q4(sqrt, v); }
inline vf vfloor(vf v) { return DC_Q4(floor, v); }
inline vf vfabs(vf v) { return v < 0.0f ? -v : v; }
inline vf vfmin(vf a, vf b) { return b < a ? b : a; }
inline vf vfmax(vf a, vf b) { return b > a ? b : a; }
inline vf vclamp(vf x, float lo, float hi) { return vfmin(vfmax(x, (vf)(lo)), (vf)(hi)); }
inline vf vsel(vf a, vf b, vi m)  /* m < 0 (true): b, else a */
{
    return m < 0 ? b : a;
}
/* a load of 16 floats is one dereference of a float16 aligned as a float (an unaligned vector
 * load, no builtin): composed of four vload4, PoCL kept four loads and the inserts */
typedef float16 dc_uf16 __attribute__((aligned(4)));
inline vf dc_load16(__global const float *q)
{
    return *(__global const dc_uf16 *)q;
}
#define VLOAD(p, off) dc_load16((p) + (off))
#define LANE_IDS ((vf)(0.0f, 1.0f, 2.0f, 3.0f, 4.0f, 5.0f, 6.0f, 7.0f, 8.0f, 9.0f, 10.0f, 11.0f, 12.0f, 13.0f, \
                       14.0f, 15.0f))
inline float dc_hmin(vf v)
{
    const float4 b = fmin(fmin(v.s0123, v.s4567), fmin(v.s89ab, v.scdef));
    return fmin(fmin(b.x, b.y), fmin(b.z, b.w));
}
inline float dc_hmax(vf v)
{
    const float4 b = fmax(fmax(v.s0123, v.s4567), fmax(v.s89ab, v.scdef));
    return fmax(fmax(b.x, b.y), fmax(b.z, b.w));
}
inline int dc_any(vi m) { return any(m.s0123) | any(m.s4567) | any(m.s89ab) | any(m.scdef); }
inline float dc_lane0(vf v) { return v.s0; }
#elif DC_LANES == 1
typedef float vf;
typedef int vi;
#define vsqrt sqrt
#define vfloor floor
#define vfabs fabs
#define vfmin fmin
#define vfmax fmax
#define vclamp clamp
#define vsel select
#define VLOAD(p, off) ((p)[off])
#define LANE_IDS 0.0f
inline float dc_hmin(vf v) { return v; }
inline float dc_hmax(vf v) { return v; }
inline int dc_any(vi m) { return m != 0; }
inline float dc_lane0(vf v) { return v; }
#else
#error "DC_LANES must be 16 or 1"
#endif

__kernel void prefix_rows(__global const float4 *img, __global float *pre, const int ww, const int wh,
                          const int pad, const int row0)
{
    const int y = row0 + (int)get_global_id(0);
    if (y >= wh)
        return;
    __global const float4 *row = img + (size_t)y * ww;
    const size_t pitch = (size_t)ww + 2 * (size_t)pad;
    __global float *p = pre + (size_t)y * 12 * pitch;
    float4 s = (float4)(0.0f), e = (float4)(0.0f);
#if DC_RAY
    float4 prev = (float4)(0.0f);
#endif
    for (int k = -pad; k < ww + pad; ++k) {
        const float4 cur = (k >= 0 && k < ww) ? row[k] : (float4)(0.0f);
        const size_t o = (size_t)(k + pad);
#if DC_RAY
        /* Q(k) = Q(k - 1) + (I(k - 1) + I(k)) / 2 */
        const float4 v = 0.5f * (prev + cur);
        prev = cur;
        {
            const float4 t = s + v;
            const float4 bp = t - s;
            e += (s - (t - bp)) + (v - bp);
            s = t;
        }
#endif
        p[o] = s.x; p[pitch + o] = s.y; p[2 * pitch + o] = s.z; p[3 * pitch + o] = s.w;
        p[4 * pitch + o] = e.x; p[5 * pitch + o] = e.y; p[6 * pitch + o] = e.z; p[7 * pitch + o] = e.w;
        p[8 * pitch + o] = cur.x; p[9 * pitch + o] = cur.y; p[10 * pitch + o] = cur.z; p[11 * pitch + o] = cur.w;
#if !DC_RAY
        /* P(k + 1) = P(k) + I(k) */
        {
            const float4 t = s + cur;
            const float4 bp = t - s;
            e += (s - (t - bp)) + (cur - bp);
            s = t;
        }
#endif
    }
}

/* tiles[ty * ntx + tx] = 1 where the window's 16 x 16 tile (tx, ty) has a pixel with a channel
 * other than 0 (one work-item per tile): convolve_field skips the pixels whose reach has none */
__kernel void tile_content(__global const float4 *img, __global uchar *tiles, const int ww, const int wh,
                           const int ntx, const int nty)
{
    const int tx = get_global_id(0), ty = get_global_id(1);
    if (tx >= ntx || ty >= nty)
        return;
    int any_px = 0;
    for (int y = ty * 16; y < min(ty * 16 + 16, wh) && !any_px; ++y)
        for (int x = tx * 16; x < min(tx * 16 + 16, ww); ++x) {
            const float4 v = img[(size_t)y * ww + x];
            if (v.x != 0.0f || v.y != 0.0f || v.z != 0.0f || v.w != 0.0f) {
                any_px = 1;
                break;
            }
        }
    tiles[(size_t)ty * ntx + tx] = (uchar)any_px;
}

/* the chord [*a, *b] of each lane's region at sub-row offset y; the lanes it misses are 0 in
 * the returned mask.  rx2 = rx^2, is = 1 / s (the ellipse's half-width is sqrt(rx^2 - (y / s)^2)),
 * R2s = (|c| R)^2 */
inline vi dc_chord(vf y, vf rx2, float is, int vig, vf cx2, vf cy2, vf R2s, vf *a, vf *b)
{
    const vf ys = y * is;
    const vf q = rx2 - ys * ys;
    vi ok = q > 0.0f;
    const vf h = vsqrt(vfmax(q, 0.0f));
    vf lo = -h, up = h;
    if (vig) {
        const vf d = y - cy2;
        const vf q2 = R2s - d * d;
        ok = ok & (q2 > 0.0f);
        const vf h2 = vsqrt(vfmax(q2, 0.0f));
        lo = vfmax(lo, cx2 - h2);
        up = vfmin(up, cx2 + h2);
    }
    *a = lo;
    *b = up;
    return ok & (up > lo);
}

/* the least and greatest of sqrt(max(q0 - (y - yc)^2, 0)) over y in [ya, yb] (per lane) */
inline void dc_hrange(float ya, float yb, vf yc, vf q0, vf *hmin, vf *hmax)
{
    const vf dm = vclamp(yc, ya, yb) - yc;           /* the nearest point to the centre */
    const vf da = ya - yc, db = yb - yc;
    const vf df = vfmax(vfabs(da), vfabs(db));          /* the farthest */
    *hmax = vsqrt(vfmax(q0 - dm * dm, 0.0f));
    *hmin = vsqrt(vfmax(q0 - df * df, 0.0f));
}

/* an end u (window coordinates as in the header) of every lane of ok, read from one row's planes
 * (p: plane 0 at column 0; lane i's column is xw0 + i): the hi parts at k0 into h*, and the rest
 * (lo at k0 and the slots) times w added to r* per channel */
inline void dc_end(__global const float *p, size_t pitch, int xw0, vf u, vf xw, vi ok, vf w,
                   vf *h0, vf *h1, vf *h2, vf *h3, vf *r0, vf *r1, vf *r2, vf *r3, int lim)
{
    const vf rel = vfloor(u);  /* u: the end's offset from the lane's own column (an integer's floor) */
    const int k0 = (int)dc_hmin(vsel((vf)(3.0e38f), rel, ok));
    int D = (int)dc_hmax(vsel((vf)(-3.0e38f), rel, ok)) - k0;
    D = min(D, lim);  /* the planner's pad holds every reach: never cut */
    const ptrdiff_t base = (ptrdiff_t)xw0 + k0;
    *h0 = VLOAD(p, base);
    *h1 = VLOAD(p + pitch, base);
    *h2 = VLOAD(p + (size_t)2 * pitch, base);
    *h3 = VLOAD(p + (size_t)3 * pitch, base);
    *r0 += w * VLOAD(p + (size_t)4 * pitch, base);
    *r1 += w * VLOAD(p + (size_t)5 * pitch, base);
    *r2 += w * VLOAD(p + (size_t)6 * pitch, base);
    *r3 += w * VLOAD(p + (size_t)7 * pitch, base);
    for (int t = 0; t <= D; ++t) {
        const vf s = vclamp(u - (float)(k0 + t), 0.0f, 1.0f);
#if DC_RAY
        const vf B = 0.5f * s * s;
        const vf wa = w * (s - B), wb = w * B;
        *r0 += wa * VLOAD(p + (size_t)8 * pitch, base + t) + wb * VLOAD(p + (size_t)8 * pitch, base + t + 1);
        *r1 += wa * VLOAD(p + (size_t)9 * pitch, base + t) + wb * VLOAD(p + (size_t)9 * pitch, base + t + 1);
        *r2 += wa * VLOAD(p + (size_t)10 * pitch, base + t) + wb * VLOAD(p + (size_t)10 * pitch, base + t + 1);
        *r3 += wa * VLOAD(p + (size_t)11 * pitch, base + t) + wb * VLOAD(p + (size_t)11 * pitch, base + t + 1);
#else
        const vf ws = w * s;
        *r0 += ws * VLOAD(p + (size_t)8 * pitch, base + t);
        *r1 += ws * VLOAD(p + (size_t)9 * pitch, base + t);
        *r2 += ws * VLOAD(p + (size_t)10 * pitch, base + t);
        *r3 += ws * VLOAD(p + (size_t)11 * pitch, base + t);
#endif
    }
}

/* one chord [a, b] of every lane of ok on one image row: sum hi (b) - hi (a) times wt into hs*,
 * the rest times wt into rs* (the path of a row whose ends spread over more than DC_SLOTS
 * columns) */
inline void dc_chord_row(__global const float *p, size_t pitch, int xw0, vf xw, vf a, vf b, vi ok, vf wt,
                         vf *hs0, vf *hs1, vf *hs2, vf *hs3, vf *rs0, vf *rs1, vf *rs2, vf *rs3, int lim)
{
#if DC_RAY
    const vf ua = a, ub = b;  /* offsets from each lane's column: exact for a chord far from column 0 */
#else
    const vf ua = a + 0.5f, ub = b + 0.5f;
#endif
    const vf w = vsel((vf)(0.0f), wt, ok);
    vf b0, b1, b2, b3, a0, a1, a2, a3;
    dc_end(p, pitch, xw0, ub, xw, ok, w, &b0, &b1, &b2, &b3, rs0, rs1, rs2, rs3, lim);
    dc_end(p, pitch, xw0, ua, xw, ok, -w, &a0, &a1, &a2, &a3, rs0, rs1, rs2, rs3, lim);
    *hs0 += w * (b0 - a0);
    *hs1 += w * (b1 - a1);
    *hs2 += w * (b2 - a2);
    *hs3 += w * (b3 - a3);
}

#if DC_RAY
/* int_{-1}^{X} of the bilinear interpolant of an image of ones over the window's width */
inline vf dc_cum1(int ww, vf X)
{
    X = vclamp(X, -1.0f, (float)ww);
    const float e = (float)(ww - 1);
    const vf t = X - e;
    return vsel(vsel(0.5f + e + (t - 0.5f * t * t), 0.5f + X, X <= e), 0.5f * (X + 1.0f) * (X + 1.0f), X < 0.0f);
}

/* dc_cum1 (xw + b) - dc_cum1 (xw + a), as b - a where both ends lie where the interpolant of ones
 * is 1 (no rounding of the absolute columns) */
inline vf dc_cum1_span(int ww, vf xw, vf a, vf b)
{
    const vi inner = (xw + a >= 0.0f) & (xw + b <= (float)(ww - 1));
    return vsel(dc_cum1(ww, xw + b) - dc_cum1(ww, xw + a), b - a, inner);
}
#endif

/* the slots a row's ends are read from (DC_SLOTS columns from k0; a row whose ends spread over
 * more takes dc_chord_row per sub-row, and keeps a kernel table's key off the table).  The ray
 * kernel's rows span two intervals, so its ends spread further: with 12 slots a ray table serves
 * radii to about 30 (8 slots stopped it near 10); an area table with 8, to about 50 */
/* the most levels of |c| one work-item blends (table_mode 6, a group of two or three; the
 * planner's least level step keeps a segment within two intervals) */
#define DC_LEVELS 3
/* a level whose kernel is the identity (a region within its own pixel; ray: |c| < DC_RAY_IDENT), as
 * the lanes' own ident */
#if DC_RAY
#define DC_IDENT_R(L) ((L) < DC_RAY_IDENT)
#else
#define DC_IDENT_R(L) ((L) <= 0.5f && squeeze * (L) <= 0.5f)
#endif
#ifndef DC_SLOTS
#if DC_RAY
#define DC_SLOTS 12
#else
#define DC_SLOTS 8
#endif
#endif

/* the sub-rows an image row reads, per lane: the m midpoints of the part of the lane's region
 * (its rows ylo .. yhi) inside each interval the row spans, their offset y and weight wt (the
 * sub-row's height; 0 where the region misses the interval).  box: the pixel row's strip
 * [dy - 1/2, dy + 1/2].  ray: the intervals [dy, dy + 1] (blend 1 - f) and [dy - 1, dy]
 * (blend f), f = y - floor(y), since row dy's weight in the bilinear blend falls off linearly */
#if DC_RAY
#define DC_NSUB (2 * m)
#define DC_SUB(n, y, wt) do { const int kk = (n) % m; const float lo_ = (float)((n) < m ? dy : dy - 1);   \
        const vf sa_ = vfmax(ylo, (vf)(lo_)), h_ = vfmax(vfmin(yhi, (vf)(lo_ + 1.0f)) - sa_, 0.0f) * inv_m; \
        y = sa_ + ((float)kk + 0.5f) * h_;                                                                  \
        wt = (n) < m ? h_ * (1.0f - (y - lo_)) : h_ * (y - lo_); } while (0)
#else
#define DC_NSUB m
#define DC_SUB(n, y, wt) do { const vf sa_ = vfmax(ylo, (vf)((float)dy - 0.5f));                           \
        wt = vfmax(vfmin(yhi, (vf)((float)dy + 0.5f)) - sa_, 0.0f) * inv_m;                                \
        y = sa_ + ((float)(n) + 0.5f) * wt; } while (0)
#endif

/* the kernel table (table_mode 1 and 3 write it, 2 and 4 read it), per key (an output row for
 * modes 1, 2; a work-item's column of segments for 3, 4): DC_THEAD(nv) floats (usable flag, d0,
 * d1, then the area as nv floats) and per image row dy = d0 .. d1 DC_TENTRY(nv) floats (mode,
 * kb0, ka0, nb, na, then om, wb[DC_SLOTS], wa[DC_SLOTS] as nv floats each).  nv: the floats of a
 * value, 1 where every lane's is the same (a row key), DC_LANES where lanes differ (a column key) */
#define DC_THEAD(nv) (3 + (nv))
#define DC_TENTRY(nv) (5 + (1 + 2 * DC_SLOTS) * (nv))
inline vf dc_tget(__global const float *e, int v, int nv)
{
#if DC_LANES == 16
    if (nv != 1)
        return dc_load16(e + (size_t)v * 16);
#endif
    return (vf)(e[v]);
}
inline void dc_tput(__global float *e, int v, int nv, vf x)
{
#if DC_LANES == 16
    if (nv != 1) {
        __global float *q = e + (size_t)v * 16;
        vstore4(x.s0123, 0, q); vstore4(x.s4567, 1, q); vstore4(x.s89ab, 2, q); vstore4(x.scdef, 3, q);
        return;
    }
#endif
    e[v] = dc_lane0(x);
}

/* a mode-1 row's reads (p: the row's planes, plane 0 at column 0): hi parts om (P(kb0) - P(ka0)),
 * the rest om (lo(kb0) - lo(ka0)) plus the slots' weights WB(t) (nb slots from kb0) and WA(t) (na
 * from ka0), added to h* and q* (a macro: the table's reader reads each weight from the table where
 * it is used, holding no array of them in registers; passing it a null array instead made clang
 * emit llvm.assume, which Oclgrind cannot run) */
#define DC_ROW_LOADS(p, pitch, xw0, kb0, ka0, nb, na, om, WB, WA, h0, h1, h2, h3, q0, q1, q2, q3) do {          \
    const vf om_ = (om);                                                                                  \
    (h0) += om_ * (VLOAD(p, xw0 + kb0) - VLOAD(p, xw0 + ka0));                                            \
    (h1) += om_ * (VLOAD(p + pitch, xw0 + kb0) - VLOAD(p + pitch, xw0 + ka0));                            \
    (h2) += om_ * (VLOAD(p + (size_t)2 * pitch, xw0 + kb0) - VLOAD(p + (size_t)2 * pitch, xw0 + ka0));    \
    (h3) += om_ * (VLOAD(p + (size_t)3 * pitch, xw0 + kb0) - VLOAD(p + (size_t)3 * pitch, xw0 + ka0));    \
    (q0) += om_ * (VLOAD(p + (size_t)4 * pitch, xw0 + kb0) - VLOAD(p + (size_t)4 * pitch, xw0 + ka0));    \
    (q1) += om_ * (VLOAD(p + (size_t)5 * pitch, xw0 + kb0) - VLOAD(p + (size_t)5 * pitch, xw0 + ka0));    \
    (q2) += om_ * (VLOAD(p + (size_t)6 * pitch, xw0 + kb0) - VLOAD(p + (size_t)6 * pitch, xw0 + ka0));    \
    (q3) += om_ * (VLOAD(p + (size_t)7 * pitch, xw0 + kb0) - VLOAD(p + (size_t)7 * pitch, xw0 + ka0));    \
    for (int t = 0; t < DC_SLOTS; ++t) {                                                                  \
        if (t < (nb)) {                                                                                   \
            const ptrdiff_t o = (ptrdiff_t)(xw0) + (kb0) + t;                                             \
            const vf w = WB(t);                                                                           \
            (q0) += w * VLOAD(p + (size_t)8 * pitch, o);                                                  \
            (q1) += w * VLOAD(p + (size_t)9 * pitch, o);                                                  \
            (q2) += w * VLOAD(p + (size_t)10 * pitch, o);                                                 \
            (q3) += w * VLOAD(p + (size_t)11 * pitch, o);                                                 \
        }                                                                                                 \
        if (t < (na)) {                                                                                   \
            const ptrdiff_t o = (ptrdiff_t)(xw0) + (ka0) + t;                                             \
            const vf w = WA(t);                                                                           \
            (q0) -= w * VLOAD(p + (size_t)8 * pitch, o);                                                  \
            (q1) -= w * VLOAD(p + (size_t)9 * pitch, o);                                                  \
            (q2) -= w * VLOAD(p + (size_t)10 * pitch, o);                                                 \
            (q3) -= w * VLOAD(p + (size_t)11 * pitch, o);                                                 \
        }                                                                                                 \
    } } while (0)
/* the row's reads with its slot weights in arrays wb, wa */
/* always inlined: a GPU build that kept it a call left ptxas an unresolved extern (C99 inline) */
__attribute__((always_inline)) inline void dc_row_loads(__global const float *p, size_t pitch, int xw0, int kb0,
                                                        int ka0, int nb, int na, vf om, const vf *wb, const vf *wa,
                                                        vf *h0, vf *h1, vf *h2, vf *h3, vf *q0, vf *q1, vf *q2,
                                                        vf *q3)
{
#define DC_WB_(t) wb[t]
#define DC_WA_(t) wa[t]
    DC_ROW_LOADS(p, pitch, xw0, kb0, ka0, nb, na, om, DC_WB_, DC_WA_, *h0, *h1, *h2, *h3, *q0, *q1, *q2, *q3);
#undef DC_WB_
#undef DC_WA_
}

#if DC_LEVEL_BLEND
/* The level blend's tables (table_mode 5-7, see the header).  A group is two or three
 * consecutive levels (group g < nlev - 1: levels g, g + 1; else g - (nlev - 1) .. + 2), its table
 * after the levels' (nlev keys of tstride floats), 2 + trows DC_GENTRY floats each: its rows d0, d1,
 * then per image row: a flag (1: as below; 0: no level reads the row; -1: the moved slots exceed
 * DC_SLOTS, read level by level), the common bases kb, ka and slot counts nb, na, then om and the
 * b end's and the a end's slots, each as level 0's value (over its area) and the other levels'
 * differences from it (so that a lane's weight is v0 + t1 (v1 - v0) + t2 (v2 - v0), t the tent
 * weights of levels 1, 2) */
#define DC_GENTRY (8 + 6 * DC_SLOTS)

/* level l's entry for image row dy (its kernel table), or 0 where the level reads nothing there */
inline __global const float *dc_level_entry(__global const float *table, int tstride, int l, int dy)
{
    __global const float *Tl = table + (size_t)l * tstride;
    if (Tl[0] == 0.0f || dy < (int)Tl[1] || dy > (int)Tl[2])
        return 0;
    __global const float *e = Tl + DC_THEAD(1) + (size_t)(dy - (int)Tl[1]) * DC_TENTRY(1);
    return e[0] == 1.0f ? e : 0;
}

/* entry e's end (0: b, 1: a) moved to a base s columns below its own: slot t's weight.  The prefix
 * over those s columns becomes slots of the full weight om (box: P(k + 1) - P(k) = I(k); ray:
 * Q(k + 1) - Q(k) = (I(k) + I(k + 1)) / 2) */
inline float dc_moved(__global const float *e, int end, int s, int t)
{
    const float om = e[5];
#if DC_RAY
    float v = (t < s ? 0.5f * om : 0.0f) + (t >= 1 && t <= s ? 0.5f * om : 0.0f);
#else
    float v = t < s ? om : 0.0f;
#endif
    __global const float *w = end ? e + 6 + DC_SLOTS : e + 6;  /* the end's slots */
    if (t >= s && t - s < (int)e[3 + end])
        v += w[t - s];
    return v;
}

/* the common bases and slot counts of levels l0 .. l0 + k - 1 at image row dy; the levels that read it */
inline int dc_level_bases(__global const float *table, int tstride, int l0, int k, int dy, int *kb, int *ka, int *nb,
                          int *na)
{
    int n = 0;
    *kb = 1 << 30;
    *ka = 1 << 30;
    *nb = 0;
    *na = 0;
    for (int i = 0; i < k; ++i) {
        __global const float *e = dc_level_entry(table, tstride, l0 + i, dy);
        if (e) {
            *kb = min(*kb, (int)e[1]);
            *ka = min(*ka, (int)e[2]);
            ++n;
        }
    }
    for (int i = 0; i < k; ++i) {
        __global const float *e = dc_level_entry(table, tstride, l0 + i, dy);
        if (e) {
            *nb = max(*nb, (int)e[1] - *kb + (int)e[3]);
            *na = max(*na, (int)e[2] - *ka + (int)e[4]);
        }
    }
    return n;
}

/* one image row of levels l0 .. l0 + k - 1 level by level (lam: each lane's tent weight over the
 * level's area): a group table row whose moved slots would exceed DC_SLOTS */
__attribute__((always_inline)) inline void dc_level_row(__global const float *table, int tstride, int l0, int k,
                                                        int dy, const vf *lam, __global const float *p, size_t pitch,
                                                        int xw0, vf *h0, vf *h1, vf *h2, vf *h3, vf *q0, vf *q1,
                                                        vf *q2, vf *q3)
{
    for (int i = 0; i < k; ++i) {
        __global const float *e = dc_level_entry(table, tstride, l0 + i, dy);
        if (!e)
            continue;
        const vf lw = lam[i];
        vf ob[DC_SLOTS], oa[DC_SLOTS];
        for (int t = 0; t < DC_SLOTS; ++t) {
            ob[t] = lw * e[6 + t];
            oa[t] = lw * e[6 + DC_SLOTS + t];
        }
        dc_row_loads(p, pitch, xw0, (int)e[1], (int)e[2], (int)e[3], (int)e[4], lw * e[5], ob, oa, h0, h1, h2, h3, q0,
                     q1, q2, q3);
    }
}

/* table_mode 7: group g's table from the levels' (one work-item per group) */
void dc_level_group(__global float *table, int tstride, int nlev, int g)
{
    const int trows = (tstride - DC_THEAD(1)) / DC_TENTRY(1);
    const int k = g < nlev - 1 ? 2 : 3, l0 = g < nlev - 1 ? g : g - (nlev - 1);
    __global float *G = table + (size_t)nlev * tstride + (size_t)g * (2 + trows * DC_GENTRY);
    int d0 = 1 << 30, d1 = -(1 << 30);
    for (int i = 0; i < k; ++i) {
        __global const float *Tl = table + (size_t)(l0 + i) * tstride;
        if (Tl[0] != 0.0f) {
            d0 = min(d0, (int)Tl[1]);
            d1 = max(d1, (int)Tl[2]);
        }
    }
    G[0] = (float)d0;
    G[1] = (float)d1;
    for (int dy = d0; dy <= d1 && dy - d0 < trows; ++dy) {
        __global float *E = G + 2 + (size_t)(dy - d0) * DC_GENTRY;
        int kb, ka, nb, na;
        if (!dc_level_bases(table, tstride, l0, k, dy, &kb, &ka, &nb, &na)) {
            E[0] = 0.0f;
            continue;
        }
        if (nb > DC_SLOTS || na > DC_SLOTS) {
            E[0] = -1.0f;
            continue;
        }
        E[0] = 1.0f;
        E[1] = (float)kb;
        E[2] = (float)ka;
        E[3] = (float)nb;
        E[4] = (float)na;
        __global const float *e[3];
        float inv[3];
        for (int i = 0; i < 3; ++i) {
            e[i] = i < k ? dc_level_entry(table, tstride, l0 + i, dy) : 0;
            inv[i] = e[i] ? 1.0f / table[(size_t)(l0 + i) * tstride + 3] : 0.0f;
        }
        float om[3];
        for (int i = 0; i < 3; ++i)
            om[i] = e[i] ? e[i][5] * inv[i] : 0.0f;
        E[5] = om[0];
        E[6] = om[1] - om[0];
        E[7] = k == 3 ? om[2] - om[0] : 0.0f;
        for (int end = 0; end < 2; ++end)
            for (int t = 0; t < DC_SLOTS; ++t) {
                float v[3];
                for (int i = 0; i < 3; ++i)
                    v[i] = e[i] ? dc_moved(e[i], end, (int)e[i][1 + end] - (end ? ka : kb), t) * inv[i] : 0.0f;
                __global float *o = E + 8 + end * 3 * DC_SLOTS;
                o[t] = v[0];
                o[DC_SLOTS + t] = v[1] - v[0];
                o[2 * DC_SLOTS + t] = k == 3 ? v[2] - v[0] : 0.0f;
            }
    }
}
#endif

__kernel void convolve_field(__global const float4 *img, __global const float *pre, __global float4 *dst,
                             const int ww, const int wh, const int pad, const int rx0, const int ry0, const int rw,
                             const int rh, const int fx0, const int fy0, const int sx0, const float c0,
                             const float gx, const float gy, const float o0x, const float o0y, const float kv,
                             const float R, const float squeeze, const int vig, const float K, const int m_max,
                             const int epc, __global const uchar *need, const int has_need,
                             __global const uchar *tiles, __global float *table, const int table_mode,
                             const int tstride, __global const float *levels, const int nlev)
{
#if DC_LEVEL_BLEND
    if (table_mode == 7) {  /* the level groups' table, from the levels' (one work-item per group) */
        if (get_global_id(1) == 0 && (int)get_global_id(0) < 2 * nlev - 3)
            dc_level_group(table, tstride, nlev, (int)get_global_id(0));
        return;
    }
#endif
    const int j = get_global_id(1);
    /* table_mode 5: one work-item per level of |c| (j), writing its kernel; 6 reads the levels */
    const int lvl_w = DC_LEVEL_BLEND && table_mode == 5, lvl_r = DC_LEVEL_BLEND && table_mode == 6;
    if (lvl_w ? j >= nlev : j >= rh)
        return;
    const int X0 = sx0 + DC_LANES * (int)get_global_id(0);  /* frame column of lane 0 */
    const int xw0 = X0 - fx0;                               /* its window column */
    if (xw0 >= rx0 + rw)
        return;
    const int yw = ry0 + j;
    /* table_mode 1 (3): this launch fills the table, one work-item per output row (per column of
     * segments, for any one row); 2 (4) reads it */
    const int writing = table_mode == 1 || table_mode == 3 || lvl_w, reading = table_mode == 2 || table_mode == 4;
    const int by_col = table_mode == 3 || table_mode == 4, nv = by_col ? DC_LANES : 1;
    /* tstride: the host's floats per key; the image rows a key holds follow from this build's
     * entry size, so a table the host sized for fewer slots holds fewer rows, never overruns */
    const int trows = table_mode ? (tstride - DC_THEAD(nv)) / DC_TENTRY(nv) : 0;
    if (writing && (lvl_w ? (int)get_global_id(0) : by_col ? j : (int)get_global_id(0)) != 0)
        return;  /* one writer per key (the launch's size is rounded up to the work-group's) */
    if (has_need && !writing) {  /* only the pixels the plan needs (auto: not those its rays overwrite) */
        int any_need = 0;
        for (int i = max(xw0, rx0); i < min(xw0 + DC_LANES, rx0 + rw); ++i)
            any_need |= need[(size_t)j * rw + (i - rx0)];
        if (!any_need) {
            for (int i = max(xw0, rx0); i < min(xw0 + DC_LANES, rx0 + rw); ++i)
                dst[(size_t)j * rw + (i - rx0)] = (float4)(0.0f);
            return;
        }
    }
    const float Y = (float)(yw + fy0);
    const vf X = (float)X0 + LANE_IDS;
    const vf xw = (float)xw0 + LANE_IDS;
    /* a level's writer: every lane at the level's radius (no vignetting: the kernel is |c|'s alone) */
    const vf c = lvl_w ? (vf)(levels[j]) : c0 + gx * X + gy * Y;
    const vf r = vfabs(c);
    const vf rx = r, ry = squeeze * r;
#if DC_RAY
    const vi ident = r < DC_RAY_IDENT, live = r >= DC_RAY_IDENT;
#else
    const vi ident = (rx <= 0.5f) & (ry <= 0.5f), live = (rx > 0.5f) | (ry > 0.5f);
#endif  /* live spelt out: Oclgrind 21.10 evaluated a vector's ! as 0 */
    /* the segment's sub-rows */
    const int S0 = X0 - (X0 % DC_SEG + DC_SEG) % DC_SEG;
    const float ca = lvl_w ? levels[j] : c0 + gx * (float)S0 + gy * Y;
    const float cb = lvl_w ? levels[j] : c0 + gx * (float)(S0 + DC_SEG - 1) + gy * Y;
    const float rs = (ca * cb <= 0.0f) ? 0.0f : fmin(fabs(ca), fabs(cb));
    float rmin = fmin(rs, squeeze * rs);
    if (vig) {  /* a thin lens needs as many sub-rows as a small disk: half its width, from below */
        const float oyv = o0y + kv * Y;
        const float oxa = o0x + kv * (float)S0, oxb = o0x + kv * (float)(S0 + DC_SEG - 1);
        const float ra = fabs(ca), rb = fabs(cb);
        const float ta = ra * R, tb = rb * R;
        const float ea = fmin(ra, squeeze * ra), eb = fmin(rb, squeeze * rb);
        rmin = fmin(rmin, fmax(0.5f * ((ea + ta) - ta * (fabs(oxa) + fabs(oyv))), 0.0f));
        rmin = fmin(rmin, fmax(0.5f * ((eb + tb) - tb * (fabs(oxb) + fabs(oyv))), 0.0f));
    }
    rmin = fmax(rmin, 1.0f);  /* below a pixel the rule's error no longer grows */
    int m = 1;
    float m15 = 1.0f;  /* m^1.5 */
    while (m < m_max && m15 * rmin < K) {
        m *= 2;
        m15 *= 2.8284271f;
    }
    const float inv_m = 1.0f / (float)m;
    const float is = 1.0f / squeeze;
    const vf rx2 = rx * rx;
    const vf cx2 = c * (o0x + kv * X) * R, cy2 = c * (o0y + kv * Y) * R, R2 = r * R, R2s = R2 * R2;
    vf ylo = -ry, yhi = ry;
    if (vig) {
        ylo = vfmax(ylo, cy2 - R2);
        yhi = vfmin(yhi, cy2 + R2);
    }
    if (!writing) {   /* nothing but zeros within the work-item's reach: zeros (exactly what the sums give) */
        const float reach = dc_hmax(vfmax(rx, ry)) + 2.0f;
        const int ntx = (ww + 15) / 16, nty = (wh + 15) / 16;
        const int tx0 = max((int)floor(((float)xw0 - reach) / 16.0f), 0);
        const int tx1 = min((int)floor(((float)(xw0 + DC_LANES - 1) + reach) / 16.0f), ntx - 1);
        const int ty0 = max((int)floor(((float)yw - reach) / 16.0f), 0);
        const int ty1 = min((int)floor(((float)yw + reach) / 16.0f), nty - 1);
        int found = 0;
        for (int ty = ty0; ty <= ty1 && !found; ++ty)
            for (int tx = tx0; tx <= tx1; ++tx)
                if (tiles[(size_t)ty * ntx + tx]) {
                    found = 1;
                    break;
                }
        if (!found) {
            for (int i = max(xw0, rx0); i < min(xw0 + DC_LANES, rx0 + rw); ++i)
                dst[(size_t)j * rw + (i - rx0)] = (float4)(0.0f);
            return;
        }
    }
    const float Ylo = dc_hmin(vsel((vf)(3.0e38f), ylo, live)), Yhi = dc_hmax(vsel((vf)(-3.0e38f), yhi, live));
    const size_t pitch = (size_t)ww + 2 * (size_t)pad;
    const int lim = pad;
#if DC_RAY
    const float ext = 1.0f;   /* an image row's sub-rows lie within [dy - 1, dy + 1] */
    const float uofs = 0.0f;
#else
    const float ext = 0.5f;   /* within [dy - 1/2, dy + 1/2] */
    const float uofs = 0.5f;
    const vf xl = -0.5f - xw, xr = (float)ww - 0.5f - xw;  /* the window in offsets */
#endif
    vf h0 = 0.0f, h1 = 0.0f, h2 = 0.0f, h3 = 0.0f, q0 = 0.0f, q1 = 0.0f, q2 = 0.0f, q3 = 0.0f;
    vf area = 0.0f;
    int tabled = 0;
    const size_t key = by_col ? get_global_id(0) : (size_t)j;  /* a level's writer: j, the level */
    __global float *T = table + key * (size_t)tstride;
    vf wid = 0.0f;  /* the level blend: the identity level's share (its kernel is the pixel itself) */
#if DC_LEVEL_BLEND
    if (lvl_r && dc_any(live)) {
        /* each lane's kernel is the tent blend in |c| of the levels' kernels, each normalised by its
         * own area; this work-item's lanes span the levels l0 .. l1 (see the header) */
        const vf rr = vclamp(r, levels[0], levels[nlev - 1]);
        /* the levels and the fallbacks are the 16-pixel segment's, in both profiles */
#if DC_LANES == 16
        const float rlo = dc_hmin(rr), rhi = dc_hmax(rr);
#else
        float rlo = 3.0e38f, rhi = -3.0e38f;
        for (int i = 0; i < DC_SEG; ++i) {
            const float ri = clamp(fabs(c0 + gx * ((float)S0 + (float)i) + gy * Y), levels[0], levels[nlev - 1]);
            rlo = fmin(rlo, ri);
            rhi = fmax(rhi, ri);
        }
#endif
        int l0 = 0;
        while (l0 + 2 < nlev && levels[l0 + 1] <= rlo)
            ++l0;
        int l1 = l0 + 1;
        while (l1 + 1 < nlev && levels[l1] < rhi)
            ++l1;
        int ok = l1 - l0 < DC_LEVELS;
        for (int l = l0; l < l1 && ok; ++l)
            ok = levels[nlev + l] != 0.0f;  /* an interval the planner could not blend within its bound */
        int d0 = 1 << 30, d1 = -(1 << 30);
        for (int l = l0; l <= l1 && ok; ++l) {
            __global const float *Tl = table + (size_t)l * tstride;
            if (Tl[0] != 0.0f) {
                d0 = min(d0, (int)Tl[1]);
                d1 = max(d1, (int)Tl[2]);
            } else if (!DC_IDENT_R(levels[l])) {
                ok = 0;  /* a level off the table (never, within the table's radii): the lanes' own path */
            }
        }
        if (ok && epc) {  /* with epc, only where no chord leaves the window */
            const float reach = levels[l1] + 2.0f;
            ok = (float)(S0 - fx0) - reach >= 0.0f && (float)(S0 - fx0 + DC_SEG - 1) + reach <= (float)(ww - 1) &&
                 yw + d0 >= 0 && yw + d1 < wh;
        }
        if (ok) {
            tabled = 1;
            area = 1.0f;  /* the levels' kernels are normalised */
            const int k = l1 - l0 + 1;
            vf tw[DC_LEVELS], lam[DC_LEVELS];  /* the lanes' tent weights; over each level's area */
            for (int i = 0; i < DC_LEVELS; ++i) {
                tw[i] = 0.0f;
                lam[i] = 0.0f;
            }
            for (int i = 0; i < k; ++i) {
                const int l = l0 + i;
                const float L = levels[l];
                vf w = 0.0f;
                /* the interval [L_i, L_{i+1}] holding rr: the last i with L_i <= rr (at most n - 2) */
                if (l + 1 < nlev) {
                    const float Lb = levels[l + 1];
                    const vi in = l + 2 == nlev ? (rr == rr) : (rr < Lb);
                    w = vsel(w, (Lb - rr) / (Lb - L), (rr >= L) & in);
                }
                if (l > 0) {
                    const float La = levels[l - 1];
                    const vi in = l + 1 == nlev ? (rr == rr) : (rr < L);
                    w = vsel(w, (rr - La) / (L - La), (rr >= La) & in);
                }
                tw[i] = w;
                __global const float *Tl = table + (size_t)l * tstride;
                if (Tl[0] == 0.0f)
                    wid += w;
                else
                    lam[i] = w * (1.0f / Tl[3]);
            }
            {
                /* two or three levels: their moved slots, over their areas, are in the group table */
                const int g = k == 2 ? l0 : nlev - 1 + l0;
                __global const float *G = table + (size_t)nlev * tstride + (size_t)g * (2 + trows * DC_GENTRY);
                const int g0 = (int)G[0], g1 = (int)G[1];
                const vf t1 = tw[1], t2 = tw[2];
                for (int dy = g0; dy <= g1; ++dy) {
                    if (yw + dy < 0 || yw + dy >= wh)
                        continue;
                    __global const float *E = G + 2 + (size_t)(dy - g0) * DC_GENTRY;
                    if (E[0] == 0.0f)
                        continue;
                    __global const float *p = pre + (size_t)(yw + dy) * 12 * pitch + pad;
                    if (E[0] < 0.0f) {  /* the moved slots would exceed DC_SLOTS: level by level */
                        dc_level_row(table, tstride, l0, k, dy, lam, p, pitch, xw0, &h0, &h1, &h2, &h3, &q0, &q1,
                                     &q2, &q3);
                        continue;
                    }
                    const int nb = (int)E[3], na = (int)E[4], ns = max(nb, na);
                    vf wb[DC_SLOTS], wa[DC_SLOTS];
                    for (int t = 0; t < DC_SLOTS; ++t) {
                        wb[t] = 0.0f;
                        wa[t] = 0.0f;
                    }
                    for (int t = 0; t < DC_SLOTS; ++t) {
                        if (t >= ns)
                            break;
                        wb[t] = E[8 + t] + t1 * E[8 + DC_SLOTS + t] + t2 * E[8 + 2 * DC_SLOTS + t];
                        wa[t] = E[8 + 3 * DC_SLOTS + t] + t1 * E[8 + 4 * DC_SLOTS + t] + t2 * E[8 + 5 * DC_SLOTS + t];
                    }
                    const vf om = E[5] + t1 * E[6] + t2 * E[7];
                    dc_row_loads(p, pitch, xw0, (int)E[1], (int)E[2], nb, na, om, wb, wa, &h0, &h1, &h2, &h3, &q0,
                                 &q1, &q2, &q3);
                }
            }
        }
    }
#endif
    if (reading && T[0] != 0.0f) {
        /* every pixel of this row (of this column) has the same kernel (the host's condition: no
         * vignetting, c constant along rows (columns)), computed once by the writing launch: only
         * the reads here.  With epc, only where no chord leaves the window (the area is then the
         * table's, which counts every row of the full chords). */
        const float reach = dc_hmax(rx) + 2.0f;  /* the chords' horizontal reach */
        const int d0 = (int)T[1], d1 = (int)T[2];
        if (!epc || ((float)xw0 - reach >= 0.0f && (float)(xw0 + DC_LANES - 1) + reach <= (float)(ww - 1) &&
                     (!by_col || (yw + d0 >= 0 && yw + d1 < wh)))) {
            tabled = 1;
            area = dc_tget(T + 3, 0, nv);
            for (int dy = d0; dy <= d1; ++dy) {
                __global const float *e = T + DC_THEAD(nv) + (size_t)(dy - d0) * DC_TENTRY(nv);
                if (e[0] != 1.0f || yw + dy < 0 || yw + dy >= wh)
                    continue;  /* only mode-1 rows of the window read the image (mode 2 leaves the flag 0) */
                /* the slot weights read where they are used, only the slots the row reads */
                __global const float *rp = pre + (size_t)(yw + dy) * 12 * pitch + pad;
                const int kb0 = (int)e[1], ka0 = (int)e[2], nb = (int)e[3], na = (int)e[4];
#define DC_WB_(t) dc_tget(e + 5, 1 + (t), nv)
#define DC_WA_(t) dc_tget(e + 5, 1 + DC_SLOTS + (t), nv)
                DC_ROW_LOADS(rp, pitch, xw0, kb0, ka0, nb, na, dc_tget(e + 5, 0, nv), DC_WB_, DC_WA_, h0, h1, h2, h3,
                             q0, q1, q2, q3);
#undef DC_WB_
#undef DC_WA_
            }
        }
    }
    int usable = 1;  /* writing: no mode-2 row, and the rows fit the table */
    if (!tabled && dc_any(live)) {
#if DC_RAY
        const int d0 = (int)floor(Ylo), d1 = (int)ceil(Yhi);
#else
        const int d0 = (int)floor(Ylo + 0.5f), d1 = (int)floor(Yhi + 0.5f);
#endif
        if (writing) {
            T[1] = (float)d0;
            T[2] = (float)d1;
            usable = d1 - d0 + 1 <= trows;
        }
        for (int dy = d0; dy <= d1 && usable; ++dy) {
            const int row_y = yw + dy;
            /* a column key's or a level's writer: any row (its readers are other rows) */
            const int in = (row_y >= 0 && row_y < wh) || (writing && (by_col || lvl_w));
            const float ya = (float)dy - ext, yb = (float)dy + ext;
            __global const float *p = pre + (size_t)(row_y >= 0 && row_y < wh ? row_y : 0) * 12 * pitch + pad;
            /* the ends' columns over the row's sub-rows, per lane, from the regions' extremes there */
            const vi here = live & (ylo < yb) & (yhi > ya);
            int kb0 = 0, kb1 = 0, ka0 = 0, ka1 = 0, mode = 0;  /* 0: area only, 1: slots, 2: sub-row by sub-row */
            if (in && dc_any(here)) {
                vf e1lo, e1hi, e2lo, e2hi;
                dc_hrange(ya * is, yb * is, (vf)(0.0f), rx2, &e1lo, &e1hi);
                vf bmin = e1lo, bmax = e1hi, amin = -e1hi, amax = -e1lo;
                if (vig) {
                    dc_hrange(ya, yb, cy2, R2s, &e2lo, &e2hi);
                    bmin = vfmin(bmin, cx2 + e2lo);
                    bmax = vfmin(bmax, cx2 + e2hi);
                    amin = vfmax(amin, cx2 - e2hi);
                    amax = vfmax(amax, cx2 - e2lo);
                }
                kb0 = (int)dc_hmin(vsel((vf)(3.0e38f), vfloor(bmin + uofs - 0.01f), here));
                kb1 = (int)dc_hmax(vsel((vf)(-3.0e38f), vfloor(bmax + uofs + 0.01f), here));
                ka0 = (int)dc_hmin(vsel((vf)(3.0e38f), vfloor(amin + uofs - 0.01f), here));
                ka1 = (int)dc_hmax(vsel((vf)(-3.0e38f), vfloor(amax + uofs + 0.01f), here));
#if DC_RAY
                mode = (kb1 - kb0 + 2 <= DC_SLOTS && ka1 - ka0 + 2 <= DC_SLOTS) ? 1 : 2;
#else
                mode = (kb1 - kb0 + 1 <= DC_SLOTS && ka1 - ka0 + 1 <= DC_SLOTS) ? 1 : 2;
#endif
            } else if (epc && !in) {
                if (writing)
                    T[DC_THEAD(nv) + (size_t)(dy - d0) * DC_TENTRY(nv)] = 0.0f;
                continue;  /* nothing of the window here: no area, no image */
            }
            if (writing && mode == 2)
                usable = 0;  /* a row read sub-row by sub-row: this output row takes the lanes' own path */
#if DC_RAY
            const int nb = kb1 - kb0 + 2, na = ka1 - ka0 + 2;
#else
            const int nb = kb1 - kb0 + 1, na = ka1 - ka0 + 1;
#endif
            const int ns = max(nb, na);
            /* slot weights: end e at slot t (column k0 + t) of every sub-row */
            vf wb[DC_SLOTS], wa[DC_SLOTS];
            for (int t = 0; t < DC_SLOTS; ++t) {
                wb[t] = 0.0f;
                wa[t] = 0.0f;
            }
            vf om = 0.0f;  /* sum of the sub-rows' weights, per lane */
            for (int n = 0; n < DC_NSUB; ++n) {
                vf y, wt;
                DC_SUB(n, y, wt);
                vf a, b;
                const vi ok = live & (wt > 0.0f) & dc_chord(y, rx2, is, vig, cx2, cy2, R2s, &a, &b);
                if (!dc_any(ok))
                    continue;
                if (!epc || writing)
                    area += vsel((vf)(0.0f), wt * (b - a), ok);
                else
#if DC_RAY
                    area += vsel((vf)(0.0f), wt * dc_cum1_span(ww, xw, a, b), ok);
#else
                    area += vsel((vf)(0.0f), wt * vfmax(vfmin(b, xr) - vfmax(a, xl), 0.0f), ok);
#endif
                if (mode == 2 && !writing) {
                    dc_chord_row(p, pitch, xw0, xw, a, b, ok, wt, &h0, &h1, &h2, &h3, &q0, &q1, &q2, &q3, lim);
                    continue;
                }
                if (mode == 0)
                    continue;
                const vf w = vsel((vf)(0.0f), wt, ok);
                om += w;
                /* the ends from each slot's start, in offsets from the lane's own column (not
                 * through the absolute column, whose float32 rounding a short chord would feel) */
                const vf ub = b + (uofs - (float)kb0), ua = a + (uofs - (float)ka0);
                for (int t = 0; t < DC_SLOTS; ++t) {
                    if (t >= ns)
                        break;
                    const vf sb = vclamp(ub - (float)t, 0.0f, 1.0f), sa = vclamp(ua - (float)t, 0.0f, 1.0f);
#if DC_RAY
                    const vf Bb = 0.5f * sb * sb, Ba = 0.5f * sa * sa;
                    wb[t] += w * (sb - Bb);
                    wa[t] += w * (sa - Ba);
                    if (t + 1 < DC_SLOTS) {
                        wb[t + 1] += w * Bb;
                        wa[t + 1] += w * Ba;
                    }
#else
                    wb[t] += w * sb;
                    wa[t] += w * sa;
#endif
                }
            }
            if (writing) {  /* a row key: lane 0's terms (every lane's are the same); a column key: each lane's */
                __global float *e = T + DC_THEAD(nv) + (size_t)(dy - d0) * DC_TENTRY(nv);
                e[0] = (float)mode;
                e[1] = (float)kb0;
                e[2] = (float)ka0;
                e[3] = (float)nb;
                e[4] = (float)na;
                dc_tput(e + 5, 0, nv, om);
                for (int t = 0; t < DC_SLOTS; ++t) {
                    dc_tput(e + 5, 1 + t, nv, wb[t]);
                    dc_tput(e + 5, 1 + DC_SLOTS + t, nv, wa[t]);
                }
                continue;
            }
            if (mode != 1)
                continue;
            dc_row_loads(p, pitch, xw0, kb0, ka0, nb, na, om, wb, wa, &h0, &h1, &h2, &h3, &q0, &q1, &q2, &q3);
        }
    }
    if (writing) {
        T[0] = (float)(usable && dc_any(live));
        dc_tput(T + 3, 0, nv, area);
        return;
    }
    const vf inv = vsel((vf)(0.0f), 1.0f / area, area > 0.0f);
    const vf o0 = (h0 + q0) * inv, o1 = (h1 + q1) * inv, o2 = (h2 + q2) * inv, o3 = (h3 + q3) * inv;
#if DC_LANES == 16
    /* lane by lane, by swizzle (no vstore16: see the header) */
#define DC_LANE(i, s)                                                                                   \
    if (xw0 + (i) >= rx0 && xw0 + (i) < rx0 + rw) {                                                     \
        const float4 px_ = img[(size_t)yw * ww + xw0 + (i)];                                            \
        const float4 o_ = (float4)(o0.s, o1.s, o2.s, o3.s);                                             \
        dst[(size_t)j * rw + (xw0 + (i) - rx0)] = ident.s ? px_ : (wid.s != 0.0f ? o_ + wid.s * px_ : o_);  \
    }
    DC_LANE(0, s0) DC_LANE(1, s1) DC_LANE(2, s2) DC_LANE(3, s3) DC_LANE(4, s4) DC_LANE(5, s5) DC_LANE(6, s6)
    DC_LANE(7, s7) DC_LANE(8, s8) DC_LANE(9, s9) DC_LANE(10, sa) DC_LANE(11, sb) DC_LANE(12, sc) DC_LANE(13, sd)
    DC_LANE(14, se) DC_LANE(15, sf)
#undef DC_LANE
#else
    if (xw0 >= rx0) {
        const float4 px_ = img[(size_t)yw * ww + xw0], o_ = (float4)(o0, o1, o2, o3);
        dst[(size_t)j * rw + (xw0 - rx0)] = ident ? px_ : (wid != 0.0f ? o_ + wid * px_ : o_);
    }
#endif
}
