"""ROS layer of bodyfit_ros: the only place (with nodes/ and tools/) that imports rclpy.

What a node reuses:

- :mod:`~bodyfit_ros.ros.msgconv` — the one message ⇄ numpy layer, shared with the bag
  tools and importing no ROS package: reading works on rclpy and rosbags messages alike,
  building takes the caller's :class:`~bodyfit_ros.ros.msgconv.MessageTypes`; colour
  arrays are RGB for every colour encoding;
- :mod:`~bodyfit_ros.ros.conversions` — that layer bound to rclpy's classes:
  ``image_to_numpy`` / ``numpy_to_image`` (rgb8, bgr8, rgba8, bgra8, mono8, 8UC1, 8UC3,
  mono16, 16UC1, 32FC1), ``points_to_pointcloud2`` / ``pointcloud2_to_numpy`` (x, y, z
  float32 + optional packed rgb, organized or not, NaN invalid), ``disparity_to_msg`` /
  ``msg_to_disparity``, ``camera_info_to_calibration`` / ``calibration_to_camera_info``,
  ``CameraInfoCache``, ``stamp_to_ns`` / ``ns_to_stamp``;
- :mod:`~bodyfit_ros.ros.sync` — ``Synchronizer`` (N inputs, exact or approximate within a
  tolerance, latest wins, drop counters) and ``LatestWorker`` (drop-stale processing thread);
- :mod:`~bodyfit_ros.ros.qos` — ``QOS_PARAMS``, ``qos_from_parameters``, ``make_qos``,
  ``create_subscription`` / ``create_publisher`` (incompatible QoS and types logged);
- :mod:`~bodyfit_ros.ros.params` — ``Param`` specs, ``declare_parameters`` (descriptions,
  ranges, choices, on-set validation), ``parameters_help``;
- :mod:`~bodyfit_ros.ros.diagnostics` — ``Diagnostics`` (``problem``: throttled log line +
  WARN/ERROR status; ``ok``; ``set_values``; ``guard`` for callbacks) on ``/diagnostics``;
- :mod:`~bodyfit_ros.ros.throttle` — ``ThrottledLog`` (keyed, per-period);
- :mod:`~bodyfit_ros.ros.fastdds` — ``use_large_message_profile`` (before ``rclpy.init``);
- :mod:`~bodyfit_ros.ros.node_main` — ``run_node`` (argparse ``--help`` without ROS, Fast DDS
  profile, spin, SIGINT shutdown).
"""
