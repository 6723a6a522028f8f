"""tracker_node under sustained overload: memory, latency and dropped frames (issue 15).

Run: .venv/bin/python bench/bench_load.py [--seconds 300] [--factor 2.0] [--size 320x240]

``tracker_node`` runs in its own process (the installed executable, shipped Fast DDS
profile); this process plays a rendered sequence (a body that is not the metaball model,
its arms moving; played forwards then backwards, so the motion never jumps) as
``points2`` + both silhouettes + camera infos, each frame stamped with the wall-clock time
of its publication.

1. Capacity: frames are sent one at a time, each after the previous one's
   ``joint_states`` came back; the tracker's capacity is 1 / the median round trip.
2. Load: frames at ``--factor`` times that rate for ``--seconds``. Recorded: the node's RSS
   (``/proc/<pid>/status`` VmRSS of the node's process and its children, every
   ``--rss-period`` s), per ``joint_states`` received its latency (receive time − stamp:
   transport, synchronisation, the wait in the drop-stale worker, the fit, publication),
   and the node's own ``/diagnostics`` counters (frames dropped by the worker, the
   synchronizer and as stale; frames published).

Memory growth is the median RSS of the last fifth of the run against that of the second
tenth to the third (the first tenth is start-up: caches, compiled kernels, DDS buffers
filling). Figures measured on a shared machine are inflated by the load: the ratio of
the sending rate to the capacity is what holds (both measured in the same run).
"""

import argparse
import json
import os
import sys
import threading
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(REPO / 'test' / 'ros'))

NS = '/load'


def rss_bytes(pid: int) -> int:
    """VmRSS of ``pid`` and all its descendants, bytes (0 once they are gone)."""
    children: dict[int, list[int]] = {}
    for entry in os.listdir('/proc'):
        if not entry.isdigit():
            continue
        try:
            fields = Path(f'/proc/{entry}/stat').read_text().rsplit(')', 1)[1].split()
        except OSError:
            continue
        children.setdefault(int(fields[1]), []).append(int(entry))
    total, todo = 0, [pid]
    while todo:
        p = todo.pop()
        todo.extend(children.get(p, []))
        try:
            for line in Path(f'/proc/{p}/status').read_text().splitlines():
                if line.startswith('VmRSS:'):
                    total += int(line.split()[1]) * 1024
        except OSError:
            pass
    return total


def frames_of(width: int, height: int) -> tuple:
    """(calibrations, [(cloud N×3, left mask, right mask), ...]) of a rendered sequence."""
    from bodyfit_ros.synth import MotionSegment, SequenceConfig, render_sequence
    from bodyfit_ros.synth.config import StereoRigConfig
    from bodyfit_ros.vision.camera import StereoCameraModel
    from bodyfit_ros.vision.stereo import StereoProcessor

    seq = render_sequence(SequenceConfig(motion=(MotionSegment('arms', 2.0),), empty_frames=0,
                                         rig=StereoRigConfig(width_px=width,
                                                             height_px=height)))
    rig = StereoCameraModel(*seq.calibration)
    processor = StereoProcessor()
    frames = []
    for frame in seq.frames:
        points = processor.process(rig, frame.left_raw, frame.right_raw).points
        frames.append((points[np.all(np.isfinite(points), axis=2)], frame.left_mask,
                       frame.right_mask))
    return seq.calibration, frames


def run(args) -> dict:
    from diagnostic_msgs.msg import DiagnosticArray
    from nodes_util import NodeProcess, TestNode, wait_until
    from sensor_msgs.msg import CameraInfo, Image, JointState, PointCloud2

    from bodyfit_ros.ros import conversions as conv
    from bodyfit_ros.ros.qos import make_qos

    width, height = (int(v) for v in args.size.split('x'))
    (left_cal, right_cal), frames = frames_of(width, height)
    order = list(range(len(frames))) + list(range(len(frames) - 2, 0, -1))   # ping-pong
    infos = [conv.calibration_to_camera_info(c) for c in (left_cal, right_cal)]
    messages = []
    for cloud, left, right in frames:
        masks = [conv.numpy_to_image(np.where(m, 255, 0).astype(np.uint8), 'mono8',
                                     frame_id=c.frame_id)
                 for m, c in ((left, left_cal), (right, right_cal))]
        messages.append((conv.points_to_pointcloud2(cloud, frame_id=left_cal.frame_id),
                         *masks))

    received: dict[int, int] = {}            # stamp → receive time, ns
    diagnostics: list[dict] = []
    rss: list[tuple[float, int]] = []
    node_args = ['-r', f'__ns:={NS}', '-p', 'log.throttle_s:=5.0',
                 *[a for p in args.param for a in ('-p', p)]]
    with NodeProcess('tracker_node', node_args) as proc, TestNode('load') as t:
        pubs = {'points2': t.publisher(PointCloud2, f'{NS}/points2'),
                'left': t.publisher(Image, f'{NS}/left/silhouette'),
                'right': t.publisher(Image, f'{NS}/right/silhouette'),
                'left_info': t.publisher(CameraInfo, f'{NS}/left/camera_info'),
                'right_info': t.publisher(CameraInfo, f'{NS}/right/camera_info')}

        def on_joints(msg):
            received[conv.stamp_to_ns(msg)] = time.time_ns()

        def on_diagnostics(msg):
            for status in msg.status:
                if status.name == f'{NS}/tracker_node':
                    diagnostics.append({kv.key: kv.value for kv in status.values})

        t.node.create_subscription(JointState, f'{NS}/joint_states', on_joints,
                                   make_qos('reliable', 50))
        t.node.create_subscription(DiagnosticArray, '/diagnostics', on_diagnostics,
                                   make_qos('reliable', 50))
        assert t.wait_for_subscribers(pubs.values(), 60), proc.output()
        assert wait_until(lambda: t.node.count_publishers(f'{NS}/joint_states'), 60)
        time.sleep(1.0)

        def send(index: int) -> int:
            stamp_ns = time.time_ns()
            stamp = conv.ns_to_stamp(stamp_ns)
            cloud, left, right = messages[index]
            for msg in (left, right, cloud):
                msg.header.stamp = stamp
            pubs['left'].publish(left)
            pubs['right'].publish(right)
            pubs['points2'].publish(cloud)
            return stamp_ns

        def send_infos():
            pubs['left_info'].publish(infos[0])
            pubs['right_info'].publish(infos[1])

        # 1. capacity, closed loop (the first answered frame initialises the track)
        round_trips = []
        k = 0
        while len(round_trips) < args.capacity_frames + 1:
            send_infos()
            time.sleep(0.02)
            stamp = send(order[k % len(order)])
            k += 1
            if wait_until(lambda s=stamp: s in received, 60, 0.005):
                round_trips.append((received[stamp] - stamp) / 1e9)
            elif not round_trips and k > 30:
                raise SystemExit(f'tracker_node answers no frame:\n{proc.output()[-3000:]}')
        capacity_hz = 1.0 / float(np.median(round_trips[1:]))
        rate_hz = args.factor * capacity_hz

        # 2. load, open loop at factor × capacity, RSS sampled
        stop = threading.Event()

        def sample():
            while not stop.is_set():
                rss.append((time.monotonic(), rss_bytes(proc.process.pid)))
                stop.wait(args.rss_period)

        sampler = threading.Thread(target=sample, daemon=True)
        received.clear()
        before = dict(diagnostics[-1]) if diagnostics else {}
        sent: list[int] = []
        t0 = time.monotonic()
        sampler.start()
        while time.monotonic() - t0 < args.seconds:
            if len(sent) % max(1, int(rate_hz)) == 0:
                send_infos()
            sent.append(send(order[k % len(order)]))
            k += 1
            time.sleep(max(0.0, t0 + len(sent) / rate_hz - time.monotonic()))
        load_s = time.monotonic() - t0
        time.sleep(max(3.0, 3.0 / capacity_hz))      # the last frames come back
        stop.set()
        sampler.join(10)
        time.sleep(2.5)                   # a periodic /diagnostics after the last frame
        after = dict(diagnostics[-1]) if diagnostics else {}
        alive = proc.process.poll() is None
    sent_set = set(sent)
    latencies = np.array([(received[s] - s) / 1e6 for s in received if s in sent_set])
    times = np.array([r[0] for r in rss]) - t0
    values = np.array([r[1] for r in rss], dtype=float) / 2**20
    early = values[(times >= 0.1 * load_s) & (times < 0.3 * load_s)]
    late = values[times >= 0.8 * load_s]
    counters = {}
    for key in ('dropped_worker', 'dropped_sync', 'dropped_stale', 'frames_published'):
        if key in after:
            counters[key] = int(after[key]) - int(before.get(key, 0))
    return {
        'size': args.size, 'capacity_frames': len(round_trips) - 1,
        'round_trip_ms_median': 1e3 / capacity_hz, 'capacity_hz': capacity_hz,
        'rate_hz': rate_hz, 'factor': args.factor, 'seconds': load_s, 'sent': len(sent),
        'answered': int(len(latencies)),
        'latency_ms': {'p50': float(np.percentile(latencies, 50)),
                       'p95': float(np.percentile(latencies, 95)),
                       'max': float(latencies.max())} if len(latencies) else None,
        'rss_mib': {'samples': len(values), 'first': float(values[0]),
                    'early_median': float(np.median(early)),
                    'late_median': float(np.median(late)), 'max': float(values.max()),
                    'growth_pct': float(100 * (np.median(late) / np.median(early) - 1))},
        'diagnostics': counters, 'alive_at_end': alive,
        'cpus': os.cpu_count(), 'load_average': os.getloadavg(),
    }


def report(r: dict) -> str:
    lat, mem, d = r['latency_ms'], r['rss_mib'], r['diagnostics']
    dropped = sum(v for k, v in d.items() if k.startswith('dropped'))
    lines = [
        f'cpus {r["cpus"]}, load average {r["load_average"][0]:.2f} (at the end)',
        f'capacity ({r["capacity_frames"]} frames, closed loop, {r["size"]}): median round '
        f'trip {r["round_trip_ms_median"]:.0f} ms -> {r["capacity_hz"]:.2f} Hz',
        f'load: {r["rate_hz"]:.2f} Hz ({r["factor"]:g} x capacity) for {r["seconds"]:.0f} s: '
        f'{r["sent"]} frames sent, {r["answered"]} joint_states '
        f'({100 * r["answered"] / max(1, r["sent"]):.0f} %)',
        'latency stamp -> joint_states: ' + (
            f'p50 {lat["p50"]:.0f} ms, p95 {lat["p95"]:.0f} ms, max {lat["max"]:.0f} ms'
            if lat else 'none received'),
        f'RSS tracker_node: first {mem["first"]:.1f} MiB, 10-30 % of the run '
        f'{mem["early_median"]:.1f} MiB, last 20 % {mem["late_median"]:.1f} MiB '
        f'(growth {mem["growth_pct"]:+.2f} %), max {mem["max"]:.1f} MiB, '
        f'{mem["samples"]} samples',
        '/diagnostics counters over the load: ' + ', '.join(f'{k} {v}' for k, v in d.items())
        + f' (dropped in all {dropped}; sent - answered = {r["sent"] - r["answered"]})',
        f'node alive at the end: {r["alive_at_end"]}',
    ]
    return '\n'.join(lines)


def main():
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--seconds', type=float, default=300.0, help='load duration')
    parser.add_argument('--factor', type=float, default=2.0,
                        help='sending rate / the tracker capacity')
    parser.add_argument('--size', default='320x240', help='image size WxH')
    parser.add_argument('--capacity-frames', type=int, default=15,
                        help='closed-loop frames that measure the capacity')
    parser.add_argument('--rss-period', type=float, default=5.0, help='seconds')
    parser.add_argument('--json', type=Path, help='also write the figures here')
    parser.add_argument('--param', action='append', default=[],
                        help='node parameter NAME:=VALUE (repeatable)')
    args = parser.parse_args()
    os.environ.setdefault('ROS_DOMAIN_ID', str(100 + os.getpid() % 50))
    os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    result = run(args)
    print(report(result), flush=True)
    if args.json is not None:
        args.json.write_text(json.dumps(result, indent=1))
    return 0 if result['alive_at_end'] and result['answered'] else 1


if __name__ == '__main__':
    sys.exit(main())
