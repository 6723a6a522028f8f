"""One declaration per setting: description, unit, range and choices (DESIGN.md §4).

A core config dataclass declares each field with :func:`setting` and calls
:func:`check_settings` from its ``__post_init__``::

    @dataclass(frozen=True)
    class FrameConfig:
        max_points: int = setting(4000, 'Stereo points kept per frame.', min=1)

        def __post_init__(self):
            check_settings(self)

From that one declaration :func:`params_of` derives the node parameters (a :class:`Param`
per setting, ``<prefix>.<field>``, nested configs as ``<prefix>.<field>.<sub>``),
:func:`config_from` builds the config back from parameter values (a params file offline,
the declared parameters live) with the same checks, and :func:`yaml_section` /
:func:`write_yaml_file` / :func:`check_yaml_file` keep ``config/bodyfit.yaml`` equal to
the declared defaults::

    python -m bodyfit_ros.settings --check config/bodyfit.yaml
    python -m bodyfit_ros.settings --write config/bodyfit.yaml

This module never imports ROS; :mod:`bodyfit_ros.ros.params` turns a :class:`Param` into a
``ParameterDescriptor`` and declares it.
"""

from __future__ import annotations

import dataclasses
import math
import numbers
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

from bodyfit_ros.atomic import write_text_atomic
from bodyfit_ros.errors import BodyfitError, InputError

#: The nodes whose parameters ``config/bodyfit.yaml`` holds, in file order (imported lazily
#: by :func:`node_sections`; each module has ``NODE_NAME`` and ``PARAMS``).
NODE_MODULES = ('bodyfit_ros.nodes.stereo_node', 'bodyfit_ros.nodes.silhouette_node',
                'bodyfit_ros.nodes.tracker_node')

#: The comment that opens a generated parameters file.
YAML_HEADER = (
    '# Defaults of every bodyfit_ros node, one section per node name; pass with\n'
    '#   ros2 run bodyfit_ros <node> --ros-args --params-file config/bodyfit.yaml\n'
    '# Keys are "/**/<node>" so the file applies in any namespace (e.g. __ns:=/stereo).\n'
    '# Generated from the declared parameters (python -m bodyfit_ros.settings --write FILE);\n'
    '# the unit tests check that every value equals the declared default.\n')


# -- declaring settings -----------------------------------------------------------------------
@dataclass(frozen=True)
class SettingSpec:
    """What a config field means and which values it takes.

    Attributes
    ----------
    description : str
        What it does (one sentence or two, without the unit).
    unit : str
        Unit of the value (``'metres'``, ``'pixels'``, ...); empty when it has none.
    min, max : int or float, optional
        Inclusive range (numbers only).
    choices : tuple, optional
        Allowed values (for a list setting: allowed items).
    runtime : bool
        Whether it may change while a node runs; False = start-up only (a read-only ROS
        parameter).
    """

    description: str
    unit: str = ''
    min: float | None = None
    max: float | None = None
    choices: tuple | None = None
    runtime: bool = True


def setting(default, description: str, *, unit: str = '', min=None, max=None, choices=None,
            runtime: bool = True):
    """A dataclass field declared with its description, unit and allowed values.

    Parameters
    ----------
    default : bool, int, float, str, list or tuple
        The default; its type is the setting's type (an int is accepted for a float).
        A list default becomes a ``default_factory`` (each instance gets a copy).
    description : str
        What it does, without the unit.
    unit : str, optional
        Unit of the value, e.g. ``'metres'``.
    min, max : int or float, optional
        Inclusive range.
    choices : sequence, optional
        Allowed values.
    runtime : bool, optional
        False: only settable at start-up (a read-only ROS parameter).

    Returns
    -------
    dataclasses.Field
        With ``metadata['setting']`` = the :class:`SettingSpec`.
    """
    if isinstance(default, bool) and (min is not None or max is not None):
        raise TypeError(f'setting {description!r}: a bool setting has no range')
    spec = SettingSpec(description, unit, min, max,
                       None if choices is None else tuple(choices), runtime)
    reason = _reason('default', default, default, spec.min, spec.max, spec.choices)
    if reason:
        raise TypeError(f'setting {description!r}: {reason}')
    metadata = {'setting': spec}
    if isinstance(default, list):
        items = tuple(default)
        return dataclasses.field(default_factory=lambda: list(items), metadata=metadata)
    return dataclasses.field(default=default, metadata=metadata)


def _default_of(f: dataclasses.Field):
    if f.default is not dataclasses.MISSING:
        return f.default
    if f.default_factory is not dataclasses.MISSING:
        return f.default_factory()
    raise TypeError(f'config field {f.name} has no default')


def _nested(f: dataclasses.Field, default) -> bool:
    """Whether a field holds a nested config dataclass (not a setting itself)."""
    return 'setting' not in f.metadata and dataclasses.is_dataclass(default) \
        and not isinstance(default, type)


def _range_text(lo, hi) -> str:
    return f'[{"-inf" if lo is None else lo}, {"inf" if hi is None else hi}]'


def _reason(name: str, value, default, lo, hi, choices) -> str | None:
    """None when ``value`` fits a setting of ``default``'s type, else a one-line reason."""
    if isinstance(default, bool):
        if not isinstance(value, bool):
            return f'{name} must be a bool, got {value!r}'
    elif isinstance(default, numbers.Integral):
        if isinstance(value, bool) or not isinstance(value, numbers.Integral):
            return f'{name} must be an int, got {value!r}'
    elif isinstance(default, numbers.Real):
        if isinstance(value, bool) or not isinstance(value, numbers.Real):
            return f'{name} must be a number, got {value!r}'
    elif isinstance(default, str):
        if not isinstance(value, str):
            return f'{name} must be a str, got {value!r}'
    elif isinstance(default, (list, tuple)):
        if not isinstance(value, (list, tuple)):
            return f'{name} must be a list, got {value!r}'
        if choices is not None:
            bad = [x for x in value if x not in choices]
            if bad:
                return f'{name} = {list(value)!r}: {bad!r} not among {list(choices)}'
        return None
    if isinstance(value, numbers.Real) and not isinstance(value, bool):
        if lo is not None and not value >= lo:
            return f'{name} = {value!r} is below its minimum {lo} (range {_range_text(lo, hi)})'
        if hi is not None and not value <= hi:
            return f'{name} = {value!r} is above its maximum {hi} (range {_range_text(lo, hi)})'
    if choices is not None and value not in choices:
        return f'{name} = {value!r} is not one of {list(choices)}'
    return None


def check_settings(instance) -> None:
    """Validate every setting of a config dataclass (call it from ``__post_init__``).

    Checks each :func:`setting` field's type (bool is not a number; an int is fine for a
    float), range and choices. A nested config field must hold an instance of its
    default's class (its own ``__post_init__`` checked its settings).

    Raises
    ------
    InputError
        One line naming the field, the value and what is allowed.
    """
    cls = type(instance).__name__
    for f in dataclasses.fields(instance):
        spec = f.metadata.get('setting')
        value = getattr(instance, f.name)
        if spec is None:
            default = _default_of(f)
            if _nested(f, default) and not isinstance(value, type(default)):
                raise InputError(f'{cls}.{f.name} must be a {type(default).__name__}, got '
                                 f'{type(value).__name__}')
            continue
        reason = _reason(f'{cls}.{f.name}', value, _default_of(f), spec.min, spec.max,
                         spec.choices)
        if reason:
            raise InputError(reason)


# -- parameters ------------------------------------------------------------------------------
@dataclass(frozen=True)
class Param:
    """One node parameter.

    Attributes
    ----------
    name : str
        Dotted name (``'qos.subscriber.depth'``).
    default : bool, int, float, str or list
        Default value; its type is the parameter's type.
    description : str
        What it does, with units.
    min, max : float or int, optional
        Inclusive range (numbers only).
    choices : tuple, optional
        Allowed values (strings or ints).
    read_only : bool
        Only settable at start-up (``--ros-args -p`` or a params file).
    """

    name: str
    default: object
    description: str
    min: float | None = None
    max: float | None = None
    choices: tuple | None = None
    read_only: bool = False

    def __post_init__(self):
        if isinstance(self.default, bool) and (self.min is not None or self.max is not None):
            raise InputError(f'{self.name}: a bool parameter has no range')
        message = self.check(self.default)
        if message:
            raise InputError(f'default of {message}')

    def check(self, value) -> str | None:
        """None when ``value`` is allowed, else a one-line reason naming the parameter."""
        return _reason(self.name, value, self.default, self.min, self.max, self.choices)

    def accept(self, value):
        """``value`` as this parameter takes it (an int for a float is a float).

        Raises
        ------
        InputError
            The value is not allowed (:meth:`check`'s reason).
        """
        if isinstance(self.default, float) and isinstance(value, int) \
                and not isinstance(value, bool):
            value = float(value)
        reason = self.check(value)
        if reason:
            raise InputError(reason)
        return value

    def help_line(self) -> str:
        """One line for ``--help``."""
        extra = []
        if self.min is not None or self.max is not None:
            extra.append(f'range {_range_text(self.min, self.max)}')
        if self.choices is not None:
            extra.append('one of ' + '|'.join(str(c) for c in self.choices))
        if self.read_only:
            extra.append('start-up only')
        tail = f' ({"; ".join(extra)})' if extra else ''
        return f'  {self.name} = {self.default!r}: {self.description}{tail}'


def _join(prefix: str, name: str) -> str:
    return f'{prefix}.{name}' if prefix else name


def _described(spec: SettingSpec) -> str:
    if not spec.unit:
        return spec.description
    return f'{spec.description.rstrip().rstrip(".")}, {spec.unit}.'


def params_of(config_cls, prefix: str) -> tuple[Param, ...]:
    """The node parameters of a config dataclass's settings.

    Parameters
    ----------
    config_cls : type
        A dataclass whose fields are :func:`setting` fields or nested config dataclasses.
    prefix : str
        Parameter group, e.g. ``'tracker'`` (empty: the bare field names).

    Returns
    -------
    tuple of Param
        ``<prefix>.<field>`` per setting in field order (a nested config's as
        ``<prefix>.<field>.<sub>``), default = the class's default, description with the
        unit appended, ``read_only = not runtime``.

    Raises
    ------
    TypeError
        A field is neither a setting nor a nested config (a programming error).
    """
    defaults = config_cls()
    out: list[Param] = []
    for f in dataclasses.fields(config_cls):
        if not f.init:
            continue
        name = _join(prefix, f.name)
        default = getattr(defaults, f.name)
        spec = f.metadata.get('setting')
        if spec is None:
            if not _nested(f, default):
                raise TypeError(f'{config_cls.__name__}.{f.name} is not declared with '
                                'bodyfit_ros.settings.setting()')
            out.extend(params_of(type(default), name))
            continue
        out.append(Param(name, list(default) if isinstance(default, tuple) else default,
                         _described(spec), min=spec.min, max=spec.max, choices=spec.choices,
                         read_only=not spec.runtime))
    return tuple(out)


def _cast(default, value):
    """An int given for a float setting becomes a float; a list for a tuple a tuple."""
    if isinstance(default, float) and isinstance(value, numbers.Integral) \
            and not isinstance(value, bool):
        return float(value)
    if isinstance(default, (list, tuple)) and isinstance(value, (list, tuple)):
        floats = bool(default) and all(isinstance(x, float) for x in default)
        items = [float(x) if floats and isinstance(x, numbers.Integral)
                 and not isinstance(x, bool) else x for x in value]
        return tuple(items) if isinstance(default, tuple) else items
    return value


def _build(config_cls, given: Mapping, prefix: str):
    defaults = config_cls()
    kwargs = {}
    for f in dataclasses.fields(config_cls):
        if not f.init:
            continue
        name = _join(prefix, f.name)
        default = getattr(defaults, f.name)
        if _nested(f, default):
            if any(k.startswith(name + '.') for k in given):
                kwargs[f.name] = _build(type(default), given, name)
        elif name in given:
            kwargs[f.name] = _cast(default, given[name])
    return config_cls(**kwargs)


def config_from(config_cls, values: Mapping, prefix: str):
    """A config dataclass from dotted parameter values.

    Parameters
    ----------
    config_cls : type
        A config dataclass (see :func:`params_of`).
    values : mapping of str to value
        Parameter values; only the keys under ``<prefix>.`` are used (all of them when
        ``prefix`` is empty), missing ones keep the class's defaults.
    prefix : str

    Returns
    -------
    config_cls instance

    Raises
    ------
    InputError
        Keys under the prefix that are no setting (``unknown tracker.* parameters:
        tracker.foo, tracker.bar``), a value of the wrong type or out of its range or
        choices (naming the parameter), or a combination the config refuses.
    """
    by_name = {p.name: p for p in params_of(config_cls, prefix)}
    head = prefix + '.' if prefix else ''
    given = {k: v for k, v in values.items() if k.startswith(head)}
    unknown = sorted(set(given) - set(by_name))
    if unknown:
        raise InputError(f'unknown {head}* parameters: {", ".join(unknown)}')
    for name, value in given.items():
        reason = by_name[name].check(value)
        if reason:
            raise InputError(reason)
    try:
        return _build(config_cls, given, prefix)
    except (BodyfitError, TypeError, ValueError) as err:
        raise InputError(f'{head}* parameters: {err}') from err


# -- parameters files -------------------------------------------------------------------------
def _yaml_value(v) -> str:
    """A YAML 1.1 scalar (PyYAML, the ROS 2 parameter loader) that reads back as ``v``."""
    if isinstance(v, bool):
        return 'true' if v else 'false'
    if isinstance(v, (list, tuple)):
        return '[' + ', '.join(_yaml_value(x) for x in v) + ']'
    if isinstance(v, float):
        if math.isnan(v):
            return '.nan'
        if math.isinf(v):
            return '.inf' if v > 0 else '-.inf'
        # YAML 1.1 reads 1e-06 as a string: the mantissa needs a dot.
        text = repr(v)
        return text.replace('e', '.0e', 1) if 'e' in text and '.' not in text else text
    if isinstance(v, int):
        return str(v)
    if isinstance(v, str):
        return "'" + v.replace("'", "''") + "'"
    raise TypeError(f'cannot write {v!r} as a parameter value')


def yaml_section(node_name: str, params: Sequence[Param]) -> str:
    """A node's section of a ROS 2 parameters file, with the declared defaults.

    Parameters
    ----------
    node_name : str
        E.g. ``'tracker_node'``; the section key is ``/**/<node_name>`` (any namespace).
    params : sequence of Param

    Returns
    -------
    str
        ``/**/<node>:`` / ``ros__parameters:`` and, per parameter, a ``# description``
        line and ``name: default``; floats are written so YAML 1.1 reads them back as
        floats (``1.0e-06``).
    """
    lines = [f'/**/{node_name}:', '  ros__parameters:']
    for p in params:
        lines += [f'    # {p.description}', f'    {p.name}: {_yaml_value(p.default)}']
    return '\n'.join(lines) + '\n'


def yaml_text(sections: Mapping[str, Sequence[Param]]) -> str:
    """The whole parameters file: :data:`YAML_HEADER` and one section per node."""
    return YAML_HEADER + ''.join(yaml_section(node, params)
                                 for node, params in sections.items())


def write_yaml_file(path, sections: Mapping[str, Sequence[Param]]) -> Path:
    """Write a parameters file of the declared defaults (atomically).

    Parameters
    ----------
    path : str or Path
    sections : mapping of node name to sequence of Param

    Returns
    -------
    Path
    """
    return write_text_atomic(path, yaml_text(sections))


def check_yaml_file(path, sections: Mapping[str, Sequence[Param]]) -> list[str]:
    """How a parameters file differs from the declared defaults.

    Parameters
    ----------
    path : str or Path
    sections : mapping of node name to sequence of Param

    Returns
    -------
    list of str
        One line per difference: a missing or extra section, a missing or undeclared
        parameter, a value (or its type) other than the default, and, when the values
        agree, text (comments, order) other than :func:`write_yaml_file` writes. Empty
        when the file is up to date.

    Raises
    ------
    InputError
        The file cannot be read or is not YAML.
    """
    from bodyfit_ros.yaml_file import read_yaml

    path = Path(path)
    document = read_yaml(path, 'parameters file')
    if not isinstance(document, dict):
        return [f'{path}: not a mapping of node sections']
    out = []
    expected = {f'/**/{node}': params for node, params in sections.items()}
    for key in document:
        if key not in expected:
            out.append(f'{path}: section {key} is not a declared node')
    for key, params in expected.items():
        section = document.get(key)
        values = section.get('ros__parameters') if isinstance(section, dict) else None
        if not isinstance(values, dict):
            out.append(f'{path}: no section {key} with ros__parameters')
            continue
        declared = {p.name: p.default for p in params}
        for name, default in declared.items():
            if name not in values:
                out.append(f'{key}: {name} is missing (default {default!r})')
            elif values[name] != default or type(values[name]) is not type(default):
                out.append(f'{key}: {name} = {values[name]!r}, declared default {default!r}')
        out += [f'{key}: {name} is not a declared parameter'
                for name in values if name not in declared]
    if not out and path.read_text(encoding='utf-8') != yaml_text(sections):
        out.append(f'{path}: values are the defaults, but comments or order differ from '
                   'the generated text')
    return out


def node_sections() -> dict[str, tuple[Param, ...]]:
    """Node name → declared parameters of every node in :data:`NODE_MODULES`."""
    import importlib

    sections = {}
    for name in NODE_MODULES:
        module = importlib.import_module(name)
        sections[module.NODE_NAME] = tuple(module.PARAMS)
    return sections


def main(argv=None) -> int:
    """``python -m bodyfit_ros.settings --check|--write FILE``."""
    import argparse
    import sys

    parser = argparse.ArgumentParser(
        prog='python -m bodyfit_ros.settings',
        description='Check or regenerate the parameters file of all bodyfit_ros nodes '
                    '(config/bodyfit.yaml) from the declared parameters.')
    mode = parser.add_mutually_exclusive_group(required=True)
    mode.add_argument('--check', action='store_true',
                      help='list how the file differs from the declared defaults (exit 1)')
    mode.add_argument('--write', action='store_true', help='(re)write the file')
    parser.add_argument('path', type=Path)
    args = parser.parse_args(argv)
    try:
        sections = node_sections()
        if args.write:
            write_yaml_file(args.path, sections)
            return 0
        differences = check_yaml_file(args.path, sections)
    except BodyfitError as err:
        sys.stderr.write(f'error: {err}\n')
        return 2
    for line in differences:
        sys.stderr.write(line + '\n')
    if differences:
        sys.stderr.write(f'regenerate: python -m bodyfit_ros.settings --write {args.path}\n')
    return 1 if differences else 0


if __name__ == '__main__':
    raise SystemExit(main())
