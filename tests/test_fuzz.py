"""Bounded fuzzing of the scene-file loader and the image readers (issue 7, item 6).

Fixed seeds, a few hundred cases, well under 30 s.  The only acceptable
outcomes are a successful load or *our* clear exception:

* :func:`defocus_cl.scenefile.load_scene` -> ``SceneFileError`` (a
  ``ValueError``) naming the file;
* :func:`defocus_cl.io.read_image` / ``read_parts`` / ``read_header`` ->
  ``ImageIOError`` (an ``OSError``) naming the file.

Never another exception type, never a crash, never a hang.  The image cases
run in one child process (OpenImageIO is C++: a crash would take pytest
down), which prints each case before trying it, so a crash or a hang names
the case that caused it.
"""
from __future__ import annotations

import json
import subprocess
import sys
import textwrap

import numpy as np
import pytest

from defocus_cl import io as dio
from defocus_cl.scenefile import SceneFileError, load_scene

SEED = 20071
N_TOML_MUTATIONS = 220
N_IMAGE_CASES_PER_FORMAT = 45
IMAGE_TIMEOUT = 120


# ---------------------------------------------------------------------------
# scene files (TOML)
# ---------------------------------------------------------------------------
VALID = textwrap.dedent("""\
    [camera]
    focal_length = 0.05
    f_number = 2.0
    focus_distance = 2.0
    pixel_pitch = 2e-5

    [defaults]
    model = "coombs"
    aperture = "disk"
    boundary = "epc"
    samples = 16

    [[layers]]
    name = "fg"
    image = "fg.png"
    depth = 1.5
    alpha = "auto"
    colorspace = "auto"

    [[layers]]
    name = "bg"
    image = "bg.exr"
    coc = 3.0
    subimage = 0
    """)

WRONG_VALUES = ['"text"', "1", "-1", "0", "1.5", "-0.0", "nan", "inf", "-inf", "true", "false", "[]", "[1, 2]",
                '["a"]', "{}", "{ a = 1 }", "1979-05-27", "1e400", "0x10", '""', '"../../../etc/passwd"',
                '"fg.png"', '"polygon:2"', '"polygon:x"', "9999999999999999999", "1e-320"]
KEYS = ["focal_length", "f_number", "focus_distance", "pixel_pitch", "sensor_width", "model", "aperture",
        "boundary", "samples", "name", "image", "depth", "coc", "alpha", "colorspace", "subimage", "bogus"]


@pytest.fixture(scope="module")
def scene_dir(tmp_path_factory):
    d = tmp_path_factory.mktemp("fuzz_scene")
    rng = np.random.default_rng(1)
    fg = rng.random((6, 8, 4)).astype(np.float32)
    fg[..., :3] *= fg[..., 3:]
    dio.write_image(d / "fg.png", fg)
    dio.write_image(d / "bg.exr", rng.random((6, 8, 4)).astype(np.float32))
    (d / "scene.toml").write_text(VALID)
    load_scene(d / "scene.toml")               # the seed file itself is valid
    return d


def _mutations(rng):
    lines = VALID.splitlines()
    value_lines = [i for i, l in enumerate(lines) if "=" in l]
    for n in range(N_TOML_MUTATIONS):
        kind = n % 7
        if kind == 0:        # one value of a wrong type or out of range
            ls = list(lines)
            i = value_lines[rng.integers(len(value_lines))]
            key = ls[i].split("=")[0]
            ls[i] = f"{key}= {WRONG_VALUES[rng.integers(len(WRONG_VALUES))]}"
            yield "wrong-value", "\n".join(ls).encode()
        elif kind == 1:      # a key moved to another table, or an unknown key
            ls = list(lines)
            ls.insert(int(rng.integers(len(ls) + 1)), f"{KEYS[rng.integers(len(KEYS))]} = "
                      f"{WRONG_VALUES[rng.integers(len(WRONG_VALUES))]}")
            yield "inserted-key", "\n".join(ls).encode()
        elif kind == 2:      # lines deleted
            keep = rng.random(len(lines)) > 0.25
            yield "deleted-lines", "\n".join(l for l, k in zip(lines, keep) if k).encode()
        elif kind == 3:      # truncated
            data = VALID.encode()
            yield "truncated", data[: int(rng.integers(len(data)))]
        elif kind == 4:      # random byte flips
            data = bytearray(VALID.encode())
            for _ in range(int(rng.integers(1, 8))):
                data[int(rng.integers(len(data)))] = int(rng.integers(256))
            yield "byte-flips", bytes(data)
        elif kind == 5:      # table headers shuffled / duplicated
            ls = list(lines)
            hdr = ["[camera]", "[defaults]", "[[layers]]", "[layers]", "[[camera]]", "[defaults.model]", "layers = 3"]
            ls[int(rng.integers(len(ls)))] = hdr[rng.integers(len(hdr))]
            yield "headers", "\n".join(ls).encode()
        else:                # random bytes
            yield "random", rng.integers(0, 256, int(rng.integers(0, 300)), dtype=np.uint8).tobytes()


def test_scene_file_fuzz_raises_only_scene_file_errors(scene_dir):
    rng = np.random.default_rng(SEED)
    path = scene_dir / "fuzz.toml"
    outcomes = {"loaded": 0, "rejected": 0}
    for i, (kind, data) in enumerate(_mutations(rng)):
        path.write_bytes(data)
        try:
            sf = load_scene(path)
        except SceneFileError as exc:
            msg = str(exc)
            assert str(path) in msg, (i, kind, msg)        # names the file
            assert "\n" not in msg.strip() or "invalid TOML" in msg, (i, kind, msg)
            outcomes["rejected"] += 1
        except Exception as exc:    # noqa: BLE001 -- the point: nothing else may escape
            pytest.fail(f"case {i} ({kind}): {type(exc).__name__}: {exc}\n--- input:\n{data!r}")
        else:
            assert sf.scene.shape == (6, 8)
            outcomes["loaded"] += 1
    assert outcomes["rejected"] > 0.6 * N_TOML_MUTATIONS, outcomes
    assert outcomes["loaded"] > 0, outcomes     # some mutations are harmless: the loader is not just refusing


@pytest.mark.parametrize("text,match", [
    ("layers = 3", r"layers must be an array of tables"),
    ("[[layers]]\nimage = 3\ncoc = 1.0", r"layers\[0\] image must be a string, got 3"),
    ("[[layers]]\nimage = \"fg.png\"\ncoc = \"far\"", r"layers\[0\] coc must be a number, got 'far'"),
    ("[[layers]]\nimage = \"fg.png\"\ncoc = nan", r"coc must be finite, got nan"),
    ("[[layers]]\nimage = \"fg.png\"\ncoc = true", r"coc must be a number, got True"),
    ("[[layers]]\nimage = \"fg.png\"\ncoc = 1.0\nsubimage = 1.5", r"subimage must be an integer >= 0, got 1\.5"),
    ("[[layers]]\nimage = \"fg.png\"\ncoc = 1.0\nalpha = [1]", r"alpha must be a string, got \[1\]"),
    ("[[layers]]\nimage = \"fg.png\"\ndepth = -1.0\n[camera]\nfocal_length = 0.05\nf_number = 2\n"
     "focus_distance = 2\npixel_pitch = 1e-5", r"depth must be > 0"),
    ("[camera]\nfocal_length = \"50mm\"\nf_number = 2\nfocus_distance = 2\npixel_pitch = 1e-5\n[[layers]]\nimage = \"fg.png\"\ncoc = 1.0",
     r"\[camera\] focal_length must be a number, got '50mm'"),
    ("defaults = 1\n[[layers]]\nimage = \"fg.png\"\ncoc = 1.0", r"defaults must be a table"),
    ("[defaults]\nsamples = 0\n[[layers]]\nimage = \"fg.png\"\ncoc = 1.0", r"samples must be a positive integer, got 0"),
    ("[[layers]]\nimage = \"fg.png\"\ncoc = 1.0\nname = 7", r"name must be a string, got 7"),
    ("\xff\xfe garbage", r"invalid TOML|not a text file"),
])
def test_scene_file_wrong_types_are_named(scene_dir, text, match):
    p = scene_dir / "typed.toml"
    p.write_bytes(text.encode("latin-1"))
    with pytest.raises(SceneFileError, match=match):
        load_scene(p)


def test_layered_exr_scene_fuzz(scene_dir):
    """Mutated bytes of a layered EXR scene: SceneFileError only (in-process: these
    bytes are also covered by the crash-safe child below)."""
    from defocus_cl.scenefile import save_layered_exr
    import defocus_cl as dc
    sc = dc.Scene([dc.Layer(np.random.default_rng(2).random((5, 6, 4)), coc=-1.0, name="a"),
                   dc.Layer(np.ones((5, 6, 4)), coc=2.0, name="b")])
    good = scene_dir / "layers.exr"
    save_layered_exr(good, sc)
    data = good.read_bytes()
    rng = np.random.default_rng(SEED + 1)
    p = scene_dir / "fz.exr"
    rejected = 0
    for i in range(40):
        b = bytearray(data[: int(rng.integers(1, len(data)))] if i % 2 else data)
        for _ in range(int(rng.integers(0, 6))):
            b[int(rng.integers(len(b)))] = int(rng.integers(256))
        p.write_bytes(bytes(b))
        try:
            load_scene(p)
        except SceneFileError as exc:
            assert "fz.exr" in str(exc)
            rejected += 1
        except Exception as exc:   # noqa: BLE001
            pytest.fail(f"case {i}: {type(exc).__name__}: {exc}")
    assert rejected >= 20, rejected   # every truncated file at least: the loader does refuse


# ---------------------------------------------------------------------------
# image readers, in a child process
# ---------------------------------------------------------------------------
CHILD = textwrap.dedent(r"""
    import json, os, sys
    import numpy as np
    from defocus_cl import io as dio
    import OpenImageIO as oiio

    d, n_cases, seed = sys.argv[1], int(sys.argv[2]), int(sys.argv[3])
    rng = np.random.default_rng(seed)
    img = rng.random((9, 11, 4)).astype(np.float32)
    img[..., :3] *= img[..., 3:]
    seeds = {}
    for ext in (".png", ".exr", ".tif"):
        dio.write_image(os.path.join(d, "seed" + ext), img)
    half = os.path.join(d, "seedh.exr")
    dio.write_image(half, img, half=True)
    jpg = os.path.join(d, "seed.jpg")
    out = oiio.ImageOutput.create(jpg)
    assert out.open(jpg, oiio.ImageSpec(11, 9, 3, "uint8"))
    assert out.write_image((img[..., :3] * 255).astype(np.uint8))
    out.close()
    for name in ("seed.png", "seed.exr", "seedh.exr", "seed.tif", "seed.jpg"):
        seeds[name] = open(os.path.join(d, name), "rb").read()

    counts = {"read": 0, "rejected": 0}
    for name, data in seeds.items():
        ext = os.path.splitext(name)[1]
        for i in range(n_cases):
            kind = i % 5
            if kind == 0:
                b = data[: int(rng.integers(0, len(data)))]                       # truncated
            elif kind == 1:
                b = bytearray(data)                                                # flipped bytes
                for _ in range(int(rng.integers(1, 12))):
                    b[int(rng.integers(len(b)))] = int(rng.integers(256))
                b = bytes(b)
            elif kind == 2:
                b = data[:16] + rng.integers(0, 256, int(rng.integers(0, 400)), dtype=np.uint8).tobytes()
            elif kind == 3:                                                        # header kept, body zeroed
                cut = int(rng.integers(8, max(9, len(data) // 2)))
                b = data[:cut] + bytes(len(data) - cut)
            else:
                b = rng.integers(0, 256, int(rng.integers(1, 600)), dtype=np.uint8).tobytes()
            p = os.path.join(d, f"case{ext}")
            with open(p, "wb") as fh:
                fh.write(b)
            print(json.dumps({"case": [name, i, kind]}), flush=True)
            for fn in (dio.read_image, dio.read_parts, dio.read_header):
                try:
                    r = fn(p)
                except dio.ImageIOError as exc:
                    if "case" not in str(exc):
                        print(json.dumps({"bad": [name, i, fn.__name__, "message does not name the file", str(exc)]}))
                    counts["rejected"] += 1
                except Exception as exc:
                    print(json.dumps({"bad": [name, i, fn.__name__, type(exc).__name__, str(exc)[:300]]}), flush=True)
                else:
                    if fn is dio.read_image:
                        if not (isinstance(r, np.ndarray) and r.ndim == 3 and r.shape[2] == 4 and r.dtype == np.float32):
                            print(json.dumps({"bad": [name, i, fn.__name__, "bad array", repr(getattr(r, "shape", r))]}))
                    counts["read"] += 1
    print(json.dumps({"done": counts}), flush=True)
""")


def test_image_reader_fuzz_raises_only_image_io_errors(tmp_path):
    script = tmp_path / "child.py"
    script.write_text(CHILD)
    try:
        r = subprocess.run([sys.executable, str(script), str(tmp_path), str(N_IMAGE_CASES_PER_FORMAT), str(SEED)],
                           capture_output=True, text=True, timeout=IMAGE_TIMEOUT)
    except subprocess.TimeoutExpired as exc:
        last = [l for l in (exc.stdout or b"").decode().splitlines() if l.startswith('{"case"')][-1:]
        pytest.fail(f"image reader hung (over {IMAGE_TIMEOUT} s) at {last}")
    lines = [json.loads(l) for l in r.stdout.splitlines() if l.startswith("{")]
    cases = [l["case"] for l in lines if "case" in l]
    bad = [l["bad"] for l in lines if "bad" in l]
    done = [l["done"] for l in lines if "done" in l]
    assert r.returncode == 0 and done, (f"child died (rc {r.returncode}) at case {cases[-1:]}:\n"
                                        f"{r.stderr[-3000:]}")
    assert not bad, bad[:10]
    assert len(cases) == 5 * N_IMAGE_CASES_PER_FORMAT
    assert done[0]["rejected"] > 0 and done[0]["read"] > 0, done
