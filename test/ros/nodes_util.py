"""Helpers for ROS tests: run a node executable as its own process, and a test-side node.

A node is started as a separate process (the installed console script next to the
interpreter when present, else ``python -m bodyfit_ros.nodes.<name>``), stopped with SIGINT
and waited for (never SIGKILL: that leaks Fast DDS shared-memory files in /dev/shm).
Its combined output goes to a file the test can read at any time.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]

# Fast DDS reads its profile once per process, when the first participant is created: set it
# at import (test collection), before any test of this worker can create one.
from bodyfit_ros.ros.fastdds import use_large_message_profile  # noqa: E402

use_large_message_profile()


ECHO = Path(__file__).with_name('topic_echo.py')


def node_command(name: str) -> list[str]:
    """The command that starts executable ``name`` (a node or a tool) as a user would."""
    script = Path(sys.executable).parent / name
    if script.is_file():
        return [str(script)]
    package = 'tools' if (REPO / 'bodyfit_ros' / 'tools' / f'{name}.py').is_file() else 'nodes'
    return [sys.executable, '-m', f'bodyfit_ros.{package}.{name}']


class NodeProcess:
    """A node executable running in its own process.

    Parameters
    ----------
    name : str
        Executable / module name (``'stereo_node'``).
    ros_args : list of str
        Arguments after ``--ros-args`` (``['-p', 'x:=1', '-r', '__ns:=/stereo']``).
    env : dict, optional
        Extra environment variables.
    args : list of str, optional
        Arguments before ``--ros-args`` (a tool's, e.g. ``play_bag``'s bag and options).
    """

    def __init__(self, name: str, ros_args: list[str] | None = None,
                 env: dict | None = None, args: list[str] | None = None):
        self.name = name
        self.command = node_command(name) + list(args or ()) + (
            ['--ros-args', *ros_args] if ros_args else [])
        environ = self.child_env()
        environ.update(env or {})
        self._log = tempfile.NamedTemporaryFile('w+b', prefix=f'{name}-', suffix='.log',
                                                delete=False)
        self.process = subprocess.Popen(self.command, stdout=self._log,
                                        stderr=subprocess.STDOUT, env=environ, cwd=REPO)

    @staticmethod
    def child_env() -> dict:
        """The environment for a child ROS process (same domain, its own bootstrap)."""
        environ = dict(os.environ)
        environ.pop('_ROS_WHEELS_BOOTSTRAP_COMPLETE', None)
        environ['PYTHONUNBUFFERED'] = '1'
        environ['RCUTILS_LOGGING_BUFFERED_STREAM'] = '0'
        environ.setdefault('PYTHONPATH', str(REPO))
        return environ

    def output(self) -> str:
        """Everything the node printed so far."""
        return Path(self._log.name).read_text(errors='replace')

    def wait_output(self, text: str, timeout_s: float = 20.0) -> bool:
        """Wait until ``text`` appears in the output (False on timeout or exit)."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if text in self.output():
                return True
            if self.process.poll() is not None:
                return text in self.output()
            time.sleep(0.05)
        return False

    def stop(self, timeout_s: float = 15.0) -> int:
        """SIGINT, then wait; SIGTERM only if it does not exit. Returns the exit code."""
        if self.process.poll() is None:
            self.process.send_signal(signal.SIGINT)
            try:
                self.process.wait(timeout_s)
            except subprocess.TimeoutExpired:
                self.process.terminate()
                self.process.wait(timeout_s)
        self._log.close()
        return self.process.returncode

    def __enter__(self) -> NodeProcess:
        return self

    def __exit__(self, *exc) -> None:
        self.stop()


class Echo:
    """``topic_echo.py`` (the ``ros2 topic echo`` role) in its own process.

    Its JSON lines are parsed on demand (:meth:`messages`).
    """

    def __init__(self, *specs: str, transient_local: bool = False):
        env = dict(os.environ)
        env.pop('_ROS_WHEELS_BOOTSTRAP_COMPLETE', None)
        env['PYTHONUNBUFFERED'] = '1'
        env.setdefault('PYTHONPATH', str(REPO))
        self._out = tempfile.NamedTemporaryFile('w+b', prefix='echo-', suffix='.log',
                                                delete=False)
        command = [sys.executable, str(ECHO), *specs]
        if transient_local:
            command.append('--transient-local')
        self.process = subprocess.Popen(command, stdout=self._out, stderr=subprocess.STDOUT,
                                        env=env, cwd=REPO)
        assert wait_until(lambda: 'ready' in self.text(), 30), self.text()

    def text(self) -> str:
        return Path(self._out.name).read_text(errors='replace')

    def messages(self, topic: str | None = None) -> list[dict]:
        out = []
        for line in self.text().splitlines():
            if line.startswith('{'):
                try:
                    msg = json.loads(line)
                except json.JSONDecodeError:
                    continue  # a line being written
                if topic is None or msg['topic'] == topic:
                    out.append(msg)
        return out

    def stop(self) -> int:
        if self.process.poll() is None:
            self.process.send_signal(signal.SIGINT)
            try:
                self.process.wait(15)
            except subprocess.TimeoutExpired:
                self.process.terminate()
                self.process.wait(15)
        self._out.close()
        return self.process.returncode


def track_bag_keypoints(bag: Path, clicks: Path, output: Path,
                        stop: int | None = None) -> dict:
    """``track_bag``'s keypoints of a bag (run as a user would, into ``output``).

    Returns
    -------
    dict
        Left image stamp (ns) → keypoints, ndarray shape (15, 3), metres.
    """
    from bodyfit_ros.tools.evaluate import read_keypoints_csv

    env = {k: v for k, v in os.environ.items() if k != '_ROS_WHEELS_BOOTSTRAP_COMPLETE'}
    env.setdefault('PYTHONPATH', str(REPO))
    command = [*node_command('track_bag'), str(bag), '--init-clicks', str(clicks),
               '--output', str(output), '-q']
    if stop is not None:
        command += ['--stop', str(stop)]
    result = subprocess.run(command, capture_output=True, text=True, timeout=900, env=env)
    assert result.returncode == 0, result.stderr
    table = read_keypoints_csv(output / 'keypoints.csv')
    return {int(s): table.points[k] for k, s in enumerate(table.stamps)}


class TestNode:
    """An rclpy node in the test process, spun by a background thread.

    Use as a context manager; it owns its own rclpy context.
    """

    __test__ = False  # a helper, not a pytest test class

    def __init__(self, name: str = 'bodyfit_test', namespace: str = ''):
        from bodyfit_ros.ros.fastdds import use_large_message_profile

        use_large_message_profile()
        import rclpy
        from rclpy.context import Context
        from rclpy.executors import SingleThreadedExecutor

        self.context = Context()
        rclpy.init(context=self.context)
        self.node = rclpy.create_node(name, namespace=namespace, context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self._stop = False
        self._thread = threading.Thread(target=self._spin, daemon=True)
        self._thread.start()

    def _spin(self) -> None:
        while not self._stop and self.context.ok():
            try:
                self.executor.spin_once(timeout_sec=0.02)
            except Exception:  # noqa: BLE001 - shutting down
                if self._stop:
                    return

    def collect(self, msg_type, topic: str, qos=None) -> list:
        """Subscribe and gather every message received into the returned list."""
        from bodyfit_ros.ros.qos import make_qos

        box: list = []
        self.node.create_subscription(msg_type, topic, box.append,
                                      qos or make_qos('reliable', 50))
        return box

    def publisher(self, msg_type, topic: str, qos=None):
        """A publisher (reliable, depth 10 by default)."""
        from bodyfit_ros.ros.qos import make_qos

        return self.node.create_publisher(msg_type, topic, qos or make_qos('reliable', 10))

    def wait_for_subscribers(self, publishers, timeout_s: float = 20.0, count: int = 1) -> bool:
        """Wait until every publisher has at least ``count`` matched subscriptions."""
        return wait_until(lambda: all(p.get_subscription_count() >= count
                                      for p in publishers), timeout_s)

    def close(self) -> None:
        """Stop spinning and shut the context down."""
        self._stop = True
        self._thread.join(5.0)
        self.node.destroy_node()
        self.context.try_shutdown()

    def __enter__(self) -> TestNode:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def wait_until(predicate: Callable[[], bool], timeout_s: float = 10.0,
               period_s: float = 0.02) -> bool:
    """Poll ``predicate`` until it holds or the timeout passes."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(period_s)
    return bool(predicate())
