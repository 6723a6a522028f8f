"""The benchmarks under bench/ run, on tiny inputs, and print what BENCHMARKS.md quotes.

They are not timed here (tests never check wall-clock time); what is checked is that each
script still runs against the current core and prints its figures, and what the figures
rest on: a replay with unchanged settings gives the recorded track's fits again (the
basis of ``bench_tracker.py --compare``).
"""

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]


def run_bench(script: str, *args: str) -> str:
    env = dict(os.environ, OPENBLAS_NUM_THREADS='1')
    result = subprocess.run([sys.executable, str(REPO / 'bench' / script), *args], cwd=REPO,
                            env=env, capture_output=True, text=True, timeout=600)
    assert result.returncode == 0, result.stdout + result.stderr
    return result.stdout


def numbers(line: str) -> list[float]:
    return [float(x) for x in re.findall(r'-?\d+(?:\.\d+)?', line)]


def line_with(output: str, prefix: str) -> str:
    lines = [line.strip() for line in output.splitlines() if line.strip().startswith(prefix)]
    assert lines, f'no line starting with {prefix!r} in:\n{output}'
    return lines[0]


def test_bench_model_prints_every_variant():
    output = run_bench('bench_model.py', '--repeats', '2', '--points', '300')
    for variant in ('value only', 'value + dF/dx', 'value + full pose Jacobian',
                    'value + dF/dx + pose + shape'):
        median = numbers(line_with(output, variant).split('median')[1])[0]
        assert median > 0


def test_bench_rays_prints_the_per_iteration_total():
    output = run_bench('bench_rays.py', '--frames', '1', '--repeats', '2')
    assert numbers(line_with(output, 'per LM iteration'))[-1] > 0
    assert 'silhouette: search_along_rays' in output


def test_bench_tracker_replay_with_unchanged_settings_gives_the_same_fits():
    output = run_bench('bench_tracker.py', '--frames', '2', '--compare', '{}')
    recorded = line_with(output, 'LM iterations per frame')
    replayed = line_with(output, 'replayed with {}')
    recorded_median = numbers(recorded.split('median')[1])[0]
    replayed_median = numbers(replayed.split('LM iterations')[1])[1]
    assert replayed_median == recorded_median
    assert recorded_median > 0
    line_with(output, 'one frame, same problem')


def test_bench_accuracy_tracks_a_short_sequence():
    output = run_bench('bench_accuracy.py', '--quick', '--only', 'arms', '--size', '320x240')
    mpjpe, pa_mpjpe, limb, coverage, lost = numbers(
        line_with(output, 'arms').split(')', 1)[1])[:5]
    assert coverage == 100.0 and lost == 0
    assert 0 < pa_mpjpe <= mpjpe < 150.0      # a track, not a lost one (it is ~50 mm)
    assert 0 <= limb < 20.0
    assert numbers(line_with(output, 'mean').split(')', 1)[1])[0] == mpjpe


def test_bench_silhouettes_prints_iou_and_mpjpe():
    output = run_bench('bench_silhouettes.py', '--only', 'plain', '--duration', '0.6',
                       '--no-lead-in-only')
    row = numbers(line_with(output, 'plain        guided'))
    lead_in, iou_left_min, iou_left_mean, iou_right_min, iou_right_mean = row[:5]
    assert lead_in == 0
    assert 0.0 < iou_left_min <= iou_left_mean <= 1.0
    assert 0.0 < iou_right_min <= iou_right_mean <= 1.0


def test_bench_load_prints_memory_latency_and_drops():
    output = run_bench('bench_load.py', '--seconds', '10', '--capacity-frames', '2',
                       '--rss-period', '0.5')
    capacity = numbers(line_with(output, 'capacity').split('->')[1])[0]
    assert capacity > 0
    sent, answered = numbers(line_with(output, 'load:').split('for')[1])[1:3]
    assert 0 < answered <= sent
    latency = line_with(output, 'latency')
    p50, p95, worst = (float(re.search(rf'{k} (\d+) ms', latency).group(1))
                       for k in ('p50', 'p95', 'max'))
    assert 0 < p50 <= p95 <= worst
    assert 'growth' in line_with(output, 'RSS tracker_node')
    assert 'dropped_worker' in line_with(output, '/diagnostics counters')
    assert line_with(output, 'node alive at the end') == 'node alive at the end: True'


def test_bench_rate_prints_the_ratio_to_a_bare_sgbm_call():
    output = run_bench('bench_rate.py', '--sizes', '320x240', '--frames', '6',
                       '--variants', 'full,region')
    bare = numbers(line_with(output, '320x240:'))
    assert bare[2] == 6 and bare[3] > 0                 # 6 pairs, the bare call's ms
    for variant in ('full', 'region'):
        frames, median, p95, cpu, x_compute, _, x_cpu, mpjpe, pa = numbers(
            line_with(output, variant))[:9]
        assert frames == 2 and 0 < median <= p95 and cpu > 0
        assert x_compute == pytest.approx(median / bare[3], rel=0.01)   # printed rounded
        assert 0 < pa <= mpjpe < 500.0 and x_cpu > 0
