"""Tracking accuracy on rendered sequences with exact truth (DESIGN.md §7).

The renderer's body (capsules and ellipsoids on its own skeleton) is not the metaball
model. Each sequence starts with empty frames (``--empty-frames``, default 3), then the
tracker starts from simulated clicks (2 px noise) on the first person frame and tracks
every frame; the evaluator reports MPJPE, PA-MPJPE, limb-length error and coverage.
Ablations re-run the same sequences without silhouettes (points only: the paper's
Figure 1 set-up) and with the paper's algebraic point residual instead of the metric one.

Run: ``.venv/bin/python bench/bench_accuracy.py [--quick] [--ablations] [--size 320x240]
[--seed N] [--empty-frames N] [--tracker JSON] [--frame JSON] [--region JSON]
[--guided JSON] [--method auto,background,guided]``
(``--seed``: another draw of the click noise; the tracked sequences are chaotic, so a
second draw shows how much of a difference is luck; ``--tracker``, ``--frame`` and
``--region``: :class:`TrackerConfig`, :class:`FrameConfig` and :class:`StereoRegionConfig`
changes, e.g. ``'{"cost_tol": 0.01}'`` or ``'{"enabled": true}'`` for stereo only around
the previous fit; ``--guided``: :class:`GuidedSilhouetteConfig` changes; ``--method``:
the silhouette methods compared, each run on every sequence).
"""

import os

for _var in ('OMP_NUM_THREADS', 'OPENBLAS_NUM_THREADS', 'MKL_NUM_THREADS'):
    os.environ[_var] = '1'

import argparse  # noqa: E402
import json  # noqa: E402
import time  # noqa: E402
from dataclasses import replace  # noqa: E402

import numpy as np  # noqa: E402

from bodyfit_ros.driver import DriverConfig  # noqa: E402
from bodyfit_ros.synth import (  # noqa: E402
    BodyShape,
    MotionSegment,
    SequenceConfig,
    StereoRigConfig,
)
from bodyfit_ros.tools.synthetic_eval import track_rendered  # noqa: E402

BODIES = {
    'default 1.75 m': BodyShape(),
    'tall, slim 1.90 m': BodyShape(height_m=1.90, torso_width_scale=0.9, limb_width_scale=0.9),
    'short, broad 1.60 m': BodyShape(height_m=1.60, torso_width_scale=1.15,
                                     limb_width_scale=1.1),
}
MOTIONS = ('arms', 'walk_turn', 'bend_squat')


def sequences(quick: bool, width_px: int, height_px: int, empty_frames: int = 3):
    duration = 1.5 if quick else 2.5
    rig = StereoRigConfig(width_px=width_px, height_px=height_px)
    for motion in MOTIONS:
        yield (f'{motion}, default 1.75 m',
               SequenceConfig(motion=(MotionSegment(motion, duration),), fps=15,
                              empty_frames=empty_frames, rig=rig))
    for name, body in list(BODIES.items())[1:]:
        yield (f'walk_turn, {name}',
               SequenceConfig(body=body, motion=(MotionSegment('walk_turn', duration),),
                              fps=15, empty_frames=empty_frames, rig=rig))


def variants(ablations: bool, tracker_changes: dict, frame_changes: dict,
             region_changes: dict | None = None, method: str | None = None,
             guided_changes: dict | None = None):
    base = DriverConfig()
    base = replace(base, silhouettes=replace(base.silhouettes, guided=replace(
        base.silhouettes.guided, **(guided_changes or {}))))
    base = replace(base, stereo=replace(base.stereo, region=replace(base.stereo.region,
                                                                    **(region_changes or {}))))
    label = ''
    if method is not None:
        base = replace(base, silhouettes=replace(base.silhouettes, method=method))
        label = f', {method}'

    def with_tracker(config, **changes):
        tracking = config.tracking
        return replace(config, tracking=replace(tracking,
                                                tracker=replace(tracking.tracker, **changes)))

    base = with_tracker(base, **tracker_changes)
    base = replace(base, tracking=replace(base.tracking, frame=replace(base.tracking.frame,
                                                                       **frame_changes)))
    yield f'full (metric, silhouettes{label})', base
    if ablations:
        yield 'points only', with_tracker(base, use_silhouettes=False, use_coverage=False,
                                          use_inside=False)
        yield 'algebraic residual', with_tracker(base, point_kind='algebraic',
                                                 point_sigma_m=0.05)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--quick', action='store_true', help='shorter sequences')
    parser.add_argument('--ablations', action='store_true',
                        help='also points-only and algebraic-residual runs')
    parser.add_argument('--size', default='640x480',
                        help='image size WIDTHxHEIGHT of the rendered cameras (default '
                        '640x480; the focal length scales with the width)')
    parser.add_argument('--seed', type=int, default=0,
                        help='seed of the simulated click noise (default 0)')
    parser.add_argument('--empty-frames', type=int, default=3,
                        help='frames with nobody in view before the person (default 3; 0 = '
                        'the person is in view from the first frame, which is clicked)')
    parser.add_argument('--only', default='',
                        help='run only the sequences whose name contains this text')
    parser.add_argument('--tracker', default='{}',
                        help='TrackerConfig fields to change in every variant, as a JSON '
                        'object (e.g. \'{"cost_tol": 0.01}\')')
    parser.add_argument('--frame', default='{}',
                        help='FrameConfig fields to change (observations per frame), as a '
                        'JSON object (e.g. \'{"max_rays_per_camera": 200}\')')
    parser.add_argument('--region', default='{}',
                        help='StereoRegionConfig fields to change (stereo only around the '
                        'previous fit), as a JSON object (e.g. \'{"enabled": true}\')')
    parser.add_argument('--guided', default='{}',
                        help='GuidedSilhouetteConfig fields to change (the silhouettes '
                        'without an empty lead-in), as a JSON object (e.g. '
                        '\'{"near_log_odds": 2.0}\')')
    parser.add_argument('--method', default='',
                        help='comma-separated silhouette methods to compare (default: the '
                        'configured one)')
    args = parser.parse_args()
    width_px, height_px = (int(v) for v in args.size.lower().split('x'))
    tracker_changes, frame_changes = json.loads(args.tracker), json.loads(args.frame)
    region_changes = json.loads(args.region)
    guided_changes = json.loads(args.guided)
    print(f'rendered {width_px}x{height_px}, 15 fps, {args.empty_frames} empty frames, '
          f'click noise seed {args.seed}, '
          f'tracker changes {tracker_changes}, frame changes {frame_changes}, '
          f'stereo region changes {region_changes}, guided changes {guided_changes}')
    print(f'{"sequence":<34s} {"variant":<38s} {"MPJPE":>7s} {"PA-MPJPE":>9s} '
          f'{"limb %":>7s} {"cover %":>8s} {"lost":>5s} {"ms/frame":>9s} {"width":>6s}')
    methods = args.method.split(',') if args.method else [None]
    for variant, config in (v for method in methods for v in
                            variants(args.ablations, tracker_changes, frame_changes,
                                     region_changes, method, guided_changes)):
        scores = []
        for name, sequence in sequences(args.quick, width_px, height_px, args.empty_frames):
            if args.only not in name:
                continue
            started = time.perf_counter()
            run = track_rendered(sequence, config, init='clicks', seed=args.seed)
            e = run.evaluation
            lost = sum(s in ('lost', 'reinitialized') for s in run.states)
            # Mean width coefficient (1 = the default body): Figure 1's inflation.
            widths = float(np.mean(run.shape[:run.shape.size // 2])) if run.shape is not None \
                else float('nan')
            scores.append((e.mpjpe_mm, e.pa_mpjpe_mm, e.limb_length_error_pct,
                           e.coverage_pct))
            print(f'{name:<34s} {variant:<38s} {e.mpjpe_mm:7.1f} {e.pa_mpjpe_mm:9.1f} '
                  f'{e.limb_length_error_pct:7.1f} {e.coverage_pct:8.1f} {lost:5d} '
                  f'{1e3 * np.median(run.frame_times_s):9.0f} {widths:6.2f}'
                  f'   ({time.perf_counter() - started:.0f} s)', flush=True)
        mean = np.mean(scores, axis=0)
        print(f'{"mean":<34s} {variant:<38s} {mean[0]:7.1f} {mean[1]:9.1f} {mean[2]:7.1f} '
              f'{mean[3]:8.1f}', flush=True)


if __name__ == '__main__':
    main()
