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
 * the host), through cl_launch.EXPAND_CHANNELS and cl_launch.PACK_CHANNELS.  fold_channel
 * (below: one colour channel and the alpha, two half-frames side by side) is a colour
 * aperture's, launched by OpenCLBackend.convolve_composite_channel.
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

/* fold_channel -- one colour channel and the alpha of an RGBA image, folded into a float4
 * image of about half its width, so that a colour aperture's per-channel convolution
 * (OpenCLBackend.convolve_composite_channel) convolves two channels, not four.
 *
 * Math: the W-wide frame's left columns [0, fold_at) and its right columns [fold_at, W) lie
 * side by side; dst is Wf = fold_at + h wide (h the kernel's half-width) and
 *     dst[y, x] = (src[y, x].c, src[y, x].w, src[y, x + shift].c, src[y, x + shift].w),
 * shift = fold_at - h, every source pixel at or past column W read as 0.  A zero-padded
 * convolution of dst with a kernel of half-width <= h is then the source's convolution: the
 * left half's at dst column X (X < fold_at), the right half's at X - shift (X >= fold_at),
 * each lane pair on its own (composite.cl, composite_channel, reads them so).
 *
 * Buffers: src, the RGBA image, its row y at pixel src_origin + y * src_pitch (a window read
 * in place); dst, H x Wf float4, row-major.  c = channel (0, 1, 2).
 * Launch: 2-D over (Wf, H), guarded.  No -D switches.
 * Launched by OpenCLBackend.convolve_composite_channel through cl_launch.FOLD_CHANNEL.
 */
inline float channel_of(const float4 v, const int c)
{
    return c == 0 ? v.x : (c == 1 ? v.y : v.z);
}

__kernel void fold_channel(__global float4 *dst, __global const float4 *src, const int src_pitch,
                           const long src_origin, const int H, const int W, const int Wf, const int shift,
                           const int channel)
{
    const int x = get_global_id(0), y = get_global_id(1);
    if (x >= Wf || y >= H)
        return;
    __global const float4 *row = src + (size_t)src_origin + (size_t)y * src_pitch;
    const float4 l = x < W ? row[x] : (float4)(0.0f);
    const int xr = x + shift;
    const float4 r = xr < W ? row[xr] : (float4)(0.0f);
    dst[(size_t)y * Wf + x] = (float4)(channel_of(l, channel), l.w, channel_of(r, channel), r.w);
}
