"""A subscriber process for the loopback tests: counts images on a topic, prints a summary.

Usage: python image_counter.py TOPIC DURATION_S [reliable|best_effort]
Prints ``ready`` once subscribed, then ``received N stamps FIRST LAST latency_ms P50 P95``.
"""

import sys
import time


def main() -> None:
    topic, duration = sys.argv[1], float(sys.argv[2])
    reliability = sys.argv[3] if len(sys.argv) > 3 else 'best_effort'
    from bodyfit_ros.ros.fastdds import use_large_message_profile

    if '--no-profile' not in sys.argv:
        use_large_message_profile()
    import numpy as np
    import rclpy
    from sensor_msgs.msg import Image

    from bodyfit_ros.ros.conversions import stamp_to_ns
    from bodyfit_ros.ros.qos import make_qos

    rclpy.init()
    node = rclpy.create_node('image_counter')
    stamps, latencies = [], []

    def on_image(msg):
        stamps.append(stamp_to_ns(msg))
        latencies.append(time.time_ns() - stamp_to_ns(msg))

    node.create_subscription(Image, topic, on_image, make_qos(reliability, 100))
    print('ready', flush=True)
    deadline = None
    try:
        while True:
            rclpy.spin_once(node, timeout_sec=0.05)
            if stamps and deadline is None:
                deadline = time.monotonic() + duration
            if deadline is not None and time.monotonic() > deadline:
                break
    except KeyboardInterrupt:
        pass
    lat = np.array(latencies) / 1e6 if latencies else np.array([np.nan])
    print(f'received {len(stamps)} stamps {min(stamps, default=0)} {max(stamps, default=0)} '
          f'latency_ms {np.percentile(lat, 50):.2f} {np.percentile(lat, 95):.2f}', flush=True)
    node.destroy_node()
    rclpy.try_shutdown()


if __name__ == '__main__':
    main()
