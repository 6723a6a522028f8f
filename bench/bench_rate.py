"""``track_bag`` per frame against a bare ``cv2.StereoSGBM`` call on the same pairs.

Run: ``PYTHONPATH=. .venv/bin/python bench/bench_rate.py [--sizes 480x360,640x480]
[--frames 30] [--variants full,region] [--tracker JSON]``

For each size, in the same run: renders the demo motion (``make_demo_bag``, default
motion, that size, 10 fps) into a temporary bag, then

- **bare**: what a user writes with OpenCV alone on the same pairs: the stereo stage's
  own matcher (``cv2.StereoSGBM`` with the same parameters) on the rectified grey
  images, timed alone (``compute``) and with the rectification and grey conversion
  (``remap+grey+compute``), before and after the tracking runs (their medians pooled, so
  a change of the machine's load in between shows as spread, not as a ratio);
- **track_bag**: the tool's own loop (:func:`bodyfit_ros.tools.bag_track.track_bag_pairs`,
  everything per pair: stereo, sub-pixel refinement, silhouettes, observations, fit, the
  tool's wall time per pair as in ``track.csv``), from the bag's clicks, for each variant:
  ``full`` (the defaults) and ``region`` (``stereo_node region.enabled: true``: stereo
  only around the previous fit's projection);

and prints per variant the median and 95th percentile per tracked pair, the ratio of the
medians to the bare call's, and the accuracy against the bag's truth (MPJPE, PA-MPJPE).
Process CPU time is printed beside wall time (on a loaded machine wall time includes
waiting for a core). Timing on a shared machine is inflated: compare ratios of one run.
"""

from bodyfit_ros.threads import use_one_blas_thread

use_one_blas_thread()   # before numpy is imported, as the tools do

import argparse  # noqa: E402
import json  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import cv2  # noqa: E402
import numpy as np  # noqa: E402

from bodyfit_ros.driver import DriverConfig  # noqa: E402
from bodyfit_ros.tools import make_demo_bag  # noqa: E402
from bodyfit_ros.tools.bag_track import track_bag_pairs  # noqa: E402
from bodyfit_ros.tools.bagio import StereoTopics, open_bag  # noqa: E402
from bodyfit_ros.tools.evaluate import (  # noqa: E402
    evaluate_keypoints,
    read_keypoints_csv,
    read_shape_yaml,
)
from bodyfit_ros.tools.track_bag import build_parser  # noqa: E402
from bodyfit_ros.vision.camera import StereoCameraModel  # noqa: E402
from bodyfit_ros.vision.stereo import create_matcher  # noqa: E402

VARIANTS = {
    'full': {},
    'region': {'region.enabled': True},
}


def _params_file(directory: Path, stereo: dict, tracker: dict) -> Path | None:
    """A params file with these stereo_node and tracker_node values (None: defaults)."""
    if not stereo and not tracker:
        return None
    lines = []
    for node, values in (('stereo_node', stereo), ('tracker_node', tracker)):
        # track_bag wants a tracker_node section (it may be empty).
        lines += [f'/**/{node}:', '  ros__parameters:' + ('' if values else ' {}')]
        lines += [f'    {k}: {json.dumps(v)}' for k, v in values.items()]
    path = directory / f'params_{len(list(directory.glob("params_*")))}.yaml'
    path.write_text('\n'.join(lines) + '\n')
    return path


def _pairs(bag: Path):
    """The bag's stereo pairs (images and camera infos), in order."""
    with open_bag(bag) as reader:
        return list(reader.stereo_pairs(StereoTopics.under('/stereo'), 5_000_000, 0, None))


def _bare(pairs, config) -> dict:
    """Median wall and CPU ms per pair of the bare OpenCV calls."""
    first = pairs[0]
    stereo = StereoCameraModel(first.left_info, first.right_info)
    matcher = create_matcher(config)
    lm1, lm2 = stereo.left.rectify_maps()
    rm1, rm2 = stereo.right.rectify_maps()
    grey = []
    full_ms, full_cpu, compute_ms, compute_cpu = [], [], [], []
    for pair in pairs:
        t0, c0 = time.perf_counter(), time.process_time()
        lr = cv2.remap(pair.left, lm1, lm2, cv2.INTER_LINEAR)
        rr = cv2.remap(pair.right, rm1, rm2, cv2.INTER_LINEAR)
        gl, gr = cv2.cvtColor(lr, cv2.COLOR_RGB2GRAY), cv2.cvtColor(rr, cv2.COLOR_RGB2GRAY)
        matcher.compute(gl, gr)
        full_ms.append(1e3 * (time.perf_counter() - t0))
        full_cpu.append(1e3 * (time.process_time() - c0))
        grey.append((gl, gr))
    for gl, gr in grey:
        t0, c0 = time.perf_counter(), time.process_time()
        matcher.compute(gl, gr)
        compute_ms.append(1e3 * (time.perf_counter() - t0))
        compute_cpu.append(1e3 * (time.process_time() - c0))
    return {'compute': compute_ms, 'compute_cpu': compute_cpu,
            'remap+grey+compute': full_ms, 'remap+grey+compute_cpu': full_cpu}


def _track(bag: Path, directory: Path, params: Path | None, truth, shape):
    """track_bag's loop on the bag: wall ms per pair, CPU s of the loop, evaluation."""
    argv = [str(bag), '--init-clicks', str(bag / 'clicks.yaml'), '--output',
            str(directory / 'unused')]
    if params is not None:
        argv += ['--params-file', str(params)]
    args = build_parser().parse_args(argv)
    c0 = time.process_time()
    track = track_bag_pairs(args, progress=None)
    cpu_s = time.process_time() - c0
    tracked = [r.elapsed_ms for r in track.records if r.result.estimate is not None]
    evaluation = evaluate_keypoints(truth, track.keypoint_table('bench_rate'),
                                    segment_truth=shape)
    cpu_per_pair = 1e3 * cpu_s / len(track.records)
    return tracked, cpu_per_pair, evaluation, track.driver.config


def bench_size(width: int, height: int, frames: int, variants, tracker: dict, workdir: Path):
    """Print one size's table."""
    bag = workdir / f'demo_{width}x{height}'
    if not bag.exists():
        code = make_demo_bag._main(['--output', str(bag), '--width', str(width),
                                    '--height', str(height), '--max-frames', str(frames)])
        if code:
            sys.exit(f'make_demo_bag failed ({code})')
    truth = read_keypoints_csv(bag / 'truth.csv')
    shape = read_shape_yaml(bag / 'shape.yaml')
    pairs = _pairs(bag)
    matcher_config = DriverConfig().stereo.matcher
    before = _bare(pairs, matcher_config)
    runs = {}
    for name in variants:
        params = _params_file(workdir, VARIANTS[name], tracker)
        runs[name] = _track(bag, workdir, params, truth, shape)
    after = _bare(pairs, matcher_config)
    bare = {k: float(np.median(before[k] + after[k])) for k in before}
    spread = {k: (float(np.median(before[k])), float(np.median(after[k]))) for k in before}
    print(f'\n{width}x{height}: {len(pairs)} pairs; bare SGBM compute {bare["compute"]:.1f} ms '
          f'wall (before/after {spread["compute"][0]:.1f}/{spread["compute"][1]:.1f}), '
          f'{bare["compute_cpu"]:.1f} ms CPU; remap+grey+compute '
          f'{bare["remap+grey+compute"]:.1f} ms wall, '
          f'{bare["remap+grey+compute_cpu"]:.1f} ms CPU')
    print(f'{"variant":<8s} {"frames":>6s} {"median ms":>9s} {"p95 ms":>7s} {"CPU ms":>7s} '
          f'{"x compute":>9s} {"x remap+":>9s} {"x CPU":>6s} {"MPJPE":>6s} {"PA-MPJPE":>8s}')
    for name, (tracked, cpu_ms, evaluation, _) in runs.items():
        median = float(np.median(tracked))
        print(f'{name:<8s} {len(tracked):6d} {median:9.1f} {np.percentile(tracked, 95):7.1f} '
              f'{cpu_ms:7.1f} {median / bare["compute"]:9.2f} '
              f'{median / bare["remap+grey+compute"]:9.2f} '
              f'{cpu_ms / bare["remap+grey+compute_cpu"]:6.2f} '
              f'{evaluation.mpjpe_mm:6.1f} {evaluation.pa_mpjpe_mm:8.1f}', flush=True)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--sizes', default='480x360,640x480')
    parser.add_argument('--frames', type=int, default=30,
                        help='pairs rendered per size, the 4 empty ones included (default 30)')
    parser.add_argument('--variants', default='full,region',
                        help=f'comma list of {", ".join(VARIANTS)}')
    parser.add_argument('--tracker', default='{}',
                        help='tracker_node values for every variant, as JSON (e.g. '
                        '\'{"tracker.retry_budget_s": 0.2}\')')
    parser.add_argument('--workdir', type=Path, default=None,
                        help='keep the rendered bags here (default: a temporary directory)')
    args = parser.parse_args()
    variants = [v for v in args.variants.split(',') if v]
    unknown = set(variants) - set(VARIANTS)
    if unknown:
        sys.exit(f'unknown variants: {", ".join(sorted(unknown))}')
    tracker = json.loads(args.tracker)
    with tempfile.TemporaryDirectory(prefix='bench_rate_') as tmp:
        workdir = args.workdir or Path(tmp)
        workdir.mkdir(parents=True, exist_ok=True)
        for size in args.sizes.split(','):
            width, height = (int(v) for v in size.lower().split('x'))
            bench_size(width, height, args.frames, variants, tracker, workdir)


if __name__ == '__main__':
    main()
