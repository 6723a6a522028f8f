"""QoS policy of the package (DESIGN.md §4) with parameter overrides and loud mismatches.

Subscribers default to sensor-data QoS (best effort, keep last 5, volatile), publishers to
the system default (reliable, keep last 10, volatile) — what image_pipeline settled on: a
best-effort subscriber matches every publisher, a reliable publisher serves every
subscriber. Both are overridable with the parameters of :data:`QOS_PARAMS` (read at
start-up). Every publisher and subscription made through :func:`create_publisher` /
:func:`create_subscription` logs an ERROR when a peer's QoS is incompatible (the DDS
``incompatible_qos`` event), so a mismatch is visible instead of silently delivering
nothing.
"""

from __future__ import annotations

from collections.abc import Callable

from rclpy.event_handler import PublisherEventCallbacks, SubscriptionEventCallbacks
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSPolicyKind, QoSProfile, ReliabilityPolicy

from bodyfit_ros.ros.in_process import current_bus
from bodyfit_ros.ros.params import Param

_RELIABILITY = {'best_effort': ReliabilityPolicy.BEST_EFFORT,
                'reliable': ReliabilityPolicy.RELIABLE}
_DURABILITY = {'volatile': DurabilityPolicy.VOLATILE,
               'transient_local': DurabilityPolicy.TRANSIENT_LOCAL}

#: The QoS parameters every node of the package declares.
QOS_PARAMS = (
    Param('qos.subscriber.reliability', 'best_effort',
          'Reliability of the subscriptions (sensor data: best_effort).',
          choices=tuple(_RELIABILITY), read_only=True),
    Param('qos.subscriber.depth', 5, 'History depth of the subscriptions, messages.',
          min=1, max=1000, read_only=True),
    Param('qos.subscriber.durability', 'volatile', 'Durability of the subscriptions.',
          choices=tuple(_DURABILITY), read_only=True),
    Param('qos.publisher.reliability', 'reliable',
          'Reliability of the publishers (system default: reliable).',
          choices=tuple(_RELIABILITY), read_only=True),
    Param('qos.publisher.depth', 10, 'History depth of the publishers, messages.',
          min=1, max=1000, read_only=True),
    Param('qos.publisher.durability', 'volatile', 'Durability of the publishers.',
          choices=tuple(_DURABILITY), read_only=True),
)


def make_qos(reliability: str = 'reliable', depth: int = 10,
             durability: str = 'volatile') -> QoSProfile:
    """A keep-last QoS profile from policy names.

    Parameters
    ----------
    reliability : {'best_effort', 'reliable'}
    depth : int
    durability : {'volatile', 'transient_local'}
    """
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=int(depth),
                      reliability=_RELIABILITY[reliability],
                      durability=_DURABILITY[durability])


def qos_from_parameters(values: dict, role: str) -> QoSProfile:
    """The QoS of ``role`` ('subscriber' or 'publisher') from declared parameter values."""
    prefix = f'qos.{role}.'
    return make_qos(values[prefix + 'reliability'], values[prefix + 'depth'],
                    values[prefix + 'durability'])


def _policy_name(kind) -> str:
    try:
        return QoSPolicyKind(kind).name
    except ValueError:
        return str(kind)


def _incompatible_qos_logger(node: Node, topic: str, side: str) -> Callable:
    logger = node.get_logger()

    def report(info) -> None:
        logger.error(
            f'incompatible QoS on {side} {node.resolve_topic_name(topic)}: '
            f'{info.total_count} peer(s) so far, last policy in conflict: '
            f'{_policy_name(info.last_policy_kind)} (see the qos.* parameters)')

    return report


def _incompatible_type_logger(node: Node, topic: str, side: str) -> Callable:
    logger = node.get_logger()

    def report(info) -> None:
        logger.error(f'incompatible message type on {side} '
                     f'{node.resolve_topic_name(topic)} ({info.total_count} peer(s))')

    return report


def create_subscription(node: Node, msg_type, topic: str, callback: Callable,
                        qos: QoSProfile, **kwargs):
    """``node.create_subscription`` with logged incompatible-QoS and -type events.

    Inside the ``pipeline`` executable, a topic its nodes exchange is subscribed
    in-process instead (:mod:`bodyfit_ros.ros.in_process`): same callback, no DDS reader.
    """
    bus = current_bus()
    if bus is not None and bus.handles(topic):
        return bus.subscribe(node, msg_type, topic, callback, qos)
    events = SubscriptionEventCallbacks(
        incompatible_qos=_incompatible_qos_logger(node, topic, 'subscription'),
        incompatible_type=_incompatible_type_logger(node, topic, 'subscription'))
    return node.create_subscription(msg_type, topic, callback, qos, event_callbacks=events,
                                    **kwargs)


def create_publisher(node: Node, msg_type, topic: str, qos: QoSProfile, **kwargs):
    """``node.create_publisher`` with logged incompatible-QoS and -type events.

    Inside the ``pipeline`` executable, a topic its nodes exchange is also handed to the
    in-process subscriptions (:mod:`bodyfit_ros.ros.in_process`).
    """
    events = PublisherEventCallbacks(
        incompatible_qos=_incompatible_qos_logger(node, topic, 'publisher'),
        incompatible_type=_incompatible_type_logger(node, topic, 'publisher'))
    publisher = node.create_publisher(msg_type, topic, qos, event_callbacks=events, **kwargs)
    bus = current_bus()
    if bus is not None and bus.handles(topic):
        return bus.advertise(publisher)
    return publisher
