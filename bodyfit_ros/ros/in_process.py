"""Messages handed between the nodes of one process without serialising them.

rclpy has no intra-process communication (rclcpp's ``use_intra_process_comms``): a
message published to a subscription of the same process is serialised to CDR and
deserialised again, which for a 640×480 disparity or point cloud costs more than the work
around it. An :class:`InProcessBus` carries the message *object* instead, for the topics
it is told are exchanged inside the process (the ``pipeline`` executable's ``points2``,
``disparity``, silhouettes and model masks):

- a subscription made through :func:`bodyfit_ros.ros.qos.create_subscription` on such a
  topic is a :class:`LocalSubscription`: no DDS reader, a keep-last queue of the
  subscriber's QoS depth, and a guard condition in the node's default callback group, so
  the node's callback runs in the executor, in the same callback group and thread
  discipline as a DDS callback would;
- a publisher made through :func:`bodyfit_ros.ros.qos.create_publisher` on such a topic
  is a :class:`LocalPublisher`: ``publish`` hands the object to the local subscriptions
  of that (resolved) topic name and, only when a subscriber of another process is matched,
  also publishes it over DDS, so outside subscribers (``topic echo``, RViz, a recorder)
  see the same topics as with separate nodes.

Topics are matched by their resolved names (namespace and remaps applied), so the
exchange follows the same ``-r`` rules as DDS would. A message handed over is shared, not
copied: the package's nodes build a new message for every publish and never modify a
received one. A publisher of another process on one of these topics does not reach the
in-process subscribers (the process owns them).
"""

from __future__ import annotations

import threading
from collections import deque
from collections.abc import Callable, Iterable

_current: InProcessBus | None = None


def current_bus() -> InProcessBus | None:
    """The bus that nodes created now attach to (None: plain DDS)."""
    return _current


class InProcessBus:
    """The in-process exchange of the given relative topic names.

    Parameters
    ----------
    topics : iterable of str
        Topic names as the nodes write them (``'points2'``, ``'left/silhouette'``).
    """

    def __init__(self, topics: Iterable[str]):
        self.topics = frozenset(topics)
        self._subscriptions: dict[str, list[LocalSubscription]] = {}
        self._lock = threading.Lock()

    def __enter__(self) -> InProcessBus:
        global _current
        _current = self
        return self

    def __exit__(self, *exc) -> None:
        global _current
        _current = None

    def handles(self, topic: str) -> bool:
        """Whether ``topic`` (as a node writes it) is exchanged in-process."""
        return topic in self.topics

    def subscribe(self, node, msg_type, topic: str, callback: Callable, qos):
        """A :class:`LocalSubscription` of ``node`` on ``topic``."""
        subscription = LocalSubscription(node, msg_type, topic, callback, qos.depth)
        with self._lock:
            self._subscriptions.setdefault(subscription.topic_name, []).append(subscription)
        return subscription

    def subscribers(self, topic_name: str) -> list[LocalSubscription]:
        """The local subscriptions of a resolved topic name."""
        with self._lock:
            return list(self._subscriptions.get(topic_name, ()))

    def advertise(self, dds_publisher) -> LocalPublisher:
        """Wrap a DDS publisher so that it also hands its messages over in-process."""
        return LocalPublisher(self, dds_publisher)


class LocalSubscription:
    """A subscription fed in-process: keep-last queue, callback run by the executor.

    Parameters
    ----------
    node : rclpy.node.Node
    msg_type : type
    topic : str
        As the node writes it; resolved with the node's namespace and remaps.
    callback : callable
        The node's subscription callback, called with each message.
    depth : int
        Queue length (the subscriber QoS depth); the oldest message is dropped when full.
    """

    def __init__(self, node, msg_type, topic: str, callback: Callable, depth: int):
        self.msg_type = msg_type
        self.topic_name = node.resolve_topic_name(topic)
        self.callback = callback
        self.dropped = 0
        self._queue: deque = deque(maxlen=max(1, int(depth)))
        self._guard = node.create_guard_condition(self._drain,
                                                  callback_group=node.default_callback_group)

    def deliver(self, msg) -> None:
        """Queue ``msg`` (any thread) and wake the executor."""
        if len(self._queue) == self._queue.maxlen:
            self.dropped += 1
        self._queue.append(msg)
        self._guard.trigger()

    def _drain(self) -> None:
        while True:
            try:
                msg = self._queue.popleft()
            except IndexError:
                return
            self.callback(msg)


class LocalPublisher:
    """A DDS publisher that hands each message to the local subscriptions first.

    ``get_subscription_count`` counts local and remote subscribers (stereo_node builds
    a message only when someone subscribes); every other attribute is the DDS
    publisher's.
    """

    def __init__(self, bus: InProcessBus, dds_publisher):
        self._bus = bus
        self._dds = dds_publisher

    def publish(self, msg) -> None:
        """Hand ``msg`` over in-process; also to DDS when another process subscribes."""
        for subscription in self._bus.subscribers(self._dds.topic_name):
            subscription.deliver(msg)
        if self._dds.get_subscription_count():
            self._dds.publish(msg)

    def get_subscription_count(self) -> int:
        """Subscribers in this process and in others."""
        return len(self._bus.subscribers(self._dds.topic_name)) + \
            self._dds.get_subscription_count()

    def __getattr__(self, name):
        return getattr(self._dds, name)
