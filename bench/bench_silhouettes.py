"""Silhouettes without an empty scene (issue 13): IoU against the true masks, and MPJPE.

Every preset of :mod:`bodyfit_ros.synth.presets` (plain room, cluttered wall, clothes like
the wall, a person standing still for 2 s) is rendered without an empty lead-in and with
one (``--lead-in`` frames), tracked by the one-process driver from simulated clicks
(2 px noise) on the first person frame, and scored: per camera the silhouette IoU with the
renderer's true mask, min and mean over the person frames after the fifth, and the
tracking MPJPE. ``--method`` compares silhouette methods (``guided``, the default, and
``background``, the colour model of an empty scene).

Run: ``PYTHONPATH=. .venv/bin/python bench/bench_silhouettes.py [--size 320x240]
[--method guided,background] [--only NAME] [--lead-in 5] [--duration 2.0] [--guided JSON]
[--frame JSON] [--stand-in]`` (``--guided``, ``--frame``: :class:`GuidedSilhouetteConfig`
and :class:`FrameConfig` changes; ``--stand-in``: the silhouette stage alone, the previous
frame's true masks shifted by up to 2 px and dilated or eroded by 1 px standing in for the
fit, no tracker)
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
from bodyfit_ros.driver.stages import GuidedSilhouetteStage, StereoStage  # noqa: E402
from bodyfit_ros.synth import StereoRenderer  # noqa: E402
from bodyfit_ros.synth.presets import PRESET_NAMES, silhouette_preset  # noqa: E402
from bodyfit_ros.synth.stand_in import model_mask_stand_in  # noqa: E402
from bodyfit_ros.tools.synthetic_eval import track_rendered  # noqa: E402
from bodyfit_ros.vision.camera import StereoCameraModel  # noqa: E402
from bodyfit_ros.vision.silhouette import iou  # noqa: E402

#: Frames after the first person frame left out of the IoU (the silhouettes settle).
SETTLE_FRAMES = 5


def stand_in_ious(sequence, config: DriverConfig) -> dict:
    """Per-frame IoU of the guided silhouettes fed the model stand-in (person frames)."""
    renderer = StereoRenderer(sequence)
    stereo_model = StereoCameraModel(*renderer.calibration)
    stage = GuidedSilhouetteStage(stereo_model, config.silhouettes)
    stereo = StereoStage(config.stereo)
    ious = {'left': [], 'right': []}
    for index in range(sequence.frame_count):
        frame = renderer.render_frame(index)
        disparity = stereo.process(stereo_model, frame.left_raw, frame.right_raw).disparity
        masks, _ = stage.masks(frame.left_raw, frame.right_raw, disparity, frame.stamp_ns)
        if frame.keypoints is None:
            continue
        ious['left'].append(iou(masks.left, frame.left_mask))
        ious['right'].append(iou(masks.right, frame.right_mask))
        stage.set_model_masks(frame.stamp_ns, model_mask_stand_in(frame.left_mask, index),
                              model_mask_stand_in(frame.right_mask, index + 100))
    return ious


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--size', default='320x240', help='WIDTHxHEIGHT (default 320x240)')
    parser.add_argument('--method', default='guided',
                        help='comma-separated silhouette methods (default guided)')
    parser.add_argument('--only', default='', help='comma-separated preset names')
    parser.add_argument('--lead-in', type=int, default=5,
                        help='empty frames of the "with lead-in" runs (default 5)')
    parser.add_argument('--duration', type=float, default=2.0,
                        help='motion after the lead-in, seconds (default 2.0)')
    parser.add_argument('--guided', default='{}',
                        help='GuidedSilhouetteConfig changes, JSON (e.g. \'{"near_log_odds": '
                        '1.0}\')')
    parser.add_argument('--frame', default='{}',
                        help='FrameConfig changes, JSON (e.g. \'{"doubtful_outline_px": 3}\')')
    parser.add_argument('--stand-in', action='store_true',
                        help='the silhouette stage alone with a model stand-in (no tracker)')
    parser.add_argument('--no-lead-in-only', action='store_true',
                        help='skip the runs with an empty lead-in')
    args = parser.parse_args()
    width_px, height_px = (int(v) for v in args.size.lower().split('x'))
    names = [n for n in PRESET_NAMES if not args.only or n in args.only.split(',')]
    guided_changes, frame_changes = json.loads(args.guided), json.loads(args.frame)
    print(f'rendered {width_px}x{height_px}, 15 fps, clicks with 2 px noise; IoU over the '
          f'person frames after the {SETTLE_FRAMES}th; guided changes {guided_changes}, '
          f'frame changes {frame_changes}')
    print(f'{"sequence":<12s} {"method":<11s} {"lead-in":>7s} {"IoU L min":>9s} '
          f'{"mean":>6s} {"IoU R min":>9s} {"mean":>6s} {"model %":>7s} {"MPJPE":>7s} '
          f'{"cover %":>7s} {"ms/frame":>8s}')
    for method in args.method.split(','):
        base = DriverConfig()
        silhouettes = replace(base.silhouettes, method=method,
                              guided=replace(base.silhouettes.guided, **guided_changes))
        tracking = replace(base.tracking, frame=replace(base.tracking.frame, **frame_changes))
        config = replace(base, silhouettes=silhouettes, tracking=tracking)
        for name in names:
            mpjpe = {}
            lead_ins = (0,) if args.no_lead_in_only else (0, args.lead_in)
            for lead_in in lead_ins:
                sequence = silhouette_preset(name, width_px, height_px, lead_in,
                                             args.duration)
                started = time.perf_counter()
                if args.stand_in:
                    scored = {s: np.array(v[SETTLE_FRAMES:]) for s, v in
                              stand_in_ious(sequence, config).items()}
                    print(f'{name:<12s} {method:<11s} {lead_in:7d} '
                          f'{scored["left"].min():9.3f} {scored["left"].mean():6.3f} '
                          f'{scored["right"].min():9.3f} {scored["right"].mean():6.3f}'
                          f'   (stand-in, {time.perf_counter() - started:.0f} s)', flush=True)
                    continue
                run = track_rendered(sequence, config, init='clicks')
                e = run.evaluation
                mpjpe[lead_in] = e.mpjpe_mm
                scored = {s: np.array(v[SETTLE_FRAMES:]) for s, v in
                          run.silhouette_iou.items()}
                used = 100.0 * np.mean(run.model_mask_used[SETTLE_FRAMES:])
                print(f'{name:<12s} {method:<11s} {lead_in:7d} {scored["left"].min():9.3f} '
                      f'{scored["left"].mean():6.3f} {scored["right"].min():9.3f} '
                      f'{scored["right"].mean():6.3f} {used:7.0f} {e.mpjpe_mm:7.1f} '
                      f'{e.coverage_pct:7.1f} {1e3 * np.median(run.frame_times_s):8.0f}'
                      f'   ({time.perf_counter() - started:.0f} s)', flush=True)
            if len(mpjpe) == 2:
                print(f'{name:<12s} {method:<11s} MPJPE without - with lead-in: '
                      f'{mpjpe[0] - mpjpe[args.lead_in]:+.1f} mm', flush=True)


if __name__ == '__main__':
    main()
