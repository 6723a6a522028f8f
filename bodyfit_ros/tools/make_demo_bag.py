"""make_demo_bag: render a synthetic stereo sequence into a rosbag2 bag with its truth.

Writes into OUTPUT (atomically; a failed run leaves nothing behind)::

    OUTPUT/stereo/          rosbag2 bag (metadata.yaml version 8 + stereo.mcap, indexed,
                            zstd chunks): /stereo/{left,right}/image_raw (rgb8) and
                            /stereo/{left,right}/camera_info (plumb_bob K, D, R, P)
    OUTPUT/truth.csv        frame,stamp_ns,name,x,y,z (metres, left optical frame)
    OUTPUT/shape.yaml       true segment lengths (metres) and the body proportions
    OUTPUT/clicks.yaml      noisy clicks of all 15 keypoints at the first person frame

The same arguments always give the same bytes. ``bags/demo`` is ``make_demo_bag --output
bags/demo --overwrite`` (``make demo-bag``).
"""

import argparse
import io
import sys
from pathlib import Path

import numpy as np
import yaml

from bodyfit_ros.atomic import atomic_directory
from bodyfit_ros.errors import InputError
from bodyfit_ros.keypoints import KEYPOINT_NAMES
from bodyfit_ros.synth import (
    MOTION_KINDS,
    BodyShape,
    MotionSegment,
    SceneConfig,
    SequenceConfig,
    StereoRenderer,
    StereoRigConfig,
    segment_lengths,
)
from bodyfit_ros.tools.cli import run_tool

#: Standard deviation of the simulated click noise, pixels.
CLICK_NOISE_PX = 2.0

#: The bundled demo (bags/demo): 320x240 at 10 fps, 4 empty frames, 4.4 s of mixed motion.
#: Raw rgb8 pairs with sensor noise barely compress (~0.3 MB a pair with zstd 19), so the
#: 15 MB budget of the repository allows ~48 pairs; the motions overlap ('walk_wave') to
#: keep the change from frame to frame moderate.
DEMO_MOTION = 'walk_wave:2.4,bend_squat:2.0:0.7'
DEMO_FPS = 10.0
DEMO_EMPTY_FRAMES = 4
DEMO_NOISE_SIGMA = 1.0


def truth_csv_text(rows) -> str:
    """``truth.csv`` text from ``(frame, stamp_ns, keypoints (15, 3))`` rows."""
    out = io.StringIO()
    out.write('frame,stamp_ns,name,x,y,z\n')
    for frame, stamp_ns, kp in rows:
        for name, (x, y, z) in zip(KEYPOINT_NAMES, kp, strict=True):
            out.write(f'{frame},{stamp_ns},{name},{x:.6f},{y:.6f},{z:.6f}\n')
    return out.getvalue()


def shape_yaml_text(shape: BodyShape) -> str:
    """``shape.yaml``: true segment lengths (metres) and the proportions used."""
    lengths = {k: round(v, 6) for k, v in segment_lengths(shape).items()}
    body = {k: float(v) for k, v in vars(shape).items()}
    header = ('# True body shape of the rendered person (not a metaball model).\n'
              '# segment_lengths_m: rest-pose distances between the keypoints of\n'
              '# bodyfit_ros.keypoints.SEGMENTS; all but spine are rigid over the sequence.\n')
    return header + yaml.safe_dump({'segment_lengths_m': lengths, 'body': body},
                                   sort_keys=False)


def clicks_yaml_text(renderer: StereoRenderer, frame: int, stamp_ns: int,
                     keypoints: np.ndarray, seed: int,
                     noise_px: float = CLICK_NOISE_PX) -> str:
    """``clicks.yaml``: raw-image pixels of all keypoints with Gaussian noise."""
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), 0xC11C]))
    doc = {'frame': int(frame), 'stamp_ns': int(stamp_ns)}
    for side, cam in (('left', renderer.left_camera), ('right', renderer.right_camera)):
        cal = cam.calibration
        uv = cam.project(keypoints) + rng.normal(0.0, noise_px, (len(keypoints), 2))
        uv[:, 0] = np.clip(uv[:, 0], 0.0, cal.width - 1.0)
        uv[:, 1] = np.clip(uv[:, 1], 0.0, cal.height - 1.0)
        doc[side] = {name: [round(float(u), 1), round(float(v), 1)]
                     for name, (u, v) in zip(KEYPOINT_NAMES, uv, strict=True)}
    header = (f'# Simulated clicks (Gaussian noise, sigma {noise_px} px) on the raw images of\n'
              '# stereo pair `frame` (0-based left image index), pixel coordinates [u, v].\n')
    return header + yaml.safe_dump(doc, sort_keys=False, default_flow_style=None)


def write_sequence(config: SequenceConfig, output: Path, overwrite: bool = False,
                   compress: bool = True, compression_level: int = 19,
                   progress=None) -> dict:
    """Render ``config`` and write the bag, truth, shape and clicks into ``output``.

    Returns
    -------
    dict
        ``frames``, ``person_frames``, ``first_person_frame`` and ``bag`` (path).
    """
    from bodyfit_ros.tools.bagio import BagWriter

    if config.frame_count <= config.empty_frames:
        raise InputError(f'the sequence has no frame with the person in view '
                         f'({config.frame_count} frames, {config.empty_frames} empty)')
    renderer = StereoRenderer(config)
    calibration = renderer.calibration
    rows = []
    with atomic_directory(output, overwrite=overwrite) as tmp:
        with BagWriter(tmp / 'stereo', compress=compress,
                       compression_level=compression_level) as bag:
            for index in range(config.frame_count):
                frame = renderer.render_frame(index)
                bag.write_stereo_pair(frame.stamp_ns, frame.left_raw, frame.right_raw,
                                      calibration)
                if frame.keypoints is not None:
                    rows.append((index, frame.stamp_ns, frame.keypoints))
                if progress is not None:
                    progress(index + 1, config.frame_count)
        (tmp / 'truth.csv').write_text(truth_csv_text(rows))
        (tmp / 'shape.yaml').write_text(shape_yaml_text(config.body))
        first, stamp, kp = rows[0]
        (tmp / 'clicks.yaml').write_text(clicks_yaml_text(renderer, first, stamp, kp,
                                                          config.seed))
    return {'frames': config.frame_count, 'person_frames': len(rows),
            'first_person_frame': rows[0][0], 'bag': output / 'stereo'}


def contact_sheet(config: SequenceConfig, every: int | None = None,
                  columns: int = 8) -> np.ndarray:
    """A grid of left raw images (every ``every``-th frame) with the truth keypoints.

    ``every`` defaults to about 24 tiles for the sequence.
    """
    import cv2

    renderer = StereoRenderer(config)
    every = every or max(1, config.frame_count // 24)
    tiles = []
    for index in range(0, config.frame_count, every):
        frame = renderer.render_frame(index)
        img = frame.left_raw.copy()
        if frame.keypoints is not None:
            for u, v in renderer.left_camera.project(frame.keypoints):
                cv2.circle(img, (int(round(u)), int(round(v))), 2, (0, 255, 0), -1)
        cv2.putText(img, str(index), (4, 14), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (255, 255, 255))
        tiles.append(img)
    while len(tiles) % columns:
        tiles.append(np.zeros_like(tiles[0]))
    return np.vstack([np.hstack(tiles[i:i + columns]) for i in range(0, len(tiles), columns)])


def _motion(text: str) -> tuple[MotionSegment, ...]:
    segments = []
    for item in text.split(','):
        kind, _, rest = item.strip().partition(':')
        try:
            numbers = [float(v) for v in rest.split(':')]
            if not 1 <= len(numbers) <= 2:
                raise ValueError(item)
            segments.append(MotionSegment(kind, *numbers))
        except ValueError as err:
            raise InputError(f'bad --motion item {item!r}: expected KIND:SECONDS[:AMPLITUDE] '
                             f'with KIND in {", ".join(MOTION_KINDS)}') from err
    return tuple(segments)


def build_parser() -> argparse.ArgumentParser:
    """The command-line interface."""
    default_motion = DEMO_MOTION
    p = argparse.ArgumentParser(
        prog='make_demo_bag',
        description='Render a synthetic stereo sequence of a textured person (not a '
                    'metaball model) into a rosbag2 MCAP bag plus truth.csv, shape.yaml and '
                    'clicks.yaml. Deterministic: equal arguments give equal bytes.')
    p.add_argument('--output', required=True, type=Path, help='output directory')
    p.add_argument('--overwrite', action='store_true', help='replace an existing output')
    p.add_argument('--seed', type=int, default=0, help='texture and noise seed (default 0)')
    p.add_argument('--motion', default=default_motion,
                   help=f'comma list of KIND:SECONDS[:AMPLITUDE] (default {default_motion})')
    p.add_argument('--fps', type=float, default=DEMO_FPS,
                   help=f'frame rate (default {DEMO_FPS:g})')
    p.add_argument('--empty-frames', type=int, default=DEMO_EMPTY_FRAMES,
                   help=f'leading frames with nobody in view (default {DEMO_EMPTY_FRAMES})')
    p.add_argument('--noise-sigma', type=float, default=DEMO_NOISE_SIGMA,
                   help=f'sensor noise in grey levels (default {DEMO_NOISE_SIGMA:g})')
    p.add_argument('--width', type=int, default=320, help='image width (default 320)')
    p.add_argument('--height', type=int, default=240, help='image height (default 240)')
    p.add_argument('--focal-px', type=float, default=None,
                   help='raw focal length in pixels (default 0.78 * width)')
    p.add_argument('--baseline-m', type=float, default=0.12, help='baseline (default 0.12)')
    p.add_argument('--body-height-m', type=float, default=1.75,
                   help='stature of the person (default 1.75)')
    p.add_argument('--max-frames', type=int, default=None, help='cut after N frames')
    p.add_argument('--no-compress', action='store_true', help='no zstd chunk compression')
    p.add_argument('--contact-sheet', type=Path, default=None,
                   help='also save a PNG contact sheet of the left images')
    return p


def config_from_args(args) -> SequenceConfig:
    """The :class:`SequenceConfig` of parsed arguments."""
    return SequenceConfig(
        body=BodyShape(height_m=args.body_height_m), motion=_motion(args.motion),
        rig=StereoRigConfig(width_px=args.width, height_px=args.height,
                            focal_length_px=args.focal_px, baseline_m=args.baseline_m),
        scene=SceneConfig(noise_sigma=args.noise_sigma),
        fps=args.fps, empty_frames=args.empty_frames, seed=args.seed,
        max_frames=args.max_frames)


def _main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    config = config_from_args(args)

    def progress(done, total):
        if done % 20 == 0 or done == total:
            print(f'make_demo_bag: {done}/{total} frames', file=sys.stderr)

    info = write_sequence(config, args.output, overwrite=args.overwrite,
                          compress=not args.no_compress, progress=progress)
    size = sum(f.stat().st_size for f in args.output.rglob('*') if f.is_file())
    print(f'make_demo_bag: wrote {args.output} ({info["frames"]} stereo pairs, '
          f'{info["person_frames"]} with the person from frame {info["first_person_frame"]}, '
          f'{size / 1e6:.1f} MB)')
    if args.contact_sheet is not None:
        import cv2
        sheet = contact_sheet(config)
        args.contact_sheet.parent.mkdir(parents=True, exist_ok=True)
        cv2.imwrite(str(args.contact_sheet), cv2.cvtColor(sheet, cv2.COLOR_RGB2BGR))
        print(f'make_demo_bag: contact sheet {args.contact_sheet}')
    return 0


def main(argv=None) -> None:
    """Console-script entry point."""
    sys.exit(run_tool('make_demo_bag', _main, argv))


if __name__ == '__main__':
    main()
