"""Stereo node frame rate vs a bare OpenCV call, and silhouette cost per frame.

Run: .venv/bin/python bench/bench_stereo.py [--seconds 6] [--sizes 320x240,640x480]

For each size, on the same ray-cast images (textured person in front of a textured wall,
distorted raw cameras), in the same run:

- bare: what a user writes with OpenCV alone — remap both raw images, grey, SGBM compute;
- core: ``StereoProcessor.process`` + the points2 and disparity messages (the node's work
  without DDS);
- node: ``stereo_node`` in its own process fed pairs faster than it can match (latest wins),
  rate of points2 received;
- silhouettes: colour background test + clean-up, and the disparity path, per frame.
"""

import argparse
import os
import sys
import time
from pathlib import Path

import cv2
import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(REPO / 'test' / 'ros'))

from bodyfit_ros.vision import silhouette as sil  # noqa: E402
from bodyfit_ros.vision.camera import StereoCameraModel  # noqa: E402
from bodyfit_ros.vision.disparity_silhouette import DisparitySilhouette  # noqa: E402
from bodyfit_ros.vision.scenes import make_rig, render_pair, render_view  # noqa: E402
from bodyfit_ros.vision.stereo import StereoConfig, StereoProcessor, create_matcher  # noqa: E402


def rate(fn, seconds: float, cpu: list | None = None) -> float:
    """Calls per second of ``fn``; appends the CPU ms per call (all threads) to ``cpu``."""
    fn()
    n, t0, c0 = 0, time.perf_counter(), time.process_time()
    while time.perf_counter() - t0 < seconds:
        fn()
        n += 1
    if cpu is not None:
        cpu.append(1000 * (time.process_time() - c0) / n)
    return n / (time.perf_counter() - t0)


def process_cpu_s(pid: int) -> float:
    """User + system CPU seconds of a process (all its threads), from /proc."""
    fields = Path(f'/proc/{pid}/stat').read_text().rsplit(')', 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf('SC_CLK_TCK')


def bench_size(width, height, seconds, with_node=True, sgbm_mode='sgbm_3way'):
    rig = StereoCameraModel(*make_rig(width, height, distortion=(-0.06, 0.015, 0, 0, 0),
                                      rotate_rad=0.01))
    scene = render_pair(rig, noise_sigma=2.0)
    left, right = scene['left'], scene['right']
    config = StereoConfig(sgbm_mode=sgbm_mode)
    matcher = create_matcher(config)
    lm1, lm2 = rig.left.rectify_maps()
    rm1, rm2 = rig.right.rectify_maps()

    def bare():
        lr = cv2.remap(left, lm1, lm2, cv2.INTER_LINEAR)
        rr = cv2.remap(right, rm1, rm2, cv2.INTER_LINEAR)
        matcher.compute(cv2.cvtColor(lr, cv2.COLOR_RGB2GRAY), cv2.cvtColor(rr, cv2.COLOR_RGB2GRAY))

    from bodyfit_ros.ros import conversions as conv

    proc = StereoProcessor(config)

    def core():
        r = proc.process(rig, left, right)
        conv.disparity_to_msg(r.disparity, rig.f_px, rig.baseline_m, r.min_disparity,
                              r.max_disparity, r.delta_d, r.valid_window, stamp=1, frame_id='l')
        conv.points_to_pointcloud2(r.points, r.left_rect, stamp=1, frame_id='l',
                                   valid=r.valid)

    out = {'size': f'{width}x{height}'}
    if with_node:
        out.update(alternating_rates(rig, left, right, seconds, bare, core, config))
    else:
        out.update(bare_hz=rate(bare, seconds), core_hz=rate(core, seconds))

    # silhouettes
    empties = [render_view(rig.left, [], noise_sigma=2.0, seed=s)[0] for s in range(3)]
    model = sil.ColorBackground.from_frames(empties)
    mask_truth = scene['left_mask']
    t0 = time.perf_counter()
    reps = 0
    while time.perf_counter() - t0 < seconds / 2:
        mask = sil.clean_mask(model.foreground(left))
        reps += 1
    out['sil_color_ms'] = 1000 * (time.perf_counter() - t0) / reps
    out['sil_color_iou'] = sil.iou(mask, mask_truth)
    result = proc.process(rig, left, right)
    empty_right = render_view(rig.right, [], seed=9)[0]
    dsil = DisparitySilhouette(rig)
    dsil.learn(proc.process(rig, empties[0], empty_right).disparity, empties[0], empty_right)
    for key, images in (('sil_disparity_ms', (left, right)), ('sil_disparity_coarse_ms', ())):
        t0 = time.perf_counter()
        reps = 0
        while time.perf_counter() - t0 < seconds / 4:
            dsil.masks(result.disparity, *images)
            reps += 1
        out[key] = 1000 * (time.perf_counter() - t0) / reps
    out['sil_disparity_iou'] = sil.iou(dsil.masks(result.disparity, left, right)[0], mask_truth)
    return out


def alternating_rates(rig, left, right, seconds, bare, core, config, rounds=3):
    """Bare, core and node rates in alternating windows, medians over the rounds.

    The load of a shared machine drifts; alternating cancels the drift. The node keeps
    running between windows.
    """
    from nodes_util import NodeProcess, TestNode, wait_until
    from rclpy.serialization import serialize_message
    from sensor_msgs.msg import CameraInfo, Image, PointCloud2

    from bodyfit_ros.ros import conversions as conv

    os.environ.setdefault('ROS_DOMAIN_ID', str(150 + os.getpid() % 50))
    os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    window = seconds / rounds
    rates = {'bare_hz': [], 'core_hz': [], 'node_hz': [], 'bare_cpu_ms': [],
             'core_cpu_ms': [], 'node_cpu_ms': []}
    mode = ('sgbm', 'hh', 'sgbm_3way', 'hh4').index(config.sgbm_mode)
    with NodeProcess('stereo_node', ['-r', '__ns:=/bench', '-p', f'sgbm_mode:={mode}']) \
            as proc, TestNode('bench') as t:
        pubs = {k: t.publisher(Image if 'image' in k else CameraInfo, f'/bench/{k}')
                for k in ('left/image_raw', 'right/image_raw', 'left/camera_info',
                          'right/camera_info')}
        clouds = t.collect(PointCloud2, '/bench/points2')
        assert t.wait_for_subscribers(pubs.values()), proc.output()
        assert wait_until(lambda: t.node.count_publishers('/bench/points2'), 20)
        infos = [conv.calibration_to_camera_info(c) for c in (rig.left.calibration,
                                                              rig.right.calibration)]
        lmsg = conv.numpy_to_image(left, 'rgb8', frame_id='left')
        rmsg = conv.numpy_to_image(right, 'rgb8', frame_id='right')
        counter = [0]

        def publish():
            # serialized once per frame: the publisher's own cost stays small
            k = counter[0] = counter[0] + 1
            stamp = conv.ns_to_stamp(1_700_000_000_000_000_000 + k * 1_000_000)
            for msg in infos:
                msg.header.stamp = stamp
            lmsg.header.stamp = rmsg.header.stamp = stamp
            if k % 10 == 1:
                pubs['left/camera_info'].publish(infos[0])
                pubs['right/camera_info'].publish(infos[1])
            pubs['left/image_raw'].publish(serialize_message(lmsg))
            pubs['right/image_raw'].publish(serialize_message(rmsg))

        def feed(duration, period):
            t0 = time.monotonic()
            while time.monotonic() - t0 < duration:
                publish()
                time.sleep(period)

        feed(1.0, 0.05)  # warm up
        for _ in range(rounds):
            rates['bare_hz'].append(rate(bare, window, rates['bare_cpu_ms']))
            rates['core_hz'].append(rate(core, window, rates['core_cpu_ms']))
            period = 1.0 / (1.1 * rates['bare_hz'][-1])  # a little faster than bare
            feed(0.5, period)
            start, t0 = len(clouds), time.monotonic()
            c0 = process_cpu_s(proc.process.pid)
            feed(window, period)
            time.sleep(0.5 * period)
            served = len(clouds) - start
            rates['node_hz'].append(served / (time.monotonic() - t0))
            rates['node_cpu_ms'].append(
                1000 * (process_cpu_s(proc.process.pid) - c0) / max(1, served))
    return {k: float(np.median(v)) for k, v in rates.items()}


def lit_wall(image, gain=60):
    """The image with its left quarter brighter by ``gain`` (a light switched on)."""
    out = image.astype(np.int16)
    out[:, :image.shape[1] // 4] += gain
    return np.clip(out, 0, 255).astype(np.uint8)


def synthetic_figures(width, height, frames=70, step=3):
    """Depth error and silhouette IoU on a rendered sequence (bodyfit_ros.synth)."""
    from bodyfit_ros.synth import SequenceConfig, StereoRigConfig, render_sequence

    seq = render_sequence(SequenceConfig(
        empty_frames=4, max_frames=frames,
        rig=StereoRigConfig(width_px=width, height_px=height)))
    rig = StereoCameraModel(*seq.calibration)
    proc = StereoProcessor(StereoConfig())
    empties = [f for f in seq.frames if f.keypoints is None]
    people = [f for f in seq.frames if f.keypoints is not None][::step]
    abs_err, signed, density = [], [], []
    bare = sil.DisparityForeground(rig.f_px * rig.baseline_m)
    disparity_model = DisparitySilhouette(rig)
    for f in empties:
        d = proc.process(rig, f.left_raw, f.right_raw).disparity
        bare.learn(d)
        disparity_model.learn(d, f.left_raw, f.right_raw)
    kinds = ('learned', 'given', 'median', 'disparity', 'disparity coarse', 'disparity bare',
             'learned, lit wall', 'disparity, lit wall')
    ious = {k: {'left': [], 'right': []} for k in kinds}
    models = {
        'learned': {s: sil.ColorBackground.from_frames([getattr(f, f'{s}_raw') for f in empties])
                    for s in ('left', 'right')},
        'given': {s: sil.ColorBackground.from_image(getattr(seq, f'{s}_background'))
                  for s in ('left', 'right')},
        'median': {s: sil.ColorBackground.from_image(sil.median_background(
            [getattr(f, f'{s}_raw') for f in seq.frames])) for s in ('left', 'right')},
    }
    for f in people:
        result = proc.process(rig, f.left_raw, f.right_raw)
        truth = rig.left.rectify(f.left_depth.astype(np.float32), cv2.INTER_NEAREST)
        z = result.points[..., 2]
        on = np.isfinite(truth)
        ok = on & np.isfinite(z)
        abs_err.append(np.median(np.abs(z[ok] - truth[ok])))
        signed.append(np.median(z[ok] - truth[ok]))
        density.append(ok.sum() / on.sum())
        for kind, per_side in models.items():
            for side, model in per_side.items():
                mask = sil.clean_mask(model.foreground(getattr(f, f'{side}_raw')))
                ious[kind][side].append(sil.iou(mask, getattr(f, f'{side}_mask')))
        # strategy (b): refined with the raw images, coarse (no images), the bare margin test
        m = sil.clean_mask(bare.foreground(result.disparity))
        masks = {
            'disparity': disparity_model.masks(result.disparity, f.left_raw, f.right_raw),
            'disparity coarse': disparity_model.masks(result.disparity),
            'disparity bare': (
                rig.left.unrectify(m.astype(np.uint8)).astype(bool),
                rig.right.unrectify(sil.clean_mask(sil.warp_left_to_right(
                    m, result.disparity, rig.delta_cx)).astype(np.uint8)).astype(bool))}
        # a lamp lights the left quarter of the wall after the empty frames (both cameras)
        lit = [lit_wall(getattr(f, f'{s}_raw')) for s in ('left', 'right')]
        lit_disparity = proc.process(rig, *lit).disparity
        masks['learned, lit wall'] = [sil.clean_mask(models['learned'][s].foreground(image))
                                      for s, image in zip(('left', 'right'), lit, strict=True)]
        masks['disparity, lit wall'] = disparity_model.masks(lit_disparity, *lit)
        for kind, (left, right) in masks.items():
            ious[kind]['left'].append(sil.iou(left, f.left_mask))
            ious[kind]['right'].append(sil.iou(right, f.right_mask))
    print(f'synthetic {width}x{height} ({len(people)} person frames of {len(seq.frames)}, '
          f'f = {rig.f_px:.0f} px, B = {rig.baseline_m} m): person depth error median '
          f'{np.median(abs_err) * 1000:.0f} mm (signed {np.median(signed) * 1000:+.0f} mm), '
          f'density on the person {np.median(density):.3f}')
    for kind, per_side in ious.items():
        print(f'  silhouette IoU {kind:19s}: ' + ', '.join(
            f'{side} min {min(v):.3f} mean {np.mean(v):.3f}' for side, v in per_side.items()))


def middlebury_figures():
    """bad-2.0 and density on scikit-image's Middlebury pair: core vs a bare OpenCV call."""
    from skimage import data

    from bodyfit_ros.vision.calibration import CameraCalibration
    from bodyfit_ros.vision.stereo import bad_pixel_rate

    left, right, truth = data.stereo_motorcycle()
    h, w = truth.shape
    K = np.array([[3979.911, 0, w / 2], [0, 3979.911, h / 2], [0, 0, 1.0]])
    P_right = np.hstack([K, [[-3979.911 * 0.193], [0], [0]]])
    rig = StereoCameraModel(CameraCalibration(w, h, K, np.zeros(5)),
                            CameraCalibration(w, h, K, np.zeros(5), P=P_right))
    for config in (StereoConfig(), StereoConfig(sgbm_mode='sgbm'),
                   StereoConfig(block_size=7, sgbm_mode='hh'),
                   StereoConfig(algorithm='bm', block_size=15)):
        ours = bad_pixel_rate(StereoProcessor(config).process(rig, left, right).disparity,
                              truth)
        raw = create_matcher(config).compute(cv2.cvtColor(left, cv2.COLOR_RGB2GRAY),
                                             cv2.cvtColor(right, cv2.COLOR_RGB2GRAY))
        bare = raw.astype(np.float32) / 16
        bare[raw < config.min_disparity * 16] = np.nan
        theirs = bad_pixel_rate(bare, truth)
        mode = f' mode {config.sgbm_mode}' if config.algorithm == 'sgbm' else ''
        print(f'middlebury motorcycle {config.algorithm} block {config.block_size}{mode}: '
              f'core bad-2.0 {100 * ours[0]:.2f} %, density '
              f'{100 * ours[1]:.2f} %; bare OpenCV bad-2.0 {100 * theirs[0]:.2f} %, density '
              f'{100 * theirs[1]:.2f} %; equal: {ours == theirs}')


def main():
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--seconds', type=float, default=6.0)
    parser.add_argument('--sizes', default='320x240,640x480')
    parser.add_argument('--no-node', action='store_true')
    parser.add_argument('--sgbm-mode', default='sgbm_3way',
                        choices=('sgbm', 'hh', 'sgbm_3way', 'hh4'))
    parser.add_argument('--step', type=int, default=3,
                        help='--synthetic: every n-th person frame of the rendered sequence')
    parser.add_argument('--synthetic', action='store_true',
                        help='only the quality figures: Middlebury, rendered depth error and IoU')
    args = parser.parse_args()
    if args.synthetic:
        middlebury_figures()
        for size in args.sizes.split(','):
            synthetic_figures(*(int(v) for v in size.split('x')), step=args.step)
        return
    print(f'cv2 threads {cv2.getNumThreads()}, cpus {os.cpu_count()}, load average '
          f'{os.getloadavg()[0]:.2f}, SGBM mode {args.sgbm_mode}')
    for size in args.sizes.split(','):
        w, h = (int(v) for v in size.split('x'))
        r = bench_size(w, h, args.seconds, not args.no_node, args.sgbm_mode)
        line = (f"{r['size']}: bare OpenCV {r['bare_hz']:.1f} Hz, core {r['core_hz']:.1f} Hz "
                f"({r['core_hz'] / r['bare_hz']:.2f} x bare)")
        if 'node_hz' in r:
            line += f", node {r['node_hz']:.1f} Hz ({r['node_hz'] / r['bare_hz']:.2f} x bare)"
            line += (f"; CPU per frame: bare {r['bare_cpu_ms']:.1f} ms, core "
                     f"{r['core_cpu_ms']:.1f} ms, node process {r['node_cpu_ms']:.1f} ms")
        line += (f"; silhouette colour {r['sil_color_ms']:.2f} ms/frame (IoU "
                 f"{r['sil_color_iou']:.3f}), disparity (both cameras) "
                 f"{r['sil_disparity_ms']:.2f} ms/frame (IoU {r['sil_disparity_iou']:.3f}), "
                 f"coarse only {r['sil_disparity_coarse_ms']:.2f} ms/frame")
        print(line, flush=True)


if __name__ == '__main__':
    main()
