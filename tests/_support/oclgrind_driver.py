"""Exercise every OpenCL kernel on tiny and odd sizes; run under Oclgrind.

Run by tests/test_oclgrind.py as::

    oclgrind --max-wgsize 256 --local-mem-size 49152 --check-api --data-races \\
             --log LOG python tests/_support/oclgrind_driver.py [--broken]

The ``oclgrind`` wrapper LD_PRELOADs Oclgrind's OpenCL runtime, which
overrides the ICD loader bundled in pyopencl's wheel, so the only platform
pyopencl sees is the Oclgrind simulator.  Every report Oclgrind makes goes
to LOG; the test fails when LOG is not empty.  The driver itself also checks
each result against the NumPy float64 backend (a kernel could be wrong
without an invalid access) and exits non-zero on a mismatch.

``--broken`` launches a deliberately out-of-bounds kernel first, to prove the
harness does catch invalid reads.  ``--quick`` runs a smaller set.
"""
from __future__ import annotations

import argparse
import sys

import numpy as np

BROKEN_SRC = """
__kernel void oob(__global const float *src, __global float *dst, const int n)
{
    const int i = get_global_id(0);
    dst[i] = src[i + n];          /* reads n floats past the end of src */
}
"""


def check(name, got, ref, tol=2e-6):
    got = np.asarray(got, np.float64)
    ref = np.asarray(ref, np.float64)
    if got.shape != ref.shape or not np.all(np.isfinite(got)):
        print(f"MISMATCH {name}: shape {got.shape} vs {ref.shape} / non-finite", flush=True)
        return 1
    den = max(float(np.sqrt(np.sum(ref * ref))), 1e-30)
    err = float(np.sqrt(np.sum((got - ref) ** 2))) / den
    if err > tol:
        print(f"MISMATCH {name}: relative L2 {err:.3g}", flush=True)
        return 1
    return 0


def broken(be):
    import pyopencl as cl
    ctx, q = be.rt.context, be.rt.queue
    prg = cl.Program(ctx, BROKEN_SRC).build()
    n = 16
    src = cl.Buffer(ctx, cl.mem_flags.READ_ONLY | cl.mem_flags.COPY_HOST_PTR, hostbuf=np.ones(n, np.float32))
    dst = cl.Buffer(ctx, cl.mem_flags.WRITE_ONLY, n * 4)
    prg.oob(q, (n,), (n,), src, dst, np.int32(n))
    q.finish()


def main(argv=None) -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--broken", action="store_true")
    ap.add_argument("--quick", action="store_true")
    args = ap.parse_args(argv)

    import pyopencl as cl
    import defocus_cl as dc
    from defocus_cl.aperture import Disk, Gaussian, Polygon
    from defocus_cl.backends.opencl_backend import OpenCLBackend

    platforms = [p.name for p in cl.get_platforms()]
    print("platforms:", platforms, flush=True)
    if not any("Oclgrind" in p for p in platforms):
        print("Oclgrind platform not found: run this under the oclgrind wrapper", flush=True)
        return 3
    from defocus_cl.backends.cl_runtime import CLRuntime
    fetched = set()
    real_kernel = CLRuntime.kernel

    def recording(self, filename, name, options=()):  # every kernel is fetched to be launched
        fetched.add(name)
        return real_kernel(self, filename, name, options)
    CLRuntime.kernel = recording

    be = OpenCLBackend()
    print("device:", be.describe(), "max work-group", be.rt.device.max_work_group_size,
          "local mem", be.rt.device.local_mem_size, flush=True)
    print("code paths:", "cpu" if be.rt.is_cpu else "gpu", "constant buffer",
          be.rt.limits.max_constant_buffer_size, flush=True)
    if args.broken:
        broken(be)

    rng = np.random.default_rng(7)
    bad = 0
    sizes = [(1, 1), (1, 9), (9, 1), (2, 2), (3, 7), (2, 9), (1, 65)]
    if args.quick:
        sizes = [(1, 1), (1, 9), (9, 1), (3, 7)]
    radii = {"disk": [0.7, 1.6, 3.3, 12.0], "gaussian": [0.6, 2.0, 9.0], "polygon:6": [2.5, 11.0]}

    # --- convolution: every aperture and path, tiny and odd sizes, radius >> image
    for (h, w) in sizes:
        img = rng.random((h, w, 4))
        for aperture, rs in radii.items():
            for r in rs:
                for boundary in ("zero", "epc"):
                    ref = dc.blur(img, r, aperture=aperture, boundary=boundary, backend="numpy")
                    got = dc.blur(img, r, aperture=aperture, boundary=boundary, backend=be)
                    bad += check(f"blur {h}x{w} {aperture} r={r} {boundary}", got, ref)
        # forced direct / spans paths of the engine
        for r in (1.6, 3.3, 7.5):
            fp = Disk().footprint(r)
            ref = dc.blur(img, r, backend="numpy")
            for path in ("direct", "spans"):
                src = be.upload(img)
                out = be.empty_like(src)
                be.conv.convolve(src.data, out.data, h, w, fp, path=path)
                bad += check(f"engine {path} {h}x{w} r={r}", be.download(out), ref)
        # the EPC normaliser alone
        for fp in (Disk().footprint(5.0), Gaussian().footprint(3.0), Polygon(5).footprint(4.0)):
            ref = dc.get_backend("numpy").beta((h, w), fp)[..., 0]
            bad += check(f"beta {h}x{w} {fp.aperture}", be.download(be.beta((h, w), fp)), ref)

    # --- every model on tiny scenes (composite, epc_divide, under, add, rpb_gather, alpha_plane)
    scene_sizes = [(1, 1), (1, 9), (9, 1), (7, 9)] if not args.quick else [(1, 1), (7, 9)]
    for (h, w) in scene_sizes:
        fg = rng.random((h, w, 4))
        fg[..., 3] = (rng.random((h, w)) < 0.5) * rng.random((h, w))
        fg[..., :3] *= fg[..., 3:]
        mid = rng.random((h, w, 4))
        mid[..., :3] *= mid[..., 3:]
        bgl = rng.random((h, w, 4))
        bgl[..., 3] = 1.0
        scenes = {
            "two": dc.Scene([dc.Layer(fg, coc=-2.5), dc.Layer(bgl, coc=3.0)]),
            "focus": dc.Scene([dc.Layer(fg, coc=0.0), dc.Layer(bgl, coc=6.0)]),
            "three": dc.Scene([dc.Layer(fg, coc=-4.0), dc.Layer(mid, coc=1.2), dc.Layer(bgl, coc=9.0)]),
        }
        for sname, sc in scenes.items():
            for model, boundary in (("convolve", "zero"), ("mcb", "zero"), ("mcb", "epc"), ("coombs", "zero"),
                                    ("coombs", "epc"), ("rpb", "zero"), ("rpb", "epc"), ("auto", "zero"), ("auto", "epc")):
                kw = dict(model=model, boundary=boundary, samples=8)
                ref = dc.render(sc, backend="numpy", **kw)
                got = dc.render(sc, backend=be, **kw)
                bad += check(f"render {sname} {h}x{w} {model} {boundary}", got, ref, tol=1e-5)
    # a colour aperture (composite_channel, fold_channel, rpb_gather_colour) on tiny scenes, and
    # a lens field (rpb_gather_field, with -DCOLOUR_WEIGHTS=1 too; add_weighted) with it and the disk
    from defocus_cl.aperture import ImageAperture
    yy, xx = np.mgrid[-4:5, -4:5]
    rr = np.hypot(xx, yy)
    colour = ImageAperture(np.stack([(rr < 4.5), (rr < 3.0), (rr < 2.0)], -1).astype(float), channels="rgb")
    cam = dc.ThinLens(focal_length=0.05, f_number=2.0, focus_distance=2.0, pixel_pitch=2e-5, focus_tilt=(3.0, 5.0),
                      vignetting=0.5)
    flat = cam.with_lens(focus_tilt=(6.0, 0.0), vignetting=0.0)
    side = cam.with_lens(focus_tilt=(0.0, -6.0), vignetting=0.0)
    both = cam.with_lens(vignetting=0.0)  # a tilt about both axes: the level blend in |c|
    for (h, w) in [(1, 9), (7, 9)]:
        fg = rng.random((h, w, 4))
        fg[..., 3] = (rng.random((h, w)) < 0.5) * rng.random((h, w))
        fg[..., :3] *= fg[..., 3:]
        bgl = rng.random((h, w, 4))
        bgl[..., 3] = 1.0
        layers = [dc.Layer(fg, coc=-2.5), dc.Layer(np.where(fg > 0.3, fg, 0.0), coc=0.0), dc.Layer(bgl, coc=3.0)]
        runs = [("colour", None, colour, m, b) for m, b in (("convolve", "zero"), ("mcb", "epc"), ("coombs", "zero"),
                                                             ("coombs", "epc"), ("rpb", "zero"), ("rpb", "epc"),
                                                             ("auto", "zero"))]
        if h > 1:
            runs += [("lens field", cam, ap, m, "zero") for ap in ("disk", colour) for m in ("mcb", "rpb")]
            # a tilt about one axis alone: convolve_field's kernel table by rows, by columns
            runs += [("row tilt", flat, "disk", m, b) for m, b in (("mcb", "zero"), ("coombs", "epc"), ("auto", "zero"))]
            runs += [("column tilt", side, "disk", m, b) for m, b in (("mcb", "epc"), ("auto", "zero"))]
            runs += [("two-axis tilt", both, "disk", m, b) for m, b in (("mcb", "zero"), ("coombs", "epc"),
                                                                         ("auto", "zero"))]
        for cname, camera, ap, model, boundary in runs:
            lays = layers if camera is None else [dc.Layer(lay.rgba, depth=camera.depth_at_coc(lay.coc))
                                                  for lay in layers]  # a tilt needs depths
            sc = dc.Scene(lays, camera=camera)
            kw = dict(model=model, boundary=boundary, samples=8, aperture=ap)
            ref = dc.render(sc, backend="numpy", **kw)
            got = dc.render(sc, backend=be, **kw)
            bad += check(f"render {cname} {getattr(ap, 'name', ap)} {h}x{w} {model} {boundary}", got, ref, tol=1e-5)
    # a 40x44 scene: several auto tiles, a partial last tile, tiled passes under a budget
    h, w = 40, 44
    fg = np.zeros((h, w, 4))
    fg[:, :19] = [0.4, 0.3, 0.2, 1.0]
    bgl = rng.random((h, w, 4))
    bgl[..., 3] = 1.0
    sc = dc.Scene([dc.Layer(fg, coc=-2.0), dc.Layer(bgl, coc=2.5)])
    ref = dc.render(sc, model="auto", samples=8, backend="numpy")
    bad += check("render auto 40x44", dc.render(sc, model="auto", samples=8, backend=be), ref, tol=1e-5)
    p = dc.plan(sc, model="coombs", backend=be, max_device_bytes=dc.plan(sc, backend=be).peak_device_bytes // 2)
    bad += check("tiled coombs 40x44", dc.execute(p, sc, be), dc.render(sc, backend="numpy"), tol=1e-5)
    # device arrays in and out: count_nonfinite, the device-to-device layer copy
    import pyopencl.array as cla
    dev = cla.to_device(be.queue, rng.random((3, 7, 4)).astype(np.float32))
    got = dc.blur(dev, 1.6, backend=be).get()
    bad += check("blur device 3x7", got, dc.blur(dev.get().astype(np.float64), 1.6, backend="numpy"))
    nan = dev.get()
    nan[1, 2, 0] = np.nan
    if be.count_nonfinite(cla.to_device(be.queue, nan)) != 1:
        print("MISMATCH count_nonfinite", flush=True)
        bad += 1
    # fewer than 4 channels: expanded to RGBA and packed back on the device (channels.cl)
    for shape in ((5, 9), (5, 9, 1), (4, 7, 2), (3, 65, 3)):
        img = rng.random(shape).astype(np.float32)
        bad += check(f"blur {shape}", dc.blur(img, 1.6, backend=be), dc.blur(img, 1.6, backend="numpy"))
    # RGB-D slicing on the device (rgbd_slice.cl, rgbd_fill.cl, rgbd_edges.cl, rgbd_masks.cl): the same
    # maps, levels, split, slices, fill
    from defocus_cl import _rgbd_masks, rgbd, rgbd_device
    for (h, w) in ([(1, 1), (1, 9), (9, 1), (2, 2), (7, 9), (33, 65)] if not args.quick else [(1, 1), (7, 9)]):
        c = rng.uniform(-6.0, 8.0, (h, w))
        c.flat[0] = -8.0
        img = rng.random((h, w, 4)).astype(np.float32)
        img[..., 3] = np.where(rng.random((h, w)) < 0.7, 1.0, img[..., 3])
        s = rgbd.coc_slices(c)
        bad += check(f"rgbd levels {h}x{w}", rgbd_device.coc_slices(c, backend=be).levels, s.levels, tol=0)
        hm, dm = rgbd.host_maps(img, c, s), rgbd_device.device_maps(be.rt, img, c, s)
        for k in ("front", "back", "t32", "gain32", "opaque", "edge", "tile_bits"):
            bad += check(f"rgbd maps {k} {h}x{w}", getattr(dm, k).astype(float), getattr(hm, k).astype(float), tol=0)
        for (_, a), (_, b) in zip(rgbd_device.slice_layers(img, c, s, backend=be), rgbd.slice_layers(img, c, s)):
            bad += check(f"rgbd slice {h}x{w}", a.rgba, b.rgba, tol=0)
        weight = (rng.random((h, w)) < 0.4).astype(np.float32)
        weight.flat[0] = 1.0
        colour = rng.random((3, h, w)).astype(np.float32)
        bad += check(f"rgbd push-pull {h}x{w}", rgbd_device.push_pull(be.rt, colour, weight),
                     np.stack(_rgbd_masks._push_pull(list(colour), weight)), tol=0)
        # depth edges (rgbd_edges.cl, rgbd_masks.cl): a card over a wall, anti-aliased, and a
        # strand; the split, then each slice's masks, boxes and fill, as on the host
        ce = np.full((h, w), 5.0)
        ce[h // 4:h - h // 4, : max(1, w // 2)] = -6.0
        ce[:, w - 1 - w // 5] = -6.0
        pe = rng.random((h, w, 4)).astype(np.float32)
        pe[..., 3] = 1.0
        pe[:, max(0, w // 2 - 1):w // 2 + 1, :3] *= 0.5
        for split in (True, False):
            hs, he = rgbd_device.slice_photo(pe, ce.copy(), rgbd.coc_slices(ce), split_edges=split, backend=None)
            ds, de = rgbd_device.slice_photo(pe, ce.copy(), rgbd.coc_slices(ce), split_edges=split, backend=be)
            if [lv for lv, _ in hs] != [lv for lv, _ in ds] or (he is None) != (de is None) or \
                    [sl.bbox for _, sl in hs] != [sl.bbox for _, sl in ds]:
                print(f"MISMATCH rgbd edge slices {h}x{w}", flush=True)
                bad += 1
                continue
            for (_, a), (_, b) in zip(hs, ds):
                bad += check(f"rgbd edge slice {h}x{w}", b.rgba, a.rgba, tol=0)
            if he is not None:
                for x, y in zip(he, de):
                    bad += check(f"rgbd edges {h}x{w}", y, x, tol=0)
    be.finish()
    print("kernels launched:", " ".join(sorted(fetched)), flush=True)
    print(f"done: {bad} mismatch(es)", flush=True)
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
