"""A node's section of a ROS 2 parameters file, read without ROS.

The nodes declare their parameters from the core's settings
(:func:`bodyfit_ros.settings.params_of`); ``config/bodyfit.yaml`` lists them. The offline
tools read the same file (``track_bag --params-file``,
:mod:`bodyfit_ros.tools.node_settings`) with the same checks, so a setting tuned on a bag
means the same live; :func:`bodyfit_ros.settings.config_from` turns values into configs.
"""

from pathlib import Path

from bodyfit_ros.errors import InputError
from bodyfit_ros.yaml_file import read_yaml

#: Section keys that apply to every node (ROS 2 wildcards).
WILDCARD_SECTIONS = ('/**',)


def _matches(key: str, node: str) -> bool:
    return key == node or key.endswith('/' + node)


def read_node_parameters(path, node: str, known=None, required: bool = True) -> dict:
    """One node's ``ros__parameters`` from a ROS 2 parameters file.

    The node's sections are those whose key is ``node``, ``/**/node`` or ends in
    ``/node`` (a namespaced node); a ``/**`` section (every node) applies too, under
    them. Later sections override earlier ones, as with ``--params-file``; nested
    parameter groups are flattened to dotted names.

    Parameters
    ----------
    path : str or Path
    node : str
        Node name, e.g. ``tracker_node``.
    known : set of str, optional
        The node's parameter names: a key of the node's own sections not among them is
        refused (ROS would ignore it silently). Keys of ``/**`` sections, meant for every
        node, are not checked.
    required : bool
        Refuse a file without a section for the node (else: no values).

    Returns
    -------
    dict of str to value

    Raises
    ------
    InputError
        The file is missing, is not YAML or not a parameters file, has no section for
        the node (the message lists the sections it has), or sets parameters the node
        does not have (the message names them).
    """
    path = Path(path)
    document = read_yaml(path, 'parameters file')
    if not isinstance(document, dict):
        raise InputError(f'{path}: a parameters file maps node names to ros__parameters')
    wildcard, own = {}, {}
    found = False
    for key, section in document.items():
        name = str(key)
        is_wildcard = name in WILDCARD_SECTIONS
        if not is_wildcard and not _matches(name, node):
            continue
        if not isinstance(section, dict) or not isinstance(section.get('ros__parameters'),
                                                           dict):
            raise InputError(f'{path}: section {name!r} has no ros__parameters mapping')
        values = _flattened(section['ros__parameters'])
        (wildcard if is_wildcard else own).update(values)
        found = True
    if not found and not required:
        return {}
    if not found:
        sections = ', '.join(str(k) for k in document) or 'none'
        raise InputError(f'{path}: no section for node {node} (sections: {sections})')
    if known is not None:
        unknown = sorted(set(own) - set(known))
        if unknown:
            raise InputError(f'{path}: unknown {node} parameters: {", ".join(unknown)}')
    return {**wildcard, **own}


def _flattened(mapping: dict, prefix: str = '') -> dict:
    out = {}
    for key, value in mapping.items():
        name = f'{prefix}{key}'
        if isinstance(value, dict):
            out.update(_flattened(value, name + '.'))
        else:
            out[name] = value
    return out
