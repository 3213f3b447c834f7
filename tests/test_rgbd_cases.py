"""The cached ray-traced RGB-D cases (benchmarks/rgbd_cases.py): present, sane, and the
layered render of the background far from any depth edge matches their thin-lens truth.

Nothing here renders with Mitsuba; the cases are read from benchmarks/data/rgbd_occlusion/.
"""
import math
import pathlib
import sys

import numpy as np
import pytest

import defocus_cl as dc

TOP = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(TOP / "benchmarks"))

import bench_rgbd_edges as bench  # noqa: E402
import rgbd_cases as rc  # noqa: E402

CASE = "straight"
FOCUS = "fg"     # the background blurred by 10 px: the hardest focus for the region away from the edge
# 'away' with auto at this case and focus, as bench_rgbd_edges.md measures it (68.95 dB, on the
# OpenCL and the NumPy backend alike to 0.001 dB; the truth's own noise there is 69.9 dB, so this
# is mostly the truth's): the test allows MARGIN_DB less.  With the foreground in focus no fill
# shows in this region (the background's blur reaches 10 px, the region starts 12 px from the edge).
AWAY_DB = 68.9
MARGIN_DB = 0.2


@pytest.fixture(scope="module")
def case():
    return rc.load_case(CASE)


def test_files_exist_and_are_finite(case):
    names = ["pinhole.exr", "depth.exr", "coverage.exr", "case.json"] + [f"truth_{k}.exr" for k in rc.FOCUS]
    for name in names:
        assert (rc.DATA / CASE / name).is_file(), name
    shape = (rc.SIZE, rc.SIZE)
    assert case["image"].shape == shape + (3,)
    assert case["depth"].shape == shape and case["coverage"].shape == shape
    for arr in [case["image"], case["depth"], case["coverage"], *case["truth"].values()]:
        assert np.isfinite(arr).all()
    for t in case["truth"].values():
        assert t.shape == shape + (3,)
        assert 0.0 <= t.min() and t.max() < 1.0


def test_depth_is_the_two_planes_by_coverage(case):
    z, cov = case["depth"], case["coverage"]
    assert set(np.unique(z)) == {rc.Z_FG, rc.Z_BG}
    assert 0.0 <= cov.min() and cov.max() <= 1.0
    np.testing.assert_array_equal(z == rc.Z_FG, cov >= 0.5)
    # the foreground covers part of the frame, and its colour is nowhere in the background
    fg = cov == 1.0
    assert 0.2 < fg.mean() < 0.6
    colour = np.array(case["meta"]["foreground_colour"])
    np.testing.assert_allclose(case["image"][fg], np.broadcast_to(colour, case["image"][fg].shape), atol=2e-3)
    bg = case["image"][cov == 0.0]
    assert np.linalg.norm(bg - colour, axis=1).min() > 0.3


def test_camera_json_reproduces_the_thin_lens(case):
    meta = case["meta"]
    for k, d in rc.FOCUS.items():
        cam = case["camera"][k]
        assert cam == rc.camera(d)
        assert cam == dc.ThinLens(**meta["focus"][k]["thin_lens"])
        # the blur Mitsuba's lens gives: aperture * (W/2) / tan(fov/2) * (1/D - 1/Z)
        scale = meta["aperture_radius"] * 0.5 * meta["size"][0] / math.tan(math.radians(meta["fov_deg"]) / 2)
        for z, key in ((meta["z_fg"], "coc_fg"), (meta["z_bg"], "coc_bg")):
            assert cam.coc(z) == pytest.approx(scale * (1 / d - 1 / z), rel=1e-12)
            assert cam.coc(z) == pytest.approx(meta["focus"][k][key], rel=1e-12)
    assert case["camera"]["fg"].coc(rc.Z_BG) == pytest.approx(10.0)
    assert case["camera"]["bg"].coc(rc.Z_FG) == pytest.approx(-10.0)


def test_background_far_from_edges_matches_the_truth(case):
    cam = case["camera"][FOCUS]
    scene = dc.Scene.from_depth(case["image"], case["depth"], camera=cam)
    out = np.asarray(dc.render(scene, model="auto"), np.float64)[..., :3]
    band, away = bench.regions(case["depth"])
    assert away.sum() > 0.2 * away.size
    got = bench.psnr(out[away], case["truth"][FOCUS][away])
    assert got >= AWAY_DB - MARGIN_DB, got
