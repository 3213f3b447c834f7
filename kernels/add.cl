/* add.cl -- add one image region into another (MCB sums its blurred components).
 *
 * Math, per pixel (i, j) of a w x h region:   a[dst] = a[dst] + b[src], then a.w clamped
 * to [0, 1]: the summed alpha of MCB's overlapping components passes 1 next to an edge, and
 * since every component's alpha is >= 0, clamping each partial sum equals clamping the total.
 * Buffers (row-major float4 RGBA): a with pitch a_pitch, region origin (a_x0, a_y0);
 *   b with pitch b_pitch, region origin (b_x0, b_y0).
 * Work: 2-D range covering (w, h); out-of-range work-items return.  No -D switches.
 * Launched by OpenCLBackend.add (defocus_cl/backends/opencl_backend.py) through
 * cl_launch.ADD, and add_weighted (below) through cl_launch.ADD_WEIGHTED.
 */
__kernel void add(__global float4 *a, const int a_pitch, const int a_x0, const int a_y0,
                  __global const float4 *b, const int b_pitch, const int b_x0, const int b_y0,
                  const int w, const int h)
{
    const int i = get_global_id(0), j = get_global_id(1);
    if (i >= w || j >= h)
        return;
    const size_t d = (size_t)(a_y0 + j) * a_pitch + a_x0 + i;
    float4 v = a[d] + b[(size_t)(b_y0 + j) * b_pitch + b_x0 + i];
    v.w = clamp(v.w, 0.0f, 1.0f);
    a[d] = v;
}

/* a[dst] = a[dst] + wt * b[src], alpha clamped likewise: the lens field's blend of tile
 * kernels (docs/design.md §8).  wt = wx[i] * wy[j], the region's separable weights (w and h
 * floats), or with plane != 0 wt = wx[j * w + i], a w x h plane (wy not read). */
__kernel void add_weighted(__global float4 *a, const int a_pitch, const int a_x0, const int a_y0,
                           __global const float4 *b, const int b_pitch, const int b_x0, const int b_y0,
                           const int w, const int h, __global const float *wx, __global const float *wy,
                           const int plane)
{
    const int i = get_global_id(0), j = get_global_id(1);
    if (i >= w || j >= h)
        return;
    const size_t d = (size_t)(a_y0 + j) * a_pitch + a_x0 + i;
    const float wt = plane ? wx[(size_t)j * w + i] : wx[i] * wy[j];
    float4 v = a[d] + wt * b[(size_t)(b_y0 + j) * b_pitch + b_x0 + i];
    v.w = clamp(v.w, 0.0f, 1.0f);
    a[d] = v;
}
