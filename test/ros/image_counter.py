"""Child processes for the large-message loopback test.

Fresh processes, so the Fast DDS profile is read when their first participant is created.

Usage:
  python image_counter.py count TOPIC DURATION_S [--no-profile]
      prints ``ready`` once subscribed, then ``received N latency_ms P50 P95``
  python image_counter.py publish TOPIC COUNT RATE_HZ [--no-profile]
      waits for a subscriber, publishes COUNT rgb8 640x480 images at RATE_HZ, best effort,
      prints ``sent N``
"""

import sys
import time


def main() -> None:
    mode, topic = sys.argv[1], sys.argv[2]
    if '--no-profile' not in sys.argv:
        from bodyfit_ros.ros.fastdds import use_large_message_profile

        use_large_message_profile()
    import numpy as np
    import rclpy
    from sensor_msgs.msg import Image

    from bodyfit_ros.ros import conversions as conv
    from bodyfit_ros.ros.qos import make_qos

    rclpy.init()
    node = rclpy.create_node(f'image_{mode}')
    try:
        if mode == 'count':
            count(node, topic, float(sys.argv[3]), Image, conv, make_qos, np)
        else:
            publish(node, topic, int(sys.argv[3]), float(sys.argv[4]), Image, conv, make_qos,
                    np)
    except KeyboardInterrupt:
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()


def count(node, topic, duration, Image, conv, make_qos, np):
    import rclpy

    latencies = []
    node.create_subscription(
        Image, topic, lambda m: latencies.append((time.time_ns() - conv.stamp_to_ns(m)) / 1e6),
        make_qos('best_effort', 100))
    print('ready', flush=True)
    deadline = None
    while deadline is None or time.monotonic() < deadline:
        rclpy.spin_once(node, timeout_sec=0.05)
        if latencies and deadline is None:
            deadline = time.monotonic() + duration
    lat = np.array(latencies)
    print(f'received {len(lat)} latency_ms {np.percentile(lat, 50):.2f} '
          f'{np.percentile(lat, 95):.2f}', flush=True)


def publish(node, topic, n, rate_hz, Image, conv, make_qos, np):
    pub = node.create_publisher(Image, topic, make_qos('best_effort', 10))
    deadline = time.monotonic() + 20
    while pub.get_subscription_count() == 0 and time.monotonic() < deadline:
        time.sleep(0.05)
    time.sleep(0.5)  # let the reader side finish matching too
    image = np.random.default_rng(0).integers(0, 255, (480, 640, 3), dtype=np.uint8)
    t0 = time.monotonic()
    for i in range(n):
        pub.publish(conv.numpy_to_image(image, 'rgb8', stamp=time.time_ns()))
        time.sleep(max(0.0, t0 + (i + 1) / rate_hz - time.monotonic()))
    print(f'sent {n}', flush=True)


if __name__ == '__main__':
    main()
