/* convolve_field.cl -- the lens field's per-pixel disk kernel (docs/design.md §8).
 *
 * Math.  Output pixel x (window coordinates xw, yw) has its own kernel: the region
 *     E  = { u : (u_x / rx)^2 + (u_y / ry)^2 <= 1 },  rx = |c|, ry = s |c|
 * (the disk, or with squeeze s the ellipse), and with vignetting also inside the disk
 *     V  = { u : |u - c o R| <= |c| R }
 * with c = c0 + gx X + gy Y, o = (o0x + kv X, o0y + kv Y) at frame pixel (X, Y) = (xw + fx0,
 * yw + fy0) (frame coordinates, so that a render in passes computes each pixel's kernel as the
 * one-pass render does), R the aperture's support.
 * The output is the region's integral of the image, divided by its area:
 *   box (DC_RAY 0, area coverage):  int_region Ibox(x + u) du / area, Ibox the image constant
 *       over each unit pixel -- the exact coverage kernel's convolution;
 *   ray (DC_RAY 1, the rays' limit): int_region Ilin(x + u) du / area, Ilin the image's
 *       bilinear interpolant -- the convolution with the region smoothed by the tent.
 * Along x each chord of the region is integrated exactly from row prefix sums; along y the
 * integral is the midpoint rule on m sub-rows per pixel row, m = the least power of two with
 * m * min(rx, ry) >= K, at most m_max (the planner measures the rule's L1 kernel error
 * against a converged one and picks K: defocus_cl/planner/field.py, PixelKernel).
 *   box: sub-row y_s = dy - 1/2 + (k + 1/2) / m of pixel row dy reads image row yw + dy;
 *   ray: sub-row y_s = j + (k + 1/2) / m reads rows yw + j and yw + j + 1 blended by its
 *        fraction.
 * Boundary.  Rows and columns outside the window are zero.  epc != 0: the area is the part
 * of the region inside the window (the same rule over an image of ones), so the result is
 * divided by beta; else the full area.  The planner's window covers the kernel's reach
 * wherever it is not the frame's edge.
 * Identity.  box: a region within its own pixel (rx, ry <= 1/2) returns the pixel as it is.
 *   ray: c == 0 does.
 * Prefix rows.  prefix_rows writes per window row, pitch ww + 2 float4:
 *   box: P[i] = sum_{k < i} I[k], i = 0 .. ww;
 *   ray: Q[k + 1] = int_{-1}^{k} Ilin, k = -1 .. ww (I[-1] = I[ww] = 0);
 * as a compensated pair hi + lo (Knuth's two-sum; FP_CONTRACT off), so a chord's sum keeps
 * float32's relative precision however far along the row it lies.
 * Buffers: img ww x wh float4 row-major (the window); hi, lo wh x (ww + 2) float4; dst
 * rw x rh float4 (the region, at (rx0, ry0) in the window).
 * Work: prefix_rows one work-item per row; convolve_field a 2-D range over (rw, rh).
 * -D switches: DC_RAY 0 (default) box, 1 ray.
 * Launched by OpenCLBackend.convolve_field (defocus_cl/backends/opencl_backend.py) through
 * cl_launch.PREFIX_ROWS and cl_launch.CONVOLVE_FIELD; its NumPy twin is
 * defocus_cl.lens_kernel.convolve_field.
 */
#pragma OPENCL FP_CONTRACT OFF
#ifndef DC_RAY
#define DC_RAY 0
#endif

__kernel void prefix_rows(__global const float4 *img, __global float4 *pre, const int ww, const int wh)
{
    const int y = get_global_id(0);
    if (y >= wh)
        return;
    __global const float4 *row = img + (size_t)y * ww;
    __global float4 *p = pre + (size_t)y * (ww + 2) * 3;
    float4 s = (float4)(0.0f), e = (float4)(0.0f);
#if DC_RAY
    /* entry k + 1: Q(k) = int_{-1}^{k} Ilin, and I[k] (entry 0: Q(-1) = 0, I[-1] = 0) */
    float4 prev = (float4)(0.0f);
    p[0] = s; p[1] = e; p[2] = prev;
    for (int k = 0; k <= ww; ++k) {
        const float4 cur = k < ww ? row[k] : (float4)(0.0f);
        const float4 v = 0.5f * (prev + cur);
        prev = cur;
#else
    /* entry k: P[k] = sum_{i < k} I[i], and I[k] (I[ww] = 0) */
    for (int k = 0; k <= ww; ++k) {
        const float4 cur = k < ww ? row[k] : (float4)(0.0f);
        p[(size_t)3 * k] = s; p[(size_t)3 * k + 1] = e; p[(size_t)3 * k + 2] = cur;
        const float4 v = cur;
#endif
        const float4 t = s + v;
        const float4 bp = t - s;
        e += (s - (t - bp)) + (v - bp);
        s = t;
#if DC_RAY
        p[(size_t)3 * (k + 1)] = s; p[(size_t)3 * (k + 1) + 1] = e; p[(size_t)3 * (k + 1) + 2] = cur;
#endif
    }
#if !DC_RAY
    p[(size_t)3 * (ww + 1)] = s; p[(size_t)3 * (ww + 1) + 1] = e; p[(size_t)3 * (ww + 1) + 2] = (float4)(0.0f);
#endif
}

/* the chord [a, b] of the kernel's region at sub-row offset y (pixels from the centre);
 * returns 0 where the sub-row misses it */
inline int dc_chord(float y, float rx, float ry, int vig, float cx2, float cy2, float R2, float *a, float *b)
{
    const float t = y / ry;
    const float q = 1.0f - t * t;
    if (!(q > 0.0f))
        return 0;
    const float h = rx * sqrt(q);
    float lo = -h, up = h;
    if (vig) {
        const float d = y - cy2;
        const float q2 = R2 * R2 - d * d;
        if (!(q2 > 0.0f))
            return 0;
        const float h2 = sqrt(q2);
        lo = fmax(lo, cx2 - h2);
        up = fmin(up, cx2 + h2);
    }
    *a = lo;
    *b = up;
    return up > lo;
}

#if DC_RAY
/* int_{-1}^{X} Ilin over a row (X in window pixel coordinates), as (hi part, rest) */
inline float4 dc_cum(__global const float4 *p, int ww, float X, float4 *rest)
{
    X = clamp(X, -1.0f, (float)ww);
    const int k = min((int)floor(X), ww - 1);
    const float t = X - (float)k;
    __global const float4 *e = p + (ptrdiff_t)3 * (k + 1);
    const float4 i0 = e[2], i1 = e[5];
    *rest = e[1] + (i0 * t + (i1 - i0) * (0.5f * t * t));
    return e[0];
}

/* the same for an image of ones over the window's width */
inline float dc_cum1(int ww, float X)
{
    X = clamp(X, -1.0f, (float)ww);
    if (X < 0.0f)
        return 0.5f * (X + 1.0f) * (X + 1.0f);
    const float e = (float)(ww - 1);
    if (X <= e)
        return 0.5f + X;
    const float t = X - e;
    return 0.5f + e + (t - 0.5f * t * t);
}
#else
/* int_{-1/2}^{X} Ibox over a row, as (hi part, rest) */
inline float4 dc_cum(__global const float4 *p, int ww, float X, float4 *rest)
{
    const float u = clamp(X + 0.5f, 0.0f, (float)ww);
    const int k = min((int)floor(u), ww - 1);
    __global const float4 *e = p + (size_t)3 * k;
    *rest = e[1] + e[2] * (u - (float)k);
    return e[0];
}
#endif

__kernel void convolve_field(__global const float4 *img, __global const float4 *pre, __global float4 *dst, const int ww, const int wh, const int rx0, const int ry0,
                             const int rw, const int rh, const int fx0, const int fy0, const float c0, const float gx, const float gy,
                             const float o0x, const float o0y, const float kv, const float R, const float squeeze,
                             const int vig, const float K, const int m_max, const int epc)
{
    const int i = get_global_id(0), j = get_global_id(1);
    if (i >= rw || j >= rh)
        return;
    const int xw = rx0 + i, yw = ry0 + j;
    const float X = (float)(xw + fx0), Y = (float)(yw + fy0);
    const float c = c0 + gx * X + gy * Y;
    const float r = fabs(c);
    const float rx = r, ry = squeeze * r;
    __global float4 *out = dst + (size_t)j * rw + i;
    const float4 self = img[(size_t)yw * ww + xw];
#if DC_RAY
    if (r == 0.0f) {
#else
    if (rx <= 0.5f && ry <= 0.5f) {
#endif
        *out = self;
        return;
    }
    const float cx2 = c * (o0x + kv * X) * R, cy2 = c * (o0y + kv * Y) * R, R2 = r * R;
    float ylo = -ry, yhi = ry;
    if (vig) {
        ylo = fmax(ylo, cy2 - R2);
        yhi = fmin(yhi, cy2 + R2);
    }
    const float rmin = fmin(rx, ry);
    int m = 1;
    float m15 = 1.0f;  /* m^1.5 */
    while (m < m_max && m15 * rmin < K) {
        m *= 2;
        m15 *= 2.8284271f;
    }
    const float inv_m = 1.0f / (float)m;
    const size_t pitch = ((size_t)ww + 2) * 3;
    const float xl = -0.5f - (float)xw, xr = (float)ww - 0.5f - (float)xw;  /* the window in offsets (box) */
    float4 tot = (float4)(0.0f);
    float area = 0.0f;
#if DC_RAY
    const int j0 = (int)floor(ylo), j1 = (int)ceil(yhi);
    for (int dj = j0; dj < j1; ++dj) {
        const int r0 = yw + dj, r1 = r0 + 1;
        const int in0 = r0 >= 0 && r0 < wh, in1 = r1 >= 0 && r1 < wh;
        float4 hs0 = (float4)(0.0f), rs0 = (float4)(0.0f), hs1 = (float4)(0.0f), rs1 = (float4)(0.0f);
        for (int k = 0; k < m; ++k) {
            const float fy = ((float)k + 0.5f) * inv_m;
            float a, b;
            if (!dc_chord((float)dj + fy, rx, ry, vig, cx2, cy2, R2, &a, &b))
                continue;
            const float Xa = (float)xw + a, Xb = (float)xw + b;
            if (epc)
                area += ((in0 ? (1.0f - fy) : 0.0f) + (in1 ? fy : 0.0f)) * (dc_cum1(ww, Xb) - dc_cum1(ww, Xa));
            else
                area += b - a;
            float4 ra, rb;
            if (in0) {
                const float4 hb = dc_cum(pre + (size_t)r0 * pitch, ww, Xb, &rb);
                const float4 ha = dc_cum(pre + (size_t)r0 * pitch, ww, Xa, &ra);
                hs0 += (1.0f - fy) * (hb - ha);
                rs0 += (1.0f - fy) * (rb - ra);
            }
            if (in1) {
                const float4 hb = dc_cum(pre + (size_t)r1 * pitch, ww, Xb, &rb);
                const float4 ha = dc_cum(pre + (size_t)r1 * pitch, ww, Xa, &ra);
                hs1 += fy * (hb - ha);
                rs1 += fy * (rb - ra);
            }
        }
        tot += (hs0 + rs0) + (hs1 + rs1);
    }
#else
    const int d0 = (int)floor(ylo + 0.5f), d1 = (int)floor(yhi + 0.5f);
    for (int dy = d0; dy <= d1; ++dy) {
        const int row_y = yw + dy;
        const int in = row_y >= 0 && row_y < wh;
        __global const float4 *row = pre + (size_t)(in ? row_y : 0) * pitch;
        float4 hs = (float4)(0.0f), rs = (float4)(0.0f);
        for (int k = 0; k < m; ++k) {
            float a, b;
            if (!dc_chord((float)dy - 0.5f + ((float)k + 0.5f) * inv_m, rx, ry, vig, cx2, cy2, R2, &a, &b))
                continue;
            if (!epc)
                area += b - a;
            if (!in)
                continue;
            if (epc)
                area += fmax(fmin(b, xr) - fmax(a, xl), 0.0f);
            float4 ra, rb;
            const float4 hb = dc_cum(row, ww, (float)xw + b, &rb);
            const float4 ha = dc_cum(row, ww, (float)xw + a, &ra);
            hs += hb - ha;
            rs += rb - ra;
        }
        tot += hs + rs;
    }
#endif
    *out = area > 0.0f ? tot / area : (float4)(0.0f);
}
