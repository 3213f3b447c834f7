/* count_nonfinite.cl -- how many pixels of a device image hold NaN or Inf.
 *
 * Math: count = #{ i : any channel of img[i] is not finite }  (the NaN/Inf input policy
 *       checked on the device, for images handed over as pyopencl arrays)
 * Buffers: img n = H*W float4 (row-major RGBA); count one int, zeroed by the host.
 * Work: 1-D range over n, rounded up; out-of-range work-items return.
 * No -D switches.  Launched by OpenCLBackend.count_nonfinite (defocus_cl/backends/opencl_backend.py)
 * through cl_launch.COUNT_NONFINITE.
 */
__kernel void count_nonfinite(__global const float4 *img, const int n, volatile __global int *count)
{
    const size_t i = get_global_id(0);
    if (i >= (size_t)n)
        return;
    const float4 v = img[i];
    if (!(isfinite(v.x) && isfinite(v.y) && isfinite(v.z) && isfinite(v.w)))
        atomic_inc(count);
}
