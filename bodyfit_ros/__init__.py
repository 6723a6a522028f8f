"""bodyfit_ros: body shape and motion from a stereo pair (Plänkers & Fua).

Layers
------
model
    Articulated skeleton, metaballs and the default human body (paper §1, §3).
fit
    Observations, robust losses, Levenberg–Marquardt, tracking and refinement (paper §2).
vision
    Camera models, stereo matching and silhouettes.
synth
    The synthetic stereo renderer used for ground truth (its body is *not* a metaball model).
ros
    Message conversions, synchronisation and QoS helpers (the only layer importing rclpy
    besides ``nodes``).
nodes
    The ROS 2 nodes.
tools
    Command-line tools: bag I/O, offline tracking, evaluation, demo data.
"""

__version__ = '0.1.0'
