"""Regenerate ``examples/scene/``: a TOML scene whose layers are PNG and EXR files.

    python examples/make_example.py            # writes examples/scene/*
    defocus-cl render examples/scene/scene.toml -o out.png
    defocus-cl sweep  examples/scene/scene.toml --focus 1:8:12 -o frames/f.%04d.exr

The layers are the built-in demo's at 160x108 px:

* ``foreground.png`` 8-bit sRGB with straight alpha (the common way
  silhouettes arrive), read back linear and premultiplied once;
* ``subject.png``    8-bit sRGB with straight alpha;
* ``background.exr`` half-float linear (its lights reach ~40, beyond any PNG).
"""
from __future__ import annotations

import os
import sys

from defocus_cl import io as dio
from defocus_cl.demo import DEMO_DEPTHS, demo_layers

SIZE = (160, 108)

TOML = """\
# defocus_cl scene file: distances in metres, coc in signed pixels.
# Image paths are relative to this file.

[camera]
focal_length = 0.085      # 85 mm
f_number = 1.4
focus_distance = 2.0      # the subject is in focus
sensor_width = 0.036      # 36 mm over the image width (or pixel_pitch = ...)

[defaults]                # the command line overrides these
model = "coombs"
aperture = "disk"
boundary = "epc"
samples = 96              # aperture samples for model = "rpb"

[[layers]]
name = "foreground"
image = "foreground.png"  # 8-bit sRGB, straight alpha: linearised and premultiplied once
depth = {fg}

[[layers]]
name = "subject"
image = "subject.png"
depth = {mid}

[[layers]]
name = "background"
image = "background.exr"  # linear, premultiplied (half float)
depth = {bg}
"""


def main(out_dir=None):
    out_dir = out_dir or os.path.join(os.path.dirname(os.path.abspath(__file__)), "scene")
    os.makedirs(out_dir, exist_ok=True)
    layers = demo_layers(*SIZE)
    dio.write_image(os.path.join(out_dir, "foreground.png"), layers["foreground"])
    dio.write_image(os.path.join(out_dir, "subject.png"), layers["subject"])
    dio.write_image(os.path.join(out_dir, "background.exr"), layers["background"], half=True)
    with open(os.path.join(out_dir, "scene.toml"), "w") as fh:
        fh.write(TOML.format(fg=DEMO_DEPTHS["foreground"], mid=DEMO_DEPTHS["subject"],
                             bg=DEMO_DEPTHS["background"]))
    return out_dir


if __name__ == "__main__":
    print(main(sys.argv[1] if len(sys.argv) > 1 else None))
