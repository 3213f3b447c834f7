/* zero_fill.cl -- an image of zeros (the coombs accumulator's start).
 *
 * Math, per pixel i:   dst[i] = 0
 *
 * Buffers: dst: n float4 pixels.
 * Work: 1-D range over n, rounded up; out-of-range work-items return.  A store per
 * work-item, on every core of a CPU device, where CPU runtimes' clEnqueueFillBuffer is
 * slower (64 MiB on the 2-core EPYC, medians of 15 paired: Intel CPU OpenCL 66.5 ms against
 * 5.2 ms, PoCL 3.1 16.5 against 7.7 ms, PoCL 3.0 3.8 against 4.2 ms).
 * No -D switches.  Launched by DeviceMemory.zeros (defocus_cl/backends/cl_memory.py) through
 * cl_launch.ZERO_FILL.
 */
__kernel void zero_fill(__global float4 *dst, const int n)
{
    const size_t i = get_global_id(0);
    if (i < (size_t)n)
        dst[i] = (float4)(0.0f);
}
