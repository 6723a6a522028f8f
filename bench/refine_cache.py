"""Track the rendered accuracy sequences once and pickle what the batch fit needs.

Diagnosis helper for the batch refinement (issue 14): ``bench_refine.py --accuracy``
tracks every sequence again on each run; this keeps, per sequence, the batch frames
(:class:`TrackedFrame`, with the tracker's terms), the tracked shape, the truth table and
the true segment lengths, so that refinement variants can be compared on the same track
in seconds of setup.

Run: ``PYTHONPATH=.:bench .venv/bin/python bench/refine_cache.py --size 640x480 --seed 0
--output out/diag``.
"""

import os

for _var in ('OMP_NUM_THREADS', 'OPENBLAS_NUM_THREADS', 'MKL_NUM_THREADS'):
    os.environ[_var] = '1'

import argparse  # noqa: E402
import pickle  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402
from bench_accuracy import sequences  # noqa: E402
from bench_refine import _track_in_memory  # noqa: E402

import bodyfit_ros.tools.refine_shape as tool  # noqa: E402
from bodyfit_ros.fit.keypoint_fit import KeypointTargets  # noqa: E402
from bodyfit_ros.synth import segment_lengths  # noqa: E402


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--size', default='640x480')
    parser.add_argument('--seed', type=int, default=0)
    parser.add_argument('--only', default='')
    parser.add_argument('--output', type=Path, default=Path('out/diag'))
    args = parser.parse_args()
    width, height = (int(v) for v in args.size.lower().split('x'))
    args.output.mkdir(parents=True, exist_ok=True)
    made = []
    from_targets = KeypointTargets.from_targets.__func__

    def keep(cls, *a, **k):                 # the clicked frame's keypoint term
        made.append(from_targets(cls, *a, **k))
        return made[-1]

    KeypointTargets.from_targets = classmethod(keep)
    for name, sequence in sequences(False, width, height):
        if args.only not in name:
            continue
        cpu = time.process_time()
        made.clear()
        track, truth = _track_in_memory(sequence, args.seed)
        batch, _ = tool._batch_frames(track)
        data = {
            'name': name,
            'frames': [frame for _, frame in batch],
            'stamps': [record.stamp_ns for record, _ in batch],
            'shape0': np.median([r.result.estimate.shape for r, _ in batch], axis=0),
            'tracked_keypoints': np.array([r.result.keypoints for r, _ in batch]),
            'truth': truth,
            'segments': segment_lengths(sequence.body),
            'tracker_config': track.driver.tracker.config,
            'click_terms': list(made),
            'clicked': [k for k, (r, _) in enumerate(batch)
                        if r.result.state.name == 'INITIALIZED'],
        }
        slug = name.split(',')[0] + '_' + name.split(',')[1].strip().split()[0]
        path = args.output / f'{slug}_{args.size}_s{args.seed}.pkl'
        with open(path, 'wb') as stream:
            pickle.dump(data, stream)
        print(f'{name}: {len(batch)} frames, {time.process_time() - cpu:.0f} s process '
              f'time -> {path}', flush=True)


if __name__ == '__main__':
    main()
