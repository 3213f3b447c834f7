/* composite.cl -- one back-to-front step of the coombs model (thesis eq. 3.5,
 * generalised in §3.2.2), fused with the optional EPC division (eqs. 3.7-3.8).
 *
 * Math, per pixel (i, j) of a w x h region:
 *     hp'  = has_beta ? (beta > 0 ? hp / beta : 0) : hp      (exactly 0, never NaN)
 *     a    = clamp(hp'.w, 0, 1)                                (the alpha map h*A)
 *     acc  = (hp'.xyz, a) + (1 - a) * acc
 *
 * Buffers (row-major float4 RGBA, premultiplied):
 *   acc   pitch acc_pitch pixels; the region starts at (acc_x0, acc_y0)
 *   hp    the blurred layer, pitch src_pitch; the region starts at (src_x0, src_y0)
 *   beta  floats with hp's layout: the EPC normaliser h * 1_image (read only if has_beta)
 * Work: 2-D range covering (w, h); out-of-range work-items return.
 * No -D switches.  Launched by OpenCLBackend.composite (defocus_cl/backends/opencl_backend.py)
 * through cl_launch.COMPOSITE.
 */
__kernel void composite(__global float4 *acc, const int acc_pitch, const int acc_x0, const int acc_y0,
                        __global const float4 *hp, __global const float *beta,
                        const int src_pitch, const int src_x0, const int src_y0,
                        const int w, const int h, const int has_beta)
{
    const int i = get_global_id(0), j = get_global_id(1);
    if (i >= w || j >= h)
        return;
    const size_t s = (size_t)(src_y0 + j) * src_pitch + src_x0 + i;
    const size_t d = (size_t)(acc_y0 + j) * acc_pitch + acc_x0 + i;
    float4 v = hp[s];
    if (has_beta) {
        const float b = beta[s];
        v = (b > 0.0f) ? v / b : (float4)(0.0f);
    }
    const float a = clamp(v.w, 0.0f, 1.0f);
    acc[d] = (float4)(v.xyz, a) + (1.0f - a) * acc[d];
}

/* composite_channel -- one colour channel of the coombs step (or of MCB's sum), for a colour
 * aperture whose red, green and blue each have their own kernel (docs/design.md §7).
 *
 * Math, per pixel (i, j) of a w x h region, c = channel (0, 1, 2), (v, va) the convolved
 * layer's channel c and alpha there (by the channel's kernel):
 *     (v, va) = has_beta ? (b > 0 ? (v, va) / b : 0) : (v, va)      b = beta
 *     a       = clamp(va, 0, 1)
 *     add == 0:  acc.c = v + (1 - a) acc.c,  and if with_alpha: acc.w = a + (1 - a) acc.w
 *     add != 0:  acc.c = acc.c + v,          and if with_alpha: acc.w = clamp(acc.w + va, 0, 1)
 * The other channels of acc are left as they are.
 *
 * Buffers (row-major float4, premultiplied):
 *   acc   pitch acc_pitch pixels; the region starts at (acc_x0, acc_y0)
 *   hp    the convolved layer, pitch src_pitch.  fold_at == 0: an RGBA image whose region
 *         starts at (src_x0, src_y0); (v, va) = (hp.c, hp.w).  fold_at > 0: a folded image
 *         (channels.cl, fold_channel: two half-frames side by side), (src_x0, src_y0) in the
 *         unfolded frame: column X < fold_at is (hp[X].x, hp[X].y), X >= fold_at is
 *         (hp[X - fold_shift].z, hp[X - fold_shift].w)
 *   beta  floats, pitch beta_pitch, the region at (beta_x0, beta_y0) (read only if has_beta)
 * Work: 2-D range covering (w, h); out-of-range work-items return.
 * No -D switches.  Launched by OpenCLBackend.composite_channel and .convolve_composite_channel
 * (defocus_cl/backends/opencl_backend.py) through cl_launch.COMPOSITE_CHANNEL.
 */
__kernel void composite_channel(__global float4 *acc, const int acc_pitch, const int acc_x0, const int acc_y0,
                                __global const float4 *hp, const int src_pitch, const int src_x0, const int src_y0,
                                __global const float *beta, const int beta_pitch, const int beta_x0,
                                const int beta_y0, const int w, const int h, const int has_beta,
                                const int channel, const int with_alpha, const int add,
                                const int fold_at, const int fold_shift)
{
    const int i = get_global_id(0), j = get_global_id(1);
    if (i >= w || j >= h)
        return;
    const int X = src_x0 + i, Y = src_y0 + j;
    float v, va;
    if (fold_at > 0) {
        if (X < fold_at) {
            const float4 q = hp[(size_t)Y * src_pitch + X];
            v = q.x;
            va = q.y;
        } else {
            const float4 q = hp[(size_t)Y * src_pitch + (X - fold_shift)];
            v = q.z;
            va = q.w;
        }
    } else {
        const float4 q = hp[(size_t)Y * src_pitch + X];
        v = channel == 0 ? q.x : (channel == 1 ? q.y : q.z);
        va = q.w;
    }
    if (has_beta) {
        const float b = beta[(size_t)(beta_y0 + j) * beta_pitch + beta_x0 + i];
        v = (b > 0.0f) ? v / b : 0.0f;
        va = (b > 0.0f) ? va / b : 0.0f;
    }
    const size_t d = (size_t)(acc_y0 + j) * acc_pitch + acc_x0 + i;
    float4 o = acc[d];
    float t = channel == 0 ? o.x : (channel == 1 ? o.y : o.z);
    if (add) {
        t = t + v;
        if (with_alpha)
            o.w = clamp(o.w + va, 0.0f, 1.0f);
    } else {
        const float a = clamp(va, 0.0f, 1.0f);
        t = v + (1.0f - a) * t;
        if (with_alpha)
            o.w = a + (1.0f - a) * o.w;
    }
    if (channel == 0)
        o.x = t;
    else if (channel == 1)
        o.y = t;
    else
        o.z = t;
    acc[d] = o;
}
