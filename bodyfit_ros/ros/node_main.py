"""The shared ``main()`` of the package's nodes.

``--help`` is answered by argparse before ROS starts (so ``ros2 run bodyfit_ros X --help``
and the colcon test work without a DDS participant); ROS arguments (``--ros-args ...``) are
passed to ``rclpy.init`` untouched. The Fast DDS large-message profile is selected before
``rclpy.init`` (see :mod:`bodyfit_ros.ros.fastdds`). Shutdown follows the Jazzy examples:
Ctrl-C / SIGINT ends the spin, the node is destroyed, ``rclpy.try_shutdown()`` runs.
:func:`run_nodes` does the same for several nodes in one process (``pipeline``).
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable, Sequence
from contextlib import AbstractContextManager, nullcontext

from bodyfit_ros.errors import BodyfitError
from bodyfit_ros.ros.params import Param, parameters_help


def keep_large_buffers_in_the_heap(threshold_bytes: int = 64 * 2**20) -> bool:
    """Ask glibc to serve multi-MB allocations from the heap instead of fresh mmaps.

    Every image and cloud message allocates buffers of ~1-5 MB; by default glibc maps
    and unmaps such blocks each time, and touching fresh pages costs more than the copy
    itself (measured: serialising a 4.3 MB message 4.1 ms → 1.0 ms). ``mallopt`` raises
    the mmap and trim thresholds for this process. Returns False where unavailable.
    """
    try:
        import ctypes
        import ctypes.util

        libc = ctypes.CDLL(ctypes.util.find_library('c') or 'libc.so.6')
        m_trim_threshold, m_mmap_threshold = -1, -3
        ok = libc.mallopt(m_mmap_threshold, threshold_bytes) == 1
        ok &= libc.mallopt(m_trim_threshold, 2 * threshold_bytes) == 1
        return bool(ok)
    except (OSError, AttributeError):
        return False


def parse_node_args(prog: str, description: str, params,
                    argv: Sequence[str] | None = None) -> tuple[argparse.Namespace, list[str]]:
    """Parse the non-ROS command line of a node (exits after ``--help``).

    Parameters
    ----------
    params : sequence of Param, or dict of node name → sequence of Param
        The parameters ``--help`` lists (a dict: one table per node, for executables
        that run several).

    Returns
    -------
    namespace : argparse.Namespace
    ros_argv : list of str
        The full argument vector (program name first) for ``rclpy.init``.
    """
    from rclpy.utilities import remove_ros_args

    full = [prog] + list(sys.argv[1:] if argv is None else argv)
    if isinstance(params, dict):
        epilog = '\n\n'.join(f'{name}: ' + parameters_help(specs)
                              for name, specs in params.items())
    else:
        epilog = parameters_help(params)
    parser = argparse.ArgumentParser(
        prog=prog, description=description, epilog=epilog,
        formatter_class=argparse.RawDescriptionHelpFormatter)
    namespace = parser.parse_args(remove_ros_args(args=full)[1:])
    return namespace, full


def run_node(prog: str, description: str, params: Sequence[Param],
             make_node: Callable[[], object], argv: Sequence[str] | None = None) -> int:
    """Run a node until SIGINT or an external shutdown.

    Parameters
    ----------
    prog : str
        Executable name.
    description : str
        First paragraph of ``--help``.
    params : sequence of Param
        The node's parameters (listed in ``--help``).
    make_node : callable
        Creates the node (after ``rclpy.init``).
    argv : sequence of str, optional
        Arguments without the program name (default ``sys.argv[1:]``).

    Returns
    -------
    int
        Exit status: 0, or 2 when the node could not start (bad parameters).
    """
    return run_nodes(prog, description, params, [make_node], argv)


def run_nodes(prog: str, description: str, params, make_nodes: Sequence[Callable[[], object]],
              argv: Sequence[str] | None = None,
              context: Callable[[], AbstractContextManager] = nullcontext) -> int:
    """Run one or several nodes in this process until SIGINT or an external shutdown.

    One node spins in a single-threaded executor, several in a multi-threaded one (one
    thread per node and one more), as a component container does.

    Parameters
    ----------
    prog, description, argv
        As for :func:`run_node`.
    params : sequence of Param, or dict of node name → sequence of Param
        For ``--help`` (see :func:`parse_node_args`).
    make_nodes : sequence of callable
        Each creates one node (after ``rclpy.init``), in this order.
    context : callable, optional
        A context manager entered around the nodes' creation (the pipeline's
        :class:`~bodyfit_ros.ros.in_process.InProcessBus`).

    Returns
    -------
    int
        Exit status: 0, or 2 when a node could not start (bad parameters).
    """
    _, full = parse_node_args(prog, description, params, argv)

    from bodyfit_ros.ros.fastdds import use_large_message_profile

    profile, ours = use_large_message_profile()
    keep_large_buffers_in_the_heap()

    import rclpy
    from rclpy.executors import (
        ExternalShutdownException,
        MultiThreadedExecutor,
        SingleThreadedExecutor,
    )

    rclpy.init(args=full)
    nodes = []
    executor = None
    status = 0
    try:
        with context():
            for make_node in make_nodes:
                nodes.append(make_node())
        nodes[0].get_logger().info(
            f'Fast DDS profile: {profile or "none"}'
            f' ({"shipped default" if ours else "from the environment"})')
        executor = (SingleThreadedExecutor() if len(nodes) == 1
                    else MultiThreadedExecutor(num_threads=len(nodes) + 1))
        for node in nodes:
            executor.add_node(node)
        executor.spin()
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except BodyfitError as err:
        print(f'{prog}: error: {err}', file=sys.stderr)
        status = 2
    finally:
        if executor is not None:
            executor.shutdown(timeout_sec=5.0)
        for node in reversed(nodes):
            close = getattr(node, 'close', None)
            if close is not None:
                close()
        for node in reversed(nodes):
            node.destroy_node()
        rclpy.try_shutdown()
    return status
