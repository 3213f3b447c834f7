/* composite.cl -- one back-to-front step of the coombs model (thesis eq. 3.5,
 * generalised in §3.2.2), fused with the optional EPC division (eqs. 3.7-3.8).
 *
 * Math, per pixel i:
 *     hp'   = HAS_BETA ? (beta[i] > 0 ? hp[i] / beta[i] : 0) : hp[i]
 *     a     = clamp(hp'.w, 0, 1)                       (the alpha map h*A)
 *     acc[i] = HAS_ACC ? hp' + (1 - a) * acc[i] : (float4)(hp'.xyz, a)
 *
 * Buffers: acc, hp: row-major float4 RGBA (premultiplied), n = H*W pixels;
 *          beta: n floats (EPC normaliser h * 1_image), ignored unless has_beta.
 * acc may alias hp only when has_acc == 0.
 * No -D switches.  Launched by OpenCLBackend.composite (defocus_cl/backends/opencl_backend.py).
 */
__kernel void composite(__global float4 *acc,
                        __global const float4 *hp,
                        __global const float *beta,
                        const int n,
                        const int has_acc,
                        const int has_beta)
{
    const int i = get_global_id(0);
    if (i >= n)
        return;
    float4 h = hp[i];
    if (has_beta) {
        const float b = beta[i];
        h = (b > 0.0f) ? h / b : (float4)(0.0f);
    }
    const float a = clamp(h.w, 0.0f, 1.0f);
    if (has_acc) {
        const float4 c = acc[i];
        acc[i] = (float4)(h.xyz, a) + (1.0f - a) * c;
    } else {
        acc[i] = (float4)(h.xyz, a);
    }
}
