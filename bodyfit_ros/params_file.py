"""The tracker's settings from ROS parameter values or a ROS parameters file, without ROS.

``tracker_node`` declares every :class:`~bodyfit_ros.fit.tracker.TrackerConfig` field as a
``tracker.<field>`` parameter and every :class:`~bodyfit_ros.fit.frame.FrameConfig` field
as ``frame.<field>``; ``config/bodyfit.yaml`` lists them. The offline tools read the same
file (``track_bag --params-file``), so a setting tuned on a bag means the same live.
"""

from pathlib import Path

from bodyfit_ros.errors import InputError
from bodyfit_ros.fit.frame import FrameConfig
from bodyfit_ros.fit.tracker import TrackerConfig
from bodyfit_ros.yaml_file import read_yaml


def _section(values: dict, prefix: str) -> dict:
    n = len(prefix) + 1
    return {k[n:]: v for k, v in values.items() if k.startswith(prefix + '.')}


def _typed(config_cls, kwargs: dict) -> dict:
    """Cast ints given for float fields (a params file may say ``1`` for ``1.0``)."""
    defaults = config_cls()
    return {k: (float(v) if isinstance(getattr(defaults, k, None), float)
                and not isinstance(v, bool) else v) for k, v in kwargs.items()}


def _config_from(config_cls, prefix: str, values: dict):
    try:
        return config_cls(**_typed(config_cls, _section(values, prefix)))
    except (TypeError, ValueError) as err:
        raise InputError(f'{prefix}.* parameters: {err}') from err


def tracker_config_from(values: dict) -> TrackerConfig:
    """The core's TrackerConfig from ``tracker.*`` parameter values (others ignored)."""
    return _config_from(TrackerConfig, 'tracker', values)


def frame_config_from(values: dict) -> FrameConfig:
    """The core's FrameConfig from ``frame.*`` parameter values (others ignored)."""
    return _config_from(FrameConfig, 'frame', values)


def read_node_parameters(path, node: str) -> dict:
    """One node's ``ros__parameters`` from a ROS 2 parameters file.

    The node's section is the first whose key is ``node``, ``/**/node`` or ends in
    ``/node`` (a namespaced node); nested parameter groups are flattened to dotted names,
    as ``--params-file`` does.

    Parameters
    ----------
    path : str or Path
    node : str
        Node name, e.g. ``tracker_node``.

    Returns
    -------
    dict of str to value
        Empty when the file has no section for the node.

    Raises
    ------
    InputError
        The file is missing, is not YAML, or is not a parameters file.
    """
    path = Path(path)
    document = read_yaml(path, 'parameters file')
    if not isinstance(document, dict):
        raise InputError(f'{path}: a parameters file maps node names to ros__parameters')
    for key, section in document.items():
        name = str(key)
        if name != node and not name.endswith('/' + node):
            continue
        if not isinstance(section, dict) or not isinstance(section.get('ros__parameters'),
                                                           dict):
            raise InputError(f'{path}: section {name!r} has no ros__parameters mapping')
        return _flattened(section['ros__parameters'])
    return {}


def _flattened(mapping: dict, prefix: str = '') -> dict:
    out = {}
    for key, value in mapping.items():
        name = f'{prefix}{key}'
        if isinstance(value, dict):
            out.update(_flattened(value, name + '.'))
        else:
            out[name] = value
    return out
