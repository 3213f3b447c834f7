"""Write examples/rgbd/: a photograph with a depth map, as scikit-image ships it.

``skimage.data.stereo_motorcycle()`` is the Middlebury 2014 "Motorcycle" pair, down-sampled
to 741 x 500, with its ground-truth disparity (pixels; inf where there is none).  Its
calibration, from the function's documentation: focal length 994.978 px, baseline
193.001 mm, principal-point offset between the views (doffs) 31.086 px, so the depth is
``z = 0.193001 * 994.978 / (d + 31.086)`` metres.  This writes

* ``photo.png``: the left view, 8-bit sRGB, as a phone or a camera would give it;
* ``disparity.exr``: the disparity, one float channel, inf where unknown;
* ``scene.toml``: ``[camera]`` (a 100 mm lens at f/1.2 whose pixel pitch makes 994.978 px
  of focal length) beside ``[rgbd]`` (the two files, the kind and its calibration, and the
  pixel to focus on).

``--render`` also renders ``sheet.png`` for the README (half size): the photo; focused on the
motorcycle; focused on the shelves at 5 m; the same with highlight recovery.

Run:  python examples/make_rgbd_example.py [--render]   (then see README.md, "Photographs with depth")
"""
from __future__ import annotations

import pathlib

import numpy as np

import defocus_cl as dc

HERE = pathlib.Path(__file__).resolve().parent / "rgbd"
FOCAL_PX, BASELINE, DOFFS = 994.978, 0.193001, 31.086
FOCAL_LENGTH = 0.1
FOCUS_AT = (330, 250)   # the motorcycle's front fork

TOML = f"""# A photograph and its depth map (examples/make_rgbd_example.py wrote this)
[camera]
focal_length = {FOCAL_LENGTH}          # metres: 100 mm
f_number = 1.2
pixel_pitch = {FOCAL_LENGTH / FOCAL_PX!r}   # 100 mm / 994.978 px: a 74 mm-wide sensor

[rgbd]
image = "photo.png"
depth = "disparity.exr"
kind = "disparity"              # pixels; z = baseline * focal_px / (d + disparity_offset)
baseline = {BASELINE}               # metres
focal_px = {FOCAL_PX}
disparity_offset = {DOFFS}         # Middlebury's doffs
focus_at = [{FOCUS_AT[0]}, {FOCUS_AT[1]}]          # focus on the surface seen at this pixel
"""


def main():
    from skimage.data import stereo_motorcycle
    left, _, disp = stereo_motorcycle()
    HERE.mkdir(parents=True, exist_ok=True)
    dc.io.write_image(HERE / "photo.png", dc.io.srgb_to_linear(left / 255.0), bits=8)
    dc.io.write_image(HERE / "disparity.exr", disp.astype(np.float32)[..., None])
    (HERE / "scene.toml").write_text(TOML)
    print(f"wrote {HERE}/photo.png, disparity.exr, scene.toml ({left.shape[1]} x {left.shape[0]} px)")


def render_sheet(backend="auto", model="auto"):
    """The README's sheet: photo | focus on the motorcycle / focus at 5 m | the same, highlights."""
    sf = dc.load_scene(HERE / "scene.toml")
    near = dc.render(sf.scene, model=model, backend=backend)
    far_scene = sf.scene.with_camera(sf.scene.camera.with_focus(5.0))
    far = dc.render(far_scene, model=model, backend=backend)
    bright = dc.Scene.from_depth(HERE / "photo.png", dc.io.read_depth(HERE / "disparity.exr"),
                                 camera=far_scene.camera, kind="disparity", baseline=BASELINE, focal_px=FOCAL_PX,
                                 disparity_offset=DOFFS, highlights=True)
    hi = dc.render(bright, model=model, backend=backend)
    photo = dc.io.read_image(HERE / "photo.png")
    half = [np.asarray(a, np.float64)[:500 // 2 * 2, :740].reshape(250, 2, 370, 2, 4).mean(axis=(1, 3))
            for a in (photo, near, far, hi)]
    gap = np.ones((250, 4, 4))
    sheet = np.concatenate([np.concatenate([half[0], gap, half[1]], axis=1),
                            np.ones((4, 744, 4)),
                            np.concatenate([half[2], gap, half[3]], axis=1)], axis=0)
    dc.io.write_image(HERE / "sheet.png", sheet)
    print(f"wrote {HERE}/sheet.png ({len(sf.scene)} slices focused on the motorcycle at "
          f"{sf.scene.camera.focus_distance:.3f} m, {len(far_scene)} at 5 m)")


if __name__ == "__main__":
    import sys
    main()
    if "--render" in sys.argv[1:]:
        render_sheet()
