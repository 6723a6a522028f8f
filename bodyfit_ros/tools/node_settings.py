"""The nodes' settings for the offline tools, from the same parameters file.

``track_bag --params-file F`` (and the other one-process tools) read the sections of
``stereo_node``, ``silhouette_node`` and ``tracker_node`` from ``F`` and turn them into
the driver's stage settings with the very functions the nodes use, so a file tuned
offline means the same live. The tracker_node section is required; a missing stereo or
silhouette section leaves that stage at its defaults; a key no node declares is refused.
"""

from pathlib import Path

from bodyfit_ros.driver import DriverConfig
from bodyfit_ros.errors import InputError
from bodyfit_ros.params_file import read_node_parameters

#: Parameters every ROS 2 node has (a params file may set them).
ROS_BUILTIN_PARAMS = frozenset({'use_sim_time'})


def node_values(path, node_module, required: bool = False) -> dict:
    """A node's parameter values: its declared defaults, overridden by the file's section.

    Parameters
    ----------
    path : str or Path
        ROS 2 parameters file.
    node_module : module
        The node's module (its ``NODE_NAME`` and ``PARAMS``).
    required : bool
        Refuse a file without a section for the node.

    Raises
    ------
    InputError
        No section (when required), or keys the node does not declare.
    """
    path = Path(path)
    values = {p.name: p.default for p in node_module.PARAMS}
    given = read_node_parameters(path, node_module.NODE_NAME,
                                 known=set(values) | ROS_BUILTIN_PARAMS, required=required)
    for spec in node_module.PARAMS:
        if spec.name in given:  # (the nodes' own checks: rclpy applies them live)
            try:
                values[spec.name] = spec.accept(given[spec.name])
            except InputError as err:
                raise InputError(f'{path}: {err}') from err
    return values


def driver_config_from_file(path) -> DriverConfig:
    """The one-process driver's settings from the three nodes' sections of a file."""
    from bodyfit_ros.nodes import silhouette_node, stereo_node, tracker_node

    tracker_values = node_values(path, tracker_node, required=True)
    return DriverConfig(
        stereo=stereo_node.stereo_stage_config_from(node_values(path, stereo_node)),
        silhouettes=silhouette_node.silhouette_config_from(node_values(path,
                                                                       silhouette_node)),
        tracking=tracker_node.tracking_config_from(tracker_values),
        use_silhouettes=bool(tracker_values['silhouettes.enabled']))
