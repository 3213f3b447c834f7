/* convolve_beta.cl -- the EPC normaliser beta = h * 1_image (zero padding).
 *
 * Math.  beta[y][x] = sum over kernel offsets (dy, dx) with (y+dy, x+dx)
 * inside the image of K[dy][dx]  = a rectangle sum of K, read from the
 * kernel's summed-area table S (computed in float64 on the host and passed
 * as a double-single pair shi + slo, each (n+1) x (n+1), n = 2h+1):
 *     S[i][j] = sum_{i' < i, j' < j} K[i'][j'],
 *     beta = S[i1][j1] - S[i0][j1] - S[i1][j0] + S[i0][j0],
 *     i0 = max(0, h - y), i1 = min(n, h + H - y), same for j with x and W.
 * Away from the border (i0 = j0 = 0, i1 = j1 = n) this is S[n][n] = 1.
 *
 * Buffers.  dst: H*W float (one value per pixel, row-major, float32).
 * shi, slo: (n+1)*(n+1) float, row-major.
 * Launch: 2-D global (>= W, >= H), guarded.
 *
 * -D switches: none.
 * Launched by defocus_cl.backends.cl_convolve.ConvolutionEngine.beta through
 * cl_launch.CONVOLVE_BETA.
 */
__kernel void convolve_beta(__global float *dst, int H, int W, int h,
                            __global const float *shi, __global const float *slo)
{
    int x = get_global_id(0), y = get_global_id(1);
    if (x >= W || y >= H)
        return;
    int n = 2 * h + 1, m = n + 1;
    int i0 = max(0, h - y), i1 = min(n, h + H - y);
    int j0 = max(0, h - x), j1 = min(n, h + W - x);
    int a = i1 * m + j1, b = i0 * m + j1, c = i1 * m + j0, d = i0 * m + j0;
    float vh = (shi[a] - shi[b]) - (shi[c] - shi[d]);
    float vl = (slo[a] - slo[b]) - (slo[c] - slo[d]);
    dst[(size_t)y * W + x] = vh + vl;
}
