/* rpb_gather.cl -- reversed projection blur by ray gather (docs/design.md §3, "rpb").
 *
 * Math, per output pixel x (front layer k = 0 first):
 *     I(x) = sum_s w_s sum_k T_k(x, s) P_k(x + c_k s)  /  sum_s w_s
 *     T_k  = prod_{j<k} (1 - A_j(x + c_j s))
 * Layers are sampled bilinearly, zero outside the frame.  A ray stops as soon as
 * it is opaque (T == 0).  The layer `focus_layer` (coc exactly 0, at most one after
 * merging; -1 if none) is factored out: its term is P_f(x) * sum_s w_s T_f / sum_s w_s,
 * so an opaque in-focus front layer comes out exactly.  Sums run plainly over blocks of
 * BLOCK samples and the block sums are compensated (Kahan), so thousands of float32
 * samples stay within 1e-6 of float64.
 *
 * With front_split != 0 the front layer's colour is not tapped: it comes from the front
 * layer already convolved with the kernel the ray taps converge to (`front`, computed by the
 * caller), scaled to the coverage the rays see (front_share), and only the front's alpha is
 * tapped, from the alpha-only plane `front_alpha`, for the transmittance of the layers
 * behind.  Same limit, less sampling error, a quarter of the front taps' data.
 * rpb_gather_pair does the same for exactly two defocused layers with the back's
 * convolution known too (see there).
 *
 * Work: a 3-D range (tile_size / 4, tile_size, >= n_tiles); work-item (i, j, t) computes the
 * output pixels (tiles[2t] + 4i + 0..3, tiles[2t+1] + j) inside the out_w x out_h output
 * (tile_size must be a multiple of 4).  Pixels of
 * tiles not listed are left untouched, so `auto` renders coombs everywhere and rays only
 * where needed.  Output pixel (x, y) looks at layer pixel (x + ox, y + oy): the layers may
 * cover a larger window (a halo) than the output.
 *
 * Buffers:
 *   out     out_w*out_h float4, row-major premultiplied RGBA (written only inside the tiles)
 *   tiles   2 * n_tiles ints, the (x, y) origin of each tile
 *   mask    out_w*out_h bytes when has_mask: only pixels with mask != 0 are computed and
 *           written (a work-item whose 4 pixels are all unmasked returns at once);
 *           rpb_gather_pair always has one, whose value (1 or 2) picks the estimator
 *   layers  n_layers * H*W float4, layer k at offset k*H*W, front to back (H x W window)
 *   taps    n_samples * n_layers float4 (ox, oy, fx, fy): the ray offset c_k s split on
 *           the host in float64 into integer part (ox, oy, whole numbers stored as float)
 *           and fraction (fx, fy) in [0, 1): tap = x + (ox, oy), weights from (fx, fy)
 *   weights n_samples floats w_s; wsum (an argument) is their sum, taken on the host
 *   front, front_alpha  H*W float4 / H*W float (layer-window coordinates), read only when
 *           front_split != 0 (layer 0 must then be defocused: focus_layer != 0); alpha_plane
 *           (below) makes front_alpha from layer 0: dst[i] = src[i].w, 1-D over H*W.  It
 *           sits in this file so that the gather's one program build serves it (a program
 *           of its own cost a cold first render ~0.6 s more on PoCL 3.0).  rpb_gather_pair takes layer 1 alone
 *           (layer1) and its convolution (back) instead of the stack
 * -D switches:
 *   SAMPLES_IN_CONSTANT (default 1)  taps/weights in __constant memory (set 0 when they
 *                                    exceed the device's constant buffer size)
 *   BOUNDARY_EPC (default 0)         the render's boundary, the rays' way.  0 (boundary="zero"):
 *                                    rays leaving the layers see nothing (zero padding);
 *                                    1 (boundary="epc"): they see the nearest edge pixel (the
 *                                    scene is taken to continue past the frame; the
 *                                    convolutions divide by beta instead)
 *   MIN_RATIO_COVERAGE (default 1e-3) below this convolved front coverage front_share
 *                                    keeps the front's colour as it is
 * Launched by OpenCLBackend.rpb (defocus_cl/backends/opencl_backend.py) through
 * cl_launch.RPB_GATHER, cl_launch.RPB_GATHER_PAIR and cl_launch.RPB_GATHER_FIELD (the lens
 * field's per-pixel rays, see there; work-group: cl_launch.tile_groups), and
 * alpha_plane through cl_launch.ALPHA_PLANE with the gather's own -D switches.
 */
#ifndef SAMPLES_IN_CONSTANT
#define SAMPLES_IN_CONSTANT 1
#endif
#ifndef BOUNDARY_EPC
#define BOUNDARY_EPC 0
#endif
#if SAMPLES_IN_CONSTANT
#define SAMPLE_SPACE __constant
#else
#define SAMPLE_SPACE __global
#endif

inline float4 fetch(__global const float4 *img, const int H, const int W, const int x, const int y)
{
#if BOUNDARY_EPC
    return img[(size_t)clamp(y, 0, H - 1) * W + clamp(x, 0, W - 1)];
#else
    return (x >= 0 && x < W && y >= 0 && y < H) ? img[(size_t)y * W + x] : (float4)(0.0f);
#endif
}

/* 4 consecutive pixels (x .. x+3, y) of one layer as a float16, zero outside the frame.
 * Built from four float4 loads, not vload16: a 16-wide vector passed to or from a library
 * builtin changes the calling convention where the compiler targets a core without AVX-512
 * (PoCL 3.0 on newer AMD cores), and its upper half then comes back as garbage. */
inline float16 fetch4(__global const float4 *img, const int H, const int W, const int x, const int y)
{
    if (y >= 0 && y < H && x >= 0 && x + 3 < W) {
        __global const float4 *p = img + ((size_t)y * W + x);
        return (float16)(p[0], p[1], p[2], p[3]);
    }
    return (float16)(fetch(img, H, W, x, y), fetch(img, H, W, x + 1, y),
                     fetch(img, H, W, x + 2, y), fetch(img, H, W, x + 3, y));
}

/* one pixel of an alpha-only plane, zero outside (or its nearest edge pixel) */
inline float fetch_a(__global const float *a, const int H, const int W, const int x, const int y)
{
#if BOUNDARY_EPC
    return a[(size_t)clamp(y, 0, H - 1) * W + clamp(x, 0, W - 1)];
#else
    return (x >= 0 && x < W && y >= 0 && y < H) ? a[(size_t)y * W + x] : 0.0f;
#endif
}

/* alpha of 4 consecutive pixels (x .. x+3, y) of an alpha-only plane */
inline float4 fetch_a4(__global const float *a, const int H, const int W, const int x, const int y)
{
    if (y >= 0 && y < H && x >= 0 && x + 3 < W)
        return vload4(0, a + ((size_t)y * W + x));
    return (float4)(fetch_a(a, H, W, x, y), fetch_a(a, H, W, x + 1, y),
                    fetch_a(a, H, W, x + 2, y), fetch_a(a, H, W, x + 3, y));
}

inline void kahan16(float16 *sum, float16 *comp, const float16 v)
{
    const float16 y = v - *comp;
    const float16 t = *sum + y;
    *comp = (t - *sum) - y;
    *sum = t;
}

inline void kahan4(float4 *sum, float4 *comp, const float4 v)
{
    const float4 y = v - *comp;
    const float4 t = *sum + y;
    *comp = (t - *sum) - y;
    *sum = t;
}

inline float16 spread(const float4 v)
{
    return (float16)(v.xxxx, v.yyyy, v.zzzz, v.wwww);
}

inline float4 alphas(const float16 v)
{
    return (float4)(v.s3, v.s7, v.sb, v.sf);
}

/* the bilinear tap of layer `img` for 4 consecutive pixels at x0 + (0..3), y0 */
inline float16 tap4(__global const float4 *img, const int H, const int W, const int x0, const int y0,
                    const float fx, const float fy)
{
    float16 v = fetch4(img, H, W, x0, y0);
    if (fx != 0.0f || fy != 0.0f) {
        const float16 v10 = fetch4(img, H, W, x0 + 1, y0);
        const float16 v01 = fetch4(img, H, W, x0, y0 + 1);
        const float16 v11 = fetch4(img, H, W, x0 + 1, y0 + 1);
        v = (1.0f - fy) * ((1.0f - fx) * v + fx * v10) + fy * ((1.0f - fx) * v01 + fx * v11);
    }
    return v;
}

/* the same for an alpha-only plane */
inline float4 tap_a4(__global const float *a, const int H, const int W, const int x0, const int y0,
                     const float fx, const float fy)
{
    float4 v = fetch_a4(a, H, W, x0, y0);
    if (fx != 0.0f || fy != 0.0f) {
        const float4 v10 = fetch_a4(a, H, W, x0 + 1, y0);
        const float4 v01 = fetch_a4(a, H, W, x0, y0 + 1);
        const float4 v11 = fetch_a4(a, H, W, x0 + 1, y0 + 1);
        v = (1.0f - fy) * ((1.0f - fx) * v + fx * v10) + fy * ((1.0f - fx) * v01 + fx * v11);
    }
    return v;
}

#ifndef MIN_RATIO_COVERAGE
#define MIN_RATIO_COVERAGE 1e-3f
#endif

/* The front layer's share of 4 pixels when its convolution `f` (premultiplied RGBA) is known
 * and `cov` is its coverage as the rays saw it: colour f.rgb * cov / f.a (a ratio estimator:
 * the front's colour then errs with the same coverage error as the layers behind, with
 * opposite sign, as in the plain gather), f.rgb as it is where f.a < MIN_RATIO_COVERAGE
 * (colour under alpha 0 included); alpha cov. */
inline float16 front_share(const float16 f, const float4 cov)
{
    const float4 fa = alphas(f);
    const float4 ratio = select((float4)(1.0f), cov / fmax(fa, MIN_RATIO_COVERAGE),
                                isgreaterequal(fa, (float4)(MIN_RATIO_COVERAGE)));
    float16 v = spread(ratio) * f;
    v.s3 = cov.x; v.s7 = cov.y; v.sb = cov.z; v.sf = cov.w;
    return v;
}

/* The first output pixel (xo, yo) of this work-item: (tiles[2t] + 4i, tiles[2t+1] + j) for
 * work-item (i, j, t); 0 when it lies outside its tile, the tile list or the output. */
inline int item_pixels(__global const int *tiles, const int n_tiles, const int tile_size, const int out_w,
                       const int out_h, int *xo, int *yo)
{
    const int t = get_global_id(2);
    const int i = 4 * get_global_id(0), j = get_global_id(1);
    if (t >= n_tiles || i >= tile_size || j >= tile_size)
        return 0;
    *xo = tiles[2 * t] + i;
    *yo = tiles[2 * t + 1] + j;
    return *xo < out_w && *yo < out_h;
}

/* Which pixels of the work-item (x .. x+3 of output row yo) are wanted; returns the largest
 * mask value among them (0: none). */
inline int wanted(__global const uchar *mask, const int has_mask, const int xo, const int yo,
                  const int out_w, uchar want[4])
{
    int top = 0;
    for (int p = 0; p < 4; ++p) {
        want[p] = (xo + p < out_w) ? (has_mask ? mask[(size_t)yo * out_w + xo + p] : 1) : 0;
        top = max(top, (int)want[p]);
    }
    return top;
}

/* One output pixel, if wanted and inside the output and the layer window. */
inline void store1(__global float4 *out, float4 v, const uchar want, const int xo, const int yo,
                   const int out_w, const int x, const int y, const int H, const int W)
{
    if (want && xo < out_w && x >= 0 && x < W && y >= 0 && y < H) {
        v.w = clamp(v.w, 0.0f, 1.0f);  /* coverage of the ray bundle; rounding may pass 1 */
        out[(size_t)yo * out_w + xo] = v;
    }
}

/* The 4 pixels of a work-item, taken as swizzles.  Not through vstore16 into a private
 * array: a 16-wide vector handed to a library builtin changes the calling convention on a
 * core without AVX-512, and PoCL 3.0's LLVM 14 then aborts ("Do not know how to scalarize
 * this operator's operand") or returns garbage (see fetch4). */
inline void store4(__global float4 *out, const float16 r, const uchar want[4], const int xo, const int yo,
                   const int out_w, const int x, const int y, const int H, const int W)
{
    store1(out, r.s0123, want[0], xo, yo, out_w, x, y, H, W);
    store1(out, r.s4567, want[1], xo + 1, yo, out_w, x + 1, y, H, W);
    store1(out, r.s89ab, want[2], xo + 2, yo, out_w, x + 2, y, H, W);
    store1(out, r.scdef, want[3], xo + 3, yo, out_w, x + 3, y, H, W);
}

/* Samples are summed plainly in blocks of BLOCK and the block sums compensated (Kahan):
 * as accurate as compensating every sample, without its serial dependency chain. */
#define BLOCK 16

/* Each work-item computes 4 consecutive pixels of a row: every ray of one aperture
 * sample has the same offset for all of them, so the taps are two contiguous
 * float16 loads per row -- explicit vector code, which is what PoCL runs fast.
 * `wsum` is sum_s w_s (of the float32 weights, summed on the host in float64). */
__kernel void rpb_gather(__global float4 *out,
                         __global const int *tiles,
                         const int n_tiles,
                         const int tile_size,
                         __global const float4 *layers,
                         SAMPLE_SPACE const float4 *taps,
                         SAMPLE_SPACE const float *weights,
                         const int n_samples,
                         const float wsum,
                         const int n_layers,
                         const int H,
                         const int W,
                         const int focus_layer,
                         const int out_w,
                         const int out_h,
                         const int ox,
                         const int oy,
                         __global const uchar *mask,
                         const int has_mask,
                         __global const float4 *front,
                         __global const float *front_alpha,
                         const int front_split)
{
    int xo, yo;
    if (!item_pixels(tiles, n_tiles, tile_size, out_w, out_h, &xo, &yo))
        return;
    const int x = xo + ox, y = yo + oy;
    uchar want[4];
    if (!wanted(mask, has_mask, xo, yo, out_w, want))
        return;
    const size_t plane = (size_t)H * W;
    float16 acc = (float16)(0.0f), acc_c = (float16)(0.0f), blk = (float16)(0.0f);
    float4 tau = (float4)(0.0f), tau_c = (float4)(0.0f), blk_tau = (float4)(0.0f);
    float4 sa = (float4)(0.0f), sa_c = (float4)(0.0f), blk_sa = (float4)(0.0f);
    const float4 focus_alpha = focus_layer >= 0 ? alphas(fetch4(layers + (size_t)focus_layer * plane, H, W, x, y))
                                                : (float4)(0.0f);

    for (int s = 0; s < n_samples; ++s) {
        const float w = weights[s];
        float4 T = (float4)(1.0f);
        for (int k = 0; k < n_layers; ++k) {
            float4 a;
            const float4 tp = taps[s * n_layers + k];
            const int x0 = x + (int)tp.x, y0 = y + (int)tp.y;
            if (k == focus_layer) {
                blk_tau += w * T;
                a = focus_alpha;
            } else if (k == 0 && front_split) {
                a = tap_a4(front_alpha, H, W, x0, y0, tp.z, tp.w);
                blk_sa += w * a;
            } else {
                const float16 v = tap4(layers + (size_t)k * plane, H, W, x0, y0, tp.z, tp.w);
                blk += spread(w * T) * v;
                a = alphas(v);
            }
            T = T * (1.0f - a);
            if (all(T == (float4)(0.0f)))
                break;
        }
        if ((s + 1) % BLOCK == 0 || s + 1 == n_samples) {
            kahan16(&acc, &acc_c, blk);
            kahan4(&tau, &tau_c, blk_tau);
            kahan4(&sa, &sa_c, blk_sa);
            blk = (float16)(0.0f);
            blk_tau = blk_sa = (float4)(0.0f);
        }
    }
    float16 r = acc / wsum;
    if (focus_layer >= 0)
        r = r + spread(tau / wsum) * fetch4(layers + (size_t)focus_layer * plane, H, W, x, y);
    if (front_split)  /* the front's colour from its convolution, its coverage from these rays */
        r = r + front_share(fetch4(front, H, W, x, y), sa / wsum);
    store4(out, r, want, xo, yo, out_w, x, y, H, W);
}

/* Two defocused layers with both convolutions known (`front`, `back`: each layer convolved
 * with the kernel the ray taps converge to).  Per pixel
 *     I = F + E[(1 - A_0) P_1]                        (mask value 1), or
 *     I = F + back - E[A_0 P_1]                       (mask value 2),
 * F = front_share(front, E[A_0]), expectations over the aperture samples.  Both have the
 * same limit; a sample whose front taps are all opaque (value 1) or all transparent (value
 * 2) needs no back tap, so the host picks 2 where the front is mostly transparent.  All
 * wanted pixels of a work-item carry the same value. */
__kernel void rpb_gather_pair(__global float4 *out,
                              __global const int *tiles,
                              const int n_tiles,
                              const int tile_size,
                              __global const float4 *layer1,
                              SAMPLE_SPACE const float4 *taps,
                              SAMPLE_SPACE const float *weights,
                              const int n_samples,
                              const float wsum,
                              const int H,
                              const int W,
                              const int out_w,
                              const int out_h,
                              const int ox,
                              const int oy,
                              __global const uchar *mask,
                              __global const float4 *front,
                              __global const float *front_alpha,
                              __global const float4 *back)
{
    int xo, yo;
    if (!item_pixels(tiles, n_tiles, tile_size, out_w, out_h, &xo, &yo))
        return;
    const int x = xo + ox, y = yo + oy;
    uchar want[4];
    const int mode = wanted(mask, 1, xo, yo, out_w, want);
    if (!mode)
        return;
    const int comp = mode == 2;
    __global const float4 *img = layer1;
    float16 acc = (float16)(0.0f), acc_c = (float16)(0.0f), blk = (float16)(0.0f);
    float4 sa = (float4)(0.0f), sa_c = (float4)(0.0f), blk_sa = (float4)(0.0f);
    for (int s = 0; s < n_samples; ++s) {
        const float w = weights[s];
        const float4 t0 = taps[2 * s];
        const float4 a = tap_a4(front_alpha, H, W, x + (int)t0.x, y + (int)t0.y, t0.z, t0.w);
        blk_sa += w * a;
        const float4 g = comp ? a : 1.0f - a;
        if (any(g != (float4)(0.0f))) {
            const float4 t1 = taps[2 * s + 1];
            blk += spread(w * g) * tap4(img, H, W, x + (int)t1.x, y + (int)t1.y, t1.z, t1.w);
        }
        if ((s + 1) % BLOCK == 0 || s + 1 == n_samples) {
            kahan16(&acc, &acc_c, blk);
            kahan4(&sa, &sa_c, blk_sa);
            blk = (float16)(0.0f);
            blk_sa = (float4)(0.0f);
        }
    }
    float16 r = acc / wsum;
    if (comp)
        r = fetch4(back, H, W, x, y) - r;
    r = r + front_share(fetch4(front, H, W, x, y), sa / wsum);
    store4(out, r, want, xo, yo, out_w, x, y, H, W);
}


/* rpb_gather for a colour aperture (docs/design.md §7): the same rays and one transmittance
 * T per ray, but each sample s has a weight per colour channel, weights[s] = (w_r, w_g, w_b,
 * w_g) (the alpha takes the green's: the output alpha is the green channel's), and each
 * channel is normalised by its own sum (wsum_r, wsum_g, wsum_b, summed on the host in float64
 * from the float32 weights):
 *     I_ch(x) = sum_s w_s,ch sum_k T_k(x, s) P_k,ch(x + c_k s)  /  sum_s w_s,ch
 * The in-focus layer is factored out per channel as in rpb_gather; no front_split (the
 * front's convolution would be three kernels').  Same tiles, mask and launch as rpb_gather. */
__kernel void rpb_gather_colour(__global float4 *out,
                                __global const int *tiles,
                                const int n_tiles,
                                const int tile_size,
                                __global const float4 *layers,
                                SAMPLE_SPACE const float4 *taps,
                                SAMPLE_SPACE const float4 *weights,
                                const int n_samples,
                                const float wsum_r,
                                const float wsum_g,
                                const float wsum_b,
                                const int n_layers,
                                const int H,
                                const int W,
                                const int focus_layer,
                                const int out_w,
                                const int out_h,
                                const int ox,
                                const int oy,
                                __global const uchar *mask,
                                const int has_mask)
{
    int xo, yo;
    if (!item_pixels(tiles, n_tiles, tile_size, out_w, out_h, &xo, &yo))
        return;
    const int x = xo + ox, y = yo + oy;
    uchar want[4];
    if (!wanted(mask, has_mask, xo, yo, out_w, want))
        return;
    const size_t plane = (size_t)H * W;
    float16 acc = (float16)(0.0f), acc_c = (float16)(0.0f), blk = (float16)(0.0f);
    float16 tau = (float16)(0.0f), tau_c = (float16)(0.0f), blk_tau = (float16)(0.0f);
    const float4 focus_alpha = focus_layer >= 0 ? alphas(fetch4(layers + (size_t)focus_layer * plane, H, W, x, y))
                                                : (float4)(0.0f);

    for (int s = 0; s < n_samples; ++s) {
        const float4 w4 = weights[s];
        const float16 w = (float16)(w4, w4, w4, w4);
        float4 T = (float4)(1.0f);
        for (int k = 0; k < n_layers; ++k) {
            float4 a;
            const float4 tp = taps[s * n_layers + k];
            if (k == focus_layer) {
                blk_tau += spread(T) * w;
                a = focus_alpha;
            } else {
                const float16 v = tap4(layers + (size_t)k * plane, H, W, x + (int)tp.x, y + (int)tp.y, tp.z, tp.w);
                blk += (spread(T) * w) * v;
                a = alphas(v);
            }
            T = T * (1.0f - a);
            if (all(T == (float4)(0.0f)))
                break;
        }
        if ((s + 1) % BLOCK == 0 || s + 1 == n_samples) {
            kahan16(&acc, &acc_c, blk);
            kahan16(&tau, &tau_c, blk_tau);
            blk = blk_tau = (float16)(0.0f);
        }
    }
    const float4 ws4 = (float4)(wsum_r, wsum_g, wsum_b, wsum_g);
    const float16 ws = (float16)(ws4, ws4, ws4, ws4);
    float16 r = acc / ws;
    if (focus_layer >= 0)
        r = r + (tau / ws) * fetch4(layers + (size_t)focus_layer * plane, H, W, x, y);
    store4(out, r, want, xo, yo, out_w, x, y, H, W);
}

/* The bilinear tap of one pixel at (x0 + fx, y0 + fy), fx, fy in [0, 1). */
inline float4 tap1(__global const float4 *img, const int H, const int W, const int x0, const int y0,
                   const float fx, const float fy)
{
    const float4 a = fetch(img, H, W, x0, y0), b = fetch(img, H, W, x0 + 1, y0);
    const float4 c = fetch(img, H, W, x0, y0 + 1), d = fetch(img, H, W, x0 + 1, y0 + 1);
    return (1.0f - fy) * ((1.0f - fx) * a + fx * b) + fy * ((1.0f - fx) * c + fx * d);
}

/* Where the ray through aperture point sp crosses layer k under a lens field: its radius there
 * is cocs[k] + cocs[n_layers + k] * ramp (the ramp at the pixel), and the crossing lies at the
 * returned whole-pixel offset plus *frac (in [0, 1) per axis) from the pixel. */
inline int2 field_crossing(SAMPLE_SPACE const float *cocs, const int n_layers, const int k, const float ramp,
                           const float2 sp, float2 *frac)
{
    const float c = cocs[k] + cocs[n_layers + k] * ramp;
    const float offx = c * sp.x, offy = c * sp.y;
    const float fx = floor(offx), fy = floor(offy);
    *frac = (float2)(offx - fx, offy - fy);
    return (int2)((int)fx, (int)fy);
}

/* field_crossing for 4 pixels of a row, each at its own ramp: the whole-pixel offsets along x
 * (returned) and y (*iy), and the fractions *fx, *fy, lane by lane the scalar one's arithmetic */
inline int4 field_crossing4(SAMPLE_SPACE const float *cocs, const int n_layers, const int k, const float4 ramp,
                            const float2 sp, float4 *fx, float4 *fy, int4 *iy)
{
    const float4 c = cocs[k] + cocs[n_layers + k] * ramp;
    const float4 offx = c * sp.x, offy = c * sp.y;
    const float4 flx = floor(offx), fly = floor(offy);
    *fx = offx - flx;
    *fy = offy - fly;
    *iy = convert_int4(fly);
    return convert_int4(flx);
}

/* tap4 with a fraction per pixel (fx, fy: lane p is pixel x0 + p's): the same 4 float16 loads,
 * each pixel blending them as tap1 does */
inline float16 tap4_each(__global const float4 *img, const int H, const int W, const int x0, const int y0,
                         const float4 fx, const float4 fy)
{
    float16 v = fetch4(img, H, W, x0, y0);
    if (any(fx != (float4)(0.0f)) || any(fy != (float4)(0.0f))) {
        const float16 v10 = fetch4(img, H, W, x0 + 1, y0);
        const float16 v01 = fetch4(img, H, W, x0, y0 + 1);
        const float16 v11 = fetch4(img, H, W, x0 + 1, y0 + 1);
        const float16 gx = spread(fx), gy = spread(fy);
        v = (1.0f - gy) * ((1.0f - gx) * v + gx * v10) + gy * ((1.0f - gx) * v01 + gx * v11);
    }
    return v;
}

/* The ray gather under a lens field (docs/design.md §8): a tilted plane of focus gives every
 * layer the same ramp, c_k(x) = cocs[k] + ramp0 + gx x + gy y (layer-window coordinates), and
 * vignetting lets only the samples s with |s - R (o0x + kv x, o0y + kv y)| <= R through,
 * renormalised per pixel by the weights that pass.  Each of a work-item's 4 pixels runs its own
 * loop; with -DFIELD_VECTOR=1 (a CPU's build) or FIELD_FLAT they run in vector lanes instead,
 * each with its own c and passing set: a sample's 4 crossings that fall in the same whole-pixel
 * offset share its loads (the ramp moves them by gx a pixel, so most do), each pixel blending
 * them by its own fractions, and the others tap pixel by pixel.  (A GPU keeps the pixel loop:
 * the lanes' float16 state took its registers from about 60 to 190, gpu_compile.md.)  A colour
 * aperture's gather is pixel by pixel throughout.  Same tiles, mask and launch shape as
 * rpb_gather.  points: n_samples (x, y) aperture points; cocs: n_layers base radii, then
 * n_layers factors on the ramp (1, or 0 for a layer whose radius holds the tilt already).
 * -DCOLOUR_WEIGHTS=1 (default 0): a colour aperture's weights, 4 floats per sample (w_r, w_g,
 * w_b, w_g), each channel weighted and renormalised by its own (rpb_gather_colour's rule).
 * -DFIELD_FLAT=1 (default 0; not with COLOUR_WEIGHTS): the ramp constant along rows (gx = 0, or
 * every factor 0: no tilt, or a tilt about the horizontal axis alone), so c_k = cocs[k] +
 * cocs[n_layers + k] (ramp0 + gy y) is the same for a work-item's 4 pixels (one row): they share
 * each sample's taps, two contiguous float16 loads per row as in rpb_gather, with a passing
 * weight per pixel. */
#ifndef FIELD_FLAT
#define FIELD_FLAT 0
#endif
#ifndef COLOUR_WEIGHTS
#define COLOUR_WEIGHTS 0
#endif
#ifndef FIELD_VECTOR
#define FIELD_VECTOR 0
#endif
#if COLOUR_WEIGHTS
typedef float4 weight_t;
#define WEIGHT_AT(w, s) vload4((s), (w))
#define WEIGHTED(v, ws) select((float4)(0.0f), (v) / (ws), isgreater((ws), (float4)(0.0f)))
#else
typedef float weight_t;
#define WEIGHT_AT(w, s) ((w)[(s)])
#define WEIGHTED(v, ws) ((ws) > 0.0f ? (v) / (ws) : (float4)(0.0f))
#endif
__kernel void rpb_gather_field(__global float4 *out,
                               __global const int *tiles,
                               const int n_tiles,
                               const int tile_size,
                               __global const float4 *layers,
                               SAMPLE_SPACE const float2 *points,
                               SAMPLE_SPACE const float *weights,
                               const int n_samples,
                               SAMPLE_SPACE const float *cocs,
                               const int n_layers,
                               const int H,
                               const int W,
                               const int out_w,
                               const int out_h,
                               const int ox,
                               const int oy,
                               __global const uchar *mask,
                               const int has_mask,
                               const float ramp0,
                               const float gx,
                               const float gy,
                               const float o0x,
                               const float o0y,
                               const float kv,
                               const float R)
{
    int xo, yo;
    if (!item_pixels(tiles, n_tiles, tile_size, out_w, out_h, &xo, &yo))
        return;
    uchar want[4];
    if (!wanted(mask, has_mask, xo, yo, out_w, want))
        return;
    const size_t plane = (size_t)H * W;
#if (FIELD_FLAT || FIELD_VECTOR) && !COLOUR_WEIGHTS
    {   /* the 4 pixels (one row) in vector lanes, each with its own passing set.  FIELD_FLAT: the
         * ramp constant along the row, so every layer's c is the same at the 4 pixels, which share
         * each sample's taps (two contiguous float16 loads per row, as rpb_gather).  Else each
         * pixel has its own c: where the 4 crossings fall in the same whole-pixel offset (the
         * ramp moves them by gx a pixel) they still share the loads, each blending them by its
         * own fractions; where not, each pixel taps on its own. */
        const int x = xo + ox, y = yo + oy;
        const float4 xs = (float)x + (float4)(0.0f, 1.0f, 2.0f, 3.0f);
#if FIELD_FLAT
        const float ramp = ramp0 + gy * (float)y;
#else
        const float4 ramp4 = ramp0 + gx * xs + gy * (float)y;
#endif
        const float4 vx = R * (o0x + kv * xs);
        const float vy = R * (o0y + kv * (float)y);
        float16 acc = (float16)(0.0f), acc_c = (float16)(0.0f), blk = (float16)(0.0f);
        float4 ws = (float4)(0.0f), ws_c = (float4)(0.0f), blk_w = (float4)(0.0f);
        for (int s = 0; s < n_samples; ++s) {
            const float2 sp = points[s];
            const float4 dx = sp.x - vx;
            const float dy = sp.y - vy;
            const float4 w4 = (kv == 0.0f) ? (float4)(weights[s])
                : select((float4)(0.0f), (float4)(weights[s]), islessequal(dx * dx + dy * dy, (float4)(R * R)));
            blk_w += w4;
            if (any(w4 != (float4)(0.0f))) {
                float4 T = w4;  /* the weight times the transmittance, per pixel */
                for (int k = 0; k < n_layers; ++k) {
                    __global const float4 *img = layers + (size_t)k * plane;
#if FIELD_FLAT
                    float2 f;
                    const int2 d = field_crossing(cocs, n_layers, k, ramp, sp, &f);
                    const float16 v = tap4(img, H, W, x + d.x, y + d.y, f.x, f.y);
#else
                    float4 fx, fy;
                    int4 iy;
                    const int4 ix = field_crossing4(cocs, n_layers, k, ramp4, sp, &fx, &fy, &iy);
                    float16 v;
                    if (all(ix == ix.x) && all(iy == iy.x))
                        v = tap4_each(img, H, W, x + ix.x, y + iy.x, fx, fy);
                    else
                        v = (float16)(tap1(img, H, W, x + ix.x, y + iy.x, fx.x, fy.x),
                                      tap1(img, H, W, x + 1 + ix.y, y + iy.y, fx.y, fy.y),
                                      tap1(img, H, W, x + 2 + ix.z, y + iy.z, fx.z, fy.z),
                                      tap1(img, H, W, x + 3 + ix.w, y + iy.w, fx.w, fy.w));
#endif
                    blk += spread(T) * v;
                    T = T * (1.0f - alphas(v));
                    if (all(T == (float4)(0.0f)))
                        break;
                }
            }
            if ((s + 1) % BLOCK == 0 || s + 1 == n_samples) {
                kahan16(&acc, &acc_c, blk);
                kahan4(&ws, &ws_c, blk_w);
                blk = (float16)(0.0f);
                blk_w = (float4)(0.0f);
            }
        }
        const float4 inv = select((float4)(0.0f), 1.0f / ws, isgreater(ws, (float4)(0.0f)));
        store4(out, acc * spread(inv), want, xo, yo, out_w, x, y, H, W);
        return;
    }
#endif
    /* pixel by pixel (a colour aperture's weights; a GPU's build without FIELD_VECTOR) */
    for (int p = 0; p < 4; ++p) {
        const int x = xo + p + ox, y = yo + oy;
        if (!want[p] || x < 0 || x >= W || y < 0 || y >= H)
            continue;
        const float ramp = ramp0 + gx * (float)x + gy * (float)y;
        const float vx = R * (o0x + kv * (float)x), vy = R * (o0y + kv * (float)y);
        float4 acc = (float4)(0.0f), acc_c = (float4)(0.0f), blk = (float4)(0.0f);
        weight_t ws = 0.0f, ws_c = 0.0f, blk_w = 0.0f;
        for (int s = 0; s < n_samples; ++s) {
            const float2 sp = points[s];
            const float dx = sp.x - vx, dy = sp.y - vy;
            if (kv == 0.0f || dx * dx + dy * dy <= R * R) {
                const weight_t w = WEIGHT_AT(weights, s);
                blk_w += w;
#if COLOUR_WEIGHTS
                float T = 1.0f;   /* the transmittance; the weights per channel */
#else
                float T = w;      /* the weight times the transmittance */
#endif
                for (int k = 0; k < n_layers; ++k) {
                    float2 f;
                    const int2 d = field_crossing(cocs, n_layers, k, ramp, sp, &f);
                    const float4 v = tap1(layers + (size_t)k * plane, H, W, x + d.x, y + d.y, f.x, f.y);
#if COLOUR_WEIGHTS
                    blk += (T * w) * v;
#else
                    blk += T * v;
#endif
                    T = T * (1.0f - v.w);
                    if (T == 0.0f)
                        break;
                }
            }
            if ((s + 1) % BLOCK == 0 || s + 1 == n_samples) {
                kahan4(&acc, &acc_c, blk);
                const weight_t yw = blk_w - ws_c, tw = ws + yw;
                ws_c = (tw - ws) - yw;
                ws = tw;
                blk = (float4)(0.0f);
                blk_w = 0.0f;
            }
        }
        store1(out, WEIGHTED(acc, ws), 1, xo + p, yo, out_w, x, y, H, W);
    }
}


/* The alpha channel of a float4 plane as a float plane (rpb_gather's front_alpha). */
__kernel void alpha_plane(__global float *dst, __global const float4 *src, const int n)
{
    const size_t i = get_global_id(0);
    if (i < (size_t)n)
        dst[i] = src[i].w;
}
