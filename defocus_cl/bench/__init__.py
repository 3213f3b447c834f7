"""Speed against error: every model, every aperture, both backends, one run.

``defocus-cl bench`` (or ``python benchmarks/speed_vs_error.py``) renders a
fixed scene suite built from photographs that ship with scikit-image (no
downloads) in every focus case of the thesis, with every model, aperture and
backend, and reports for each result its time *and* its error against the
converged ray model:

* scenes: the thesis' step edges (eqs. 2.8 and 2.15), a real silhouette over
  a textured photograph, 3- and 5-layer scenes of real silhouettes, and an
  HDR scene (stars of the Hubble deep field boosted to values far above 1
  behind an occluder edge);
* focus cases: ``d_o = d_f``, ``d_f < d_o < d_b``, ``d_o = d_b``,
  ``d_o < d_f``, ``d_o > d_b`` (front plane at 1.5 m, back plane at 4 m);
* models: ``convolve`` of the flattened image (the naive baseline), ``mcb``,
  ``coombs`` with zero and EPC borders, ``rpb`` at several sample counts,
  ``auto``; plus the peer baseline a user would write by hand: Coombs' model
  composed from ``cv2.filter2D`` and NumPy, timed in the same run;
* truth: ``rpb`` with N and 2N aperture samples; every PSNR is against 2N and
  the change when the reference goes from N to 2N is reported (converged:
  < 0.1 dB);
* time: ``time.perf_counter`` around ``render``, median of ``repeats``
  runs after one warm-up run (whose image is the one scored).  ``render``
  downloads its result, which waits for the device queue, so OpenCL times
  include all device work;
* scaling: time against resolution, blur radius and number of layers, with
  fitted exponents.

Outputs: ``BENCHMARKS.md`` (tables, machine, device, versions), PNG plots and
one comparison sheet per focus case under the output folder, and a CSV of
every measurement.  ``--quick`` runs the whole pipeline on tiny inputs in
well under a minute (for CI); its numbers are not benchmarks and it writes
to a temporary folder unless ``-o`` is given.

Needs the ``bench`` extra: ``pip install 'defocus_cl[bench]'``.
"""
from __future__ import annotations

import argparse
import dataclasses
import importlib.util
import sys
import tempfile
import time
from pathlib import Path

from ..backends.registry import available_backends
from . import report, suite
from .suite import CASES, FULL, QUICK, Config, build_suite

__all__ = ["main", "run", "add_arguments", "Config", "FULL", "QUICK", "CASES", "build_suite",
           "missing_dependencies", "INSTALL_HINT"]

REQUIRED = ("skimage", "cv2", "matplotlib", "scipy")
INSTALL_HINT = "pip install 'defocus_cl[bench]'"

def missing_dependencies() -> list[str]:
    """Modules of the ``bench`` extra that are not installed."""
    return [m for m in REQUIRED if importlib.util.find_spec(m) is None]

# ---------------------------------------------------------------------------
# main
# ---------------------------------------------------------------------------
def parse_args(argv=None):
    p = argparse.ArgumentParser(prog="defocus-cl bench", description=__doc__.split("\n")[0])
    add_arguments(p)
    return p.parse_args(argv)


def add_arguments(p):
    p.add_argument("--quick", action="store_true",
                   help="tiny inputs, one timed run each (CI; < 1 min); writes to a temporary folder unless -o")
    p.add_argument("-o", "--output-dir", type=Path, default=None,
                   help="plots, sheets and CSVs (default: benchmarks/results; --quick: a new temporary folder)")
    p.add_argument("--doc", type=Path, default=None,
                   help="the report (default: BENCHMARKS.md; with -o or --quick: OUTPUT_DIR/BENCHMARKS.md)")
    p.add_argument("--size", type=int, default=None, help="scene suite size in pixels (default 192; quick 48)")
    p.add_argument("--ref-samples", type=int, default=None, help="truth: rpb with N and 2N samples (default 4096)")
    p.add_argument("--repeats", type=int, default=None, help="timed runs after the warm-up (default 3)")
    p.add_argument("--backends", default=None, help="comma-separated subset of numpy,opencl (default: both)")
    p.add_argument("--no-scaling", action="store_true", help="skip the scaling runs")
    return p


def command_line(args) -> str:
    """The options of this run, as one would type them."""
    parts = ["defocus-cl bench"]
    if args.quick:
        parts.append("--quick")
    for flag, name in (("-o", "output_dir"), ("--doc", "doc"), ("--size", "size"), ("--ref-samples", "ref_samples"),
                       ("--repeats", "repeats"), ("--backends", "backends")):
        v = getattr(args, name, None)
        if v is not None:
            parts.append(f"{flag} {v}")
    if args.no_scaling:
        parts.append("--no-scaling")
    return " ".join(parts)


def main(argv=None) -> int:
    return run(parse_args(argv))


def run(args) -> int:
    """Run the benchmark for parsed arguments (:func:`add_arguments`)."""
    missing = missing_dependencies()
    if missing:
        raise RuntimeError(f"the benchmark needs {', '.join(missing)}: {INSTALL_HINT}")
    import matplotlib
    matplotlib.use("Agg")
    cfg = QUICK if args.quick else FULL
    over = {k: v for k, v in (("size", args.size), ("ref_samples", args.ref_samples),
                              ("repeats", args.repeats)) if v is not None}
    if over:
        cfg = dataclasses.replace(cfg, **over)
    if args.output_dir is not None:
        out_dir = args.output_dir
    elif args.quick:
        out_dir = Path(tempfile.mkdtemp(prefix="defocus_bench_quick_"))
    else:
        out_dir = Path("benchmarks") / "results"
    if args.doc is not None:
        doc = args.doc
    elif args.quick or args.output_dir is not None:
        doc = out_dir / "BENCHMARKS.md"
    else:
        doc = Path("BENCHMARKS.md")
    out_dir.mkdir(parents=True, exist_ok=True)
    doc.parent.mkdir(parents=True, exist_ok=True)
    avail = available_backends()
    want = ["numpy", "opencl"] if args.backends is None else [b.strip() for b in args.backends.split(",") if b.strip()]
    for b in want:
        if b not in ("numpy", "opencl"):
            raise ValueError(f"--backends: unknown backend {b!r}; choose from numpy, opencl")
    backends = [b for b in want if b in avail]
    if not backends:
        raise RuntimeError(f"none of the backends {want} is available (available: {avail})")
    if len(backends) < len(want):
        suite.log(f"bench: backend(s) {sorted(set(want) - set(backends))} unavailable; measuring {backends}")
    ref_backend = "opencl" if "opencl" in backends else "numpy"

    t_start = time.perf_counter()
    suite.log(f"bench: {'QUICK ' if cfg.quick else ''}suite {cfg.size}^2, truth rpb {cfg.ref_samples}/"
         f"{2 * cfg.ref_samples} on {ref_backend}, backends {backends}, output {out_dir}")
    rows, refs, sheets, scenes = suite.run_suite(cfg, backends, ref_backend)
    srows = [] if args.no_scaling else suite.run_scaling(cfg, backends)
    fits = suite.scaling_fits(cfg, srows)
    bandwidth = suite.copy_bandwidth(16 * 2**20 if cfg.quick else 256 * 2**20)
    costs = suite.kernel_costs(cfg, srows, bandwidth) if srows else []

    report.write_csv(out_dir / "speed_vs_error.csv", rows)
    report.write_csv(out_dir / "references.csv", refs)
    report.write_csv(out_dir / "scaling.csv", srows)
    plots = {"pareto": report.plot_pareto(out_dir, rows, scenes, cfg.apertures[0]), "sheets": report.write_sheets(out_dir, sheets),
             "scaling": []}
    if srows:
        plots["scaling"] = [
            report.plot_scaling(out_dir, srows, fits, "resolution", "image side (px)", "scaling_resolution.png"),
            report.plot_scaling(out_dir, srows, fits, "radius", "blur radius r (px)", "scaling_radius.png"),
            report.plot_scaling(out_dir, srows, fits, "layers", "number of layers", "scaling_layers.png")]
    chk = report.checks(rows, refs)
    autopos = report.auto_position(rows)
    wall = time.perf_counter() - t_start
    headline = report.write_report(report.ReportRun(
        doc=doc, out_dir=out_dir, cfg=cfg, rows=rows, refs=refs, srows=srows, fits=fits, costs=costs,
        bandwidth=bandwidth, plots=plots, wall=wall, argv=command_line(args), backends=backends,
        ref_backend=ref_backend, suite=scenes, chk=chk, autopos=autopos))
    suite.log("\n".join(headline))
    failed = [c for c in chk if not c[5]]
    suite.log(f"bench: {len(rows)} measurements, {len(srows)} scaling points, {len(chk) - len(failed)}/{len(chk)} "
         f"claims met, {wall:.0f} s; wrote {doc} and {out_dir}")
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
