/* epc_divide.cl -- energy-preserving convolution normalisation (thesis Appendix A).
 *
 * Math, per pixel i:   out[i] = beta[i] > 0 ? hp[i] / beta[i] : 0   (exactly 0, never NaN)
 *                      out[i].w is clamped to [0, 1] (an alpha map).
 *
 * Buffers: hp, out: row-major float4 RGBA, n = H*W pixels (out may alias hp);
 *          beta: n floats, the convolution of the all-ones image with the same kernel.
 * Work: 1-D range over n, rounded up; out-of-range work-items return.
 * No -D switches.  Launched by OpenCLBackend.epc_divide (defocus_cl/backends/opencl_backend.py)
 * through cl_launch.EPC_DIVIDE.
 */
__kernel void epc_divide(__global float4 *out,
                         __global const float4 *hp,
                         __global const float *beta,
                         const int n)
{
    const size_t i = get_global_id(0);
    if (i >= (size_t)n)
        return;
    const float b = beta[i];
    float4 h = (b > 0.0f) ? hp[i] / b : (float4)(0.0f);
    h.w = clamp(h.w, 0.0f, 1.0f);
    out[i] = h;
}
