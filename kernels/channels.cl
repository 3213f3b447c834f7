/* channels.cl -- images of 1 to 4 channels to and from the float4 RGBA layout.
 *
 * Math.  expand_channels: dst[i] = (src[C i], ..., src[C i + C - 1], 0, ...) -- the C
 * channels of pixel i, the missing ones 0 (what every kernel reads: one float4 per pixel);
 * pack_channels: dst[C i + c] = src[i].s_c for c < C (the inverse: the first C channels).
 *
 * Buffers.  The C-channel image: n*C float, pixel-interleaved, row-major.
 * The RGBA image: n float4.  n = H*W pixels.  Launch: 1-D, global size >= n (guarded).
 *
 * -D switches: none (C is an argument, 1 <= C <= 4).
 * Launched by defocus_cl.backends.opencl_backend.OpenCLBackend.upload_channels and
 * .download_channels (dc.blur of a (H, W) or (H, W, C < 4) image, so it is not padded on
 * the host), through cl_launch.EXPAND_CHANNELS and cl_launch.PACK_CHANNELS.
 */
__kernel void expand_channels(__global float4 *dst, __global const float *src, const int n, const int C)
{
    const size_t i = get_global_id(0);
    if (i >= (size_t)n)
        return;
    __global const float *p = src + i * (size_t)C;
    float4 v = (float4)(p[0], 0.0f, 0.0f, 0.0f);
    if (C > 1) v.y = p[1];
    if (C > 2) v.z = p[2];
    if (C > 3) v.w = p[3];
    dst[i] = v;
}

__kernel void pack_channels(__global float *dst, __global const float4 *src, const int n, const int C)
{
    const size_t i = get_global_id(0);
    if (i >= (size_t)n)
        return;
    const float4 v = src[i];
    __global float *p = dst + i * (size_t)C;
    p[0] = v.x;
    if (C > 1) p[1] = v.y;
    if (C > 2) p[2] = v.z;
    if (C > 3) p[3] = v.w;
}
