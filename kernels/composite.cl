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
