/* rpb_gather.cl -- reversed projection blur by ray gather (DESIGN §3, "rpb").
 *
 * Math, per output pixel x (front layer k = 0 first):
 *     I(x) = sum_s w_s sum_k T_k(x, s) P_k(x + c_k s)  /  sum_s w_s
 *     T_k  = prod_{j<k} (1 - A_j(x + c_j s))
 * Layers are sampled bilinearly, zero outside the frame.  A ray stops as soon as
 * it is opaque (T == 0).  The layer `focus_layer` (coc exactly 0, at most one after
 * merging; -1 if none) is factored out: its term is P_f(x) * sum_s w_s T_f / sum_s w_s,
 * so an opaque in-focus front layer comes out exactly.  Sums are compensated
 * (Kahan) so thousands of float32 samples stay within 1e-6 of float64.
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
 *           written (a work-item whose 4 pixels are all unmasked returns at once)
 *   layers  n_layers * H*W float4, layer k at offset k*H*W, front to back (H x W window)
 *   taps    n_samples * n_layers float4 (ox, oy, fx, fy): the ray offset c_k s split on
 *           the host in float64 into integer part (ox, oy, whole numbers stored as float)
 *           and fraction (fx, fy) in [0, 1): tap = x + (ox, oy), weights from (fx, fy)
 *   weights n_samples floats w_s
 * -D switches:
 *   SAMPLES_IN_CONSTANT (default 1)  taps/weights in __constant memory (set 0 when they
 *                                    exceed the device's constant buffer size)
 *   CLAMP_EDGES (default 0)          0: rays leaving the layers see nothing (zero padding);
 *                                    1: they see the nearest edge pixel (boundary="epc": the
 *                                    scene is taken to continue past the frame)
 * Launched by OpenCLBackend.rpb (defocus_cl/backends/opencl_backend.py).
 */
#ifndef SAMPLES_IN_CONSTANT
#define SAMPLES_IN_CONSTANT 1
#endif
#ifndef CLAMP_EDGES
#define CLAMP_EDGES 0
#endif
#if SAMPLES_IN_CONSTANT
#define SAMPLE_SPACE __constant
#else
#define SAMPLE_SPACE __global
#endif

inline float4 fetch(__global const float4 *img, const int H, const int W, const int x, const int y)
{
#if CLAMP_EDGES
    return img[clamp(y, 0, H - 1) * W + clamp(x, 0, W - 1)];
#else
    return (x >= 0 && x < W && y >= 0 && y < H) ? img[y * W + x] : (float4)(0.0f);
#endif
}

inline void kahan1(float *sum, float *comp, const float v)
{
    const float y = v - *comp;
    const float t = *sum + y;
    *comp = (t - *sum) - y;
    *sum = t;
}

/* 4 consecutive pixels (x .. x+3, y) of one layer as a float16, zero outside the frame */
inline float16 fetch4(__global const float4 *img, const int H, const int W, const int x, const int y)
{
    if (y >= 0 && y < H && x >= 0 && x + 3 < W)
        return vload16(0, (__global const float *)(img + y * W + x));
    return (float16)(fetch(img, H, W, x, y), fetch(img, H, W, x + 1, y),
                     fetch(img, H, W, x + 2, y), fetch(img, H, W, x + 3, y));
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

/* Each work-item computes 4 consecutive pixels of a row: every ray of one aperture
 * sample has the same offset for all of them, so the taps are two contiguous
 * float16 loads per row -- explicit vector code, which is what PoCL runs fast. */
__kernel void rpb_gather(__global float4 *out,
                         __global const int *tiles,
                         const int n_tiles,
                         const int tile_size,
                         __global const float4 *layers,
                         SAMPLE_SPACE const float4 *taps,
                         SAMPLE_SPACE const float *weights,
                         const int n_samples,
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
    const int t = get_global_id(2);
    const int i = 4 * get_global_id(0), j = get_global_id(1);
    if (t >= n_tiles || i >= tile_size || j >= tile_size)
        return;
    const int xo = tiles[2 * t] + i;
    const int yo = tiles[2 * t + 1] + j;
    if (xo >= out_w || yo >= out_h)
        return;
    const int x = xo + ox, y = yo + oy;
    uchar want[4] = {1, 1, 1, 1};
    if (has_mask) {
        int any = 0;
        for (int p = 0; p < 4; ++p) {
            want[p] = (xo + p < out_w) ? mask[yo * out_w + xo + p] : 0;
            any |= want[p];
        }
        if (!any)
            return;
    }
    const int plane = H * W;
    float16 acc = (float16)(0.0f), acc_c = (float16)(0.0f);
    float4 tau = (float4)(0.0f), tau_c = (float4)(0.0f);
    float wsum = 0.0f, wsum_c = 0.0f;
    const float4 focus_alpha = focus_layer >= 0 ? alphas(fetch4(layers + focus_layer * plane, H, W, x, y))
                                                : (float4)(0.0f);

    for (int s = 0; s < n_samples; ++s) {
        const float w = weights[s];
        kahan1(&wsum, &wsum_c, w);
        float4 T = (float4)(1.0f);
        for (int k = 0; k < n_layers; ++k) {
            float4 a;
            if (k == focus_layer) {
                kahan4(&tau, &tau_c, w * T);
                a = focus_alpha;
            } else {
                const float4 tp = taps[s * n_layers + k];
                const int x0 = x + (int)tp.x;
                const int y0 = y + (int)tp.y;
                const float fx = tp.z, fy = tp.w;
                __global const float4 *img = layers + k * plane;
                float16 v = fetch4(img, H, W, x0, y0);
                if (fx != 0.0f || fy != 0.0f) {
                    const float16 v10 = fetch4(img, H, W, x0 + 1, y0);
                    const float16 v01 = fetch4(img, H, W, x0, y0 + 1);
                    const float16 v11 = fetch4(img, H, W, x0 + 1, y0 + 1);
                    v = (1.0f - fy) * ((1.0f - fx) * v + fx * v10) + fy * ((1.0f - fx) * v01 + fx * v11);
                }
                kahan16(&acc, &acc_c, spread(w * T) * v);
                a = alphas(v);
            }
            T = T * (1.0f - a);
            if (all(T == (float4)(0.0f)))
                break;
        }
    }
    float16 r = acc / wsum;
    if (focus_layer >= 0)
        r = r + spread(tau / wsum) * fetch4(layers + focus_layer * plane, H, W, x, y);
    float rr[16];
    vstore16(r, 0, rr);
    for (int p = 0; p < 4; ++p) {
        if (want[p] && xo + p < out_w && x + p >= 0 && x + p < W && y >= 0 && y < H) {
            float4 v = (float4)(rr[4 * p], rr[4 * p + 1], rr[4 * p + 2], rr[4 * p + 3]);
            v.w = clamp(v.w, 0.0f, 1.0f);  /* coverage of the ray bundle; rounding may pass 1 */
            out[yo * out_w + xo + p] = v;
        }
    }
}
