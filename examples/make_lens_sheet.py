"""The README's lens contact sheet: the effects of docs/design.md §8 (and the anamorphic squeeze
and colour apertures) on the RGB-D example, each made by one ``defocus-cl`` command.

Run:  python examples/make_lens_sheet.py        (under a minute: 48 s on 2 cores of an AMD EPYC)

Runs the commands of ``COMMANDS`` (the same ones README.md lists) into a temporary folder and
lays the results out at half size, two by two, as ``examples/rgbd/lens_sheet.png``.
"""
from __future__ import annotations

import pathlib
import shlex
import subprocess
import sys
import tempfile

import numpy as np

HERE = pathlib.Path(__file__).resolve().parent
SCENE = "examples/rgbd/scene.toml"

#: (label, the command after ``defocus-cl``); ``OUT`` is each one's output file.  The colour
#: aperture's image is written by :func:`colour_aperture` as ``fringe.exr``.
COMMANDS = [
    ("miniature: a tilted plane of focus",
     f"render {SCENE} --model auto --focus-tilt=-70,0 -o OUT"),
    ("cat's eyes at the corners",
     f"render {SCENE} --model auto --f-number 0.5 --highlights --vignetting 1 -o OUT"),
    ("anamorphic bokeh",
     f"render {SCENE} --model auto --f-number 0.5 --highlights --squeeze 2 -o OUT"),
    ("colour fringes",
     f"render {SCENE} --model auto --f-number 0.5 --highlights --aperture rgbimage:DIR/fringe.exr -o OUT"),
]


def colour_aperture(path):
    """A disk whose red reaches farther than its green and blue: red-rimmed bokeh (linear RGB)."""
    n = 65
    y, x = np.mgrid[:n, :n] - (n - 1) / 2
    r = np.hypot(x, y)
    img = np.stack([np.clip(32.5 - r, 0, 1), np.clip(29.5 - r, 0, 1), np.clip(27.5 - r, 0, 1)], -1)
    import defocus_cl as dc
    dc.io.write_image(path, img.astype(np.float32))


def main():
    import defocus_cl as dc
    top = HERE.parent
    panels = []
    with tempfile.TemporaryDirectory() as tmp:
        colour_aperture(pathlib.Path(tmp) / "fringe.exr")
        for k, (label, cmd) in enumerate(COMMANDS):
            out = pathlib.Path(tmp) / f"panel{k}.png"
            args = shlex.split(cmd.replace("OUT", str(out)).replace("DIR", tmp))
            print("defocus-cl", cmd, flush=True)
            subprocess.run([sys.executable, "-m", "defocus_cl", *args], check=True, cwd=top)
            panels.append(np.asarray(dc.io.read_image(out), np.float64))
    H, W = panels[0].shape[:2]
    h, w = H // 2, W // 2
    half = [p[:2 * h, :2 * w].reshape(h, 2, w, 2, -1).mean(axis=(1, 3))[..., :3] for p in panels]
    gap_v = np.ones((h, 4, 3))
    rows = [np.concatenate([half[i], gap_v, half[i + 1]], axis=1) for i in (0, 2)]
    sheet = np.concatenate([rows[0], np.ones((4, 2 * w + 4, 3)), rows[1]], axis=0)
    dc.io.write_image(HERE / "rgbd" / "lens_sheet.png", sheet.astype(np.float32))
    print(f"wrote {HERE / 'rgbd' / 'lens_sheet.png'}")


if __name__ == "__main__":
    main()
