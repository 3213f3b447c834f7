/* under.cl -- the in-focus transmittance step of the multicomponent blur model (MCB).
 *
 * MCB blurs T_k P_k with T_k = prod_{j<k} (1 - A_j).  Running front to back with
 * the in-focus accumulation acc (acc.w = 1 - T_k), per pixel i:
 *     q      = (1 - acc[i].w) * layer[i]      (written over layer[i])
 *     acc[i] = acc[i] + q
 *
 * Buffers: acc, layer: row-major float4 RGBA, n = H*W pixels.
 * Work: 1-D range over n, rounded up; out-of-range work-items return.  No -D switches.
 * Launched by OpenCLBackend.under (defocus_cl/backends/opencl_backend.py) through
 * cl_launch.UNDER.
 */
__kernel void under(__global float4 *acc, __global float4 *layer, const int n)
{
    const size_t i = get_global_id(0);
    if (i >= (size_t)n)
        return;
    const float4 a = acc[i];
    const float4 q = (1.0f - a.w) * layer[i];
    layer[i] = q;
    acc[i] = a + q;
}
