/* accumulate.cl -- sum of two images (MCB adds the blurred components).
 *
 * Math, per pixel i:   a[i] = a[i] + b[i]
 * Buffers: a, b: row-major float4 RGBA, n = H*W pixels.
 * No -D switches.  Launched by OpenCLBackend.add (defocus_cl/backends/opencl_backend.py).
 */
__kernel void accumulate(__global float4 *a, __global const float4 *b, const int n)
{
    const int i = get_global_id(0);
    if (i >= n)
        return;
    a[i] = a[i] + b[i];
}
