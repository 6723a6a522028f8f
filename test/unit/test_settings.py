"""Settings declared once: validation, parameters, configs from parameter values, YAML."""

import dataclasses
from dataclasses import dataclass, field

import pytest
import yaml

from bodyfit_ros.errors import InputError
from bodyfit_ros.fit.frame import FrameConfig
from bodyfit_ros.fit.tracker import TrackerConfig
from bodyfit_ros.settings import (
    Param,
    SettingSpec,
    check_settings,
    check_yaml_file,
    config_from,
    params_of,
    setting,
    write_yaml_file,
    yaml_section,
)
from bodyfit_ros.vision.disparity_silhouette import DisparitySilhouetteConfig
from bodyfit_ros.vision.silhouette import (
    CleanupConfig,
    ColorBackgroundConfig,
    DisparityForegroundConfig,
)
from bodyfit_ros.vision.stereo import StereoConfig
from bodyfit_ros.vision.subpixel import SubpixelConfig

CONFIGS = (TrackerConfig, FrameConfig, StereoConfig, SubpixelConfig, CleanupConfig,
           ColorBackgroundConfig, DisparityForegroundConfig, DisparitySilhouetteConfig)


@dataclass(frozen=True)
class Inner:
    gain: float = setting(1.5, 'Gain.', min=0.0, max=10.0)
    mode: str = setting('a', 'Mode.', choices=('a', 'b'))

    def __post_init__(self):
        check_settings(self)


@dataclass(frozen=True)
class Outer:
    count: int = setting(3, 'How many.', min=1, max=5)
    width_m: float = setting(0.5, 'Width.', unit='metres', min=0.0)
    enabled: bool = setting(True, 'On or off.', runtime=False)
    names: list = setting(['x', 'y'], 'Names.', choices=('x', 'y', 'z'))
    inner: Inner = field(default_factory=Inner)

    def __post_init__(self):
        check_settings(self)


def _flat(instance, prefix):
    """Dotted parameter values of a config instance (nested configs flattened)."""
    out = {}
    for f in dataclasses.fields(instance):
        value = getattr(instance, f.name)
        name = f'{prefix}.{f.name}' if prefix else f.name
        if dataclasses.is_dataclass(value):
            out.update(_flat(value, name))
        else:
            out[name] = list(value) if isinstance(value, tuple) else value
    return out


def test_a_setting_is_a_field_with_its_spec():
    f = {f.name: f for f in dataclasses.fields(Outer)}
    spec = f['width_m'].metadata['setting']
    assert spec == SettingSpec('Width.', 'metres', 0.0, None, None, True)
    assert f['enabled'].metadata['setting'].runtime is False
    assert Outer().names == ['x', 'y'] and Outer().names is not Outer().names
    with pytest.raises(dataclasses.FrozenInstanceError):
        spec.unit = 'feet'
    with pytest.raises(TypeError, match='no range'):
        setting(True, 'flag', min=0)
    with pytest.raises(TypeError, match='below its minimum'):
        setting(-1, 'count', min=0)


@pytest.mark.parametrize('kwargs,match', [
    ({'count': 0}, r'Outer.count = 0 is below its minimum 1 \(range \[1, 5\]\)'),
    ({'count': 6}, r'Outer.count = 6 is above its maximum 5'),
    ({'count': 2.0}, r'Outer.count must be an int, got 2.0'),
    ({'count': True}, r'Outer.count must be an int, got True'),
    ({'width_m': -0.1}, r'Outer.width_m = -0.1 is below its minimum 0.0'),
    ({'width_m': float('nan')}, r'Outer.width_m = nan is below'),
    ({'width_m': 'wide'}, r'Outer.width_m must be a number'),
    ({'width_m': False}, r'Outer.width_m must be a number, got False'),
    ({'enabled': 1}, r'Outer.enabled must be a bool, got 1'),
    ({'names': ['x', 'w']}, r"Outer.names = \['x', 'w'\]: \['w'\] not among"),
    ({'inner': {'gain': 1.0}}, r'Outer.inner must be a Inner, got dict'),
])
def test_bad_values_are_refused_naming_the_field_and_what_is_allowed(kwargs, match):
    with pytest.raises(InputError, match=match) as info:
        Outer(**kwargs)
    assert '\n' not in str(info.value)


def test_an_int_is_fine_for_a_float_and_nested_configs_check_themselves():
    assert Outer(width_m=2).width_m == 2
    with pytest.raises(InputError, match=r"Inner.mode = 'c' is not one of \['a', 'b'\]"):
        Outer(inner=Inner(mode='c'))


@pytest.mark.parametrize('config_cls', CONFIGS)
def test_every_field_of_the_core_configs_is_a_described_setting(config_cls):
    defaults = config_cls()
    for f in dataclasses.fields(config_cls):
        if dataclasses.is_dataclass(getattr(defaults, f.name)):
            continue
        spec = f.metadata['setting']
        assert spec.description.strip(), f.name
        default = getattr(defaults, f.name)
        if isinstance(default, (int, float)) and not isinstance(default, bool):
            assert spec.min is not None or spec.choices is not None, f.name
    assert params_of(config_cls, 'x')   # every field is a setting or a nested config


def test_params_of_names_units_ranges_and_nested_configs():
    params = {p.name: p for p in params_of(Outer, 'o')}
    assert list(params) == ['o.count', 'o.width_m', 'o.enabled', 'o.names', 'o.inner.gain',
                            'o.inner.mode']
    assert params['o.count'] == Param('o.count', 3, 'How many.', min=1, max=5)
    assert params['o.width_m'].description == 'Width, metres.'
    assert params['o.enabled'].read_only and not params['o.count'].read_only
    assert params['o.names'].default == ['x', 'y']
    assert params['o.inner.mode'].choices == ('a', 'b')
    assert [p.name for p in params_of(Inner, '')] == ['gain', 'mode']

    @dataclass(frozen=True)
    class Undeclared:
        x: int = 1

    with pytest.raises(TypeError, match='Undeclared.x is not declared'):
        params_of(Undeclared, 'u')


@pytest.mark.parametrize('config_cls', CONFIGS + (Outer,))
def test_defaults_to_parameter_values_and_back_give_the_same_config(config_cls):
    values = {p.name: p.default for p in params_of(config_cls, 'c')}
    assert config_from(config_cls, values, 'c') == config_cls()
    assert config_from(config_cls, {}, 'c') == config_cls()
    assert set(_flat(config_cls(), 'c')) == set(values)


def test_changed_values_round_trip_through_parameters():
    changed = Outer(count=5, width_m=3.0, enabled=False, names=['z'], inner=Inner(0.5, 'b'))
    values = _flat(changed, 'o')
    values['other.thing'] = 'ignored'          # not under the prefix
    assert config_from(Outer, values, 'o') == changed
    tracker = TrackerConfig(max_iterations=4, point_loss='huber', use_inside=False,
                            point_sigma_m=0.05)
    assert config_from(TrackerConfig, _flat(tracker, 'tracker'), 'tracker') == tracker
    disparity = DisparitySilhouetteConfig(disparity=DisparityForegroundConfig(margin_px=3.0),
                                          reach_px=30)
    values = _flat(disparity, 'd')
    assert values['d.disparity.margin_px'] == 3.0
    assert config_from(DisparitySilhouetteConfig, values, 'd') == disparity


def test_config_from_casts_ints_and_refuses_unknown_and_bad_values():
    config = config_from(Outer, {'o.width_m': 2, 'o.inner.gain': 3}, 'o')
    assert isinstance(config.width_m, float) and isinstance(config.inner.gain, float)
    with pytest.raises(InputError, match=r'^unknown o\.\* parameters: o\.bar, o\.foo$'):
        config_from(Outer, {'o.foo': 1, 'o.bar': 2, 'o.count': 2}, 'o')
    with pytest.raises(InputError, match=r'^unknown o\.\* parameters: o\.inner\.nope$'):
        config_from(Outer, {'o.inner.nope': 1}, 'o')
    with pytest.raises(InputError, match=r'^o\.count = 9 is above its maximum 5'):
        config_from(Outer, {'o.count': 9}, 'o')
    with pytest.raises(InputError, match=r'^o\.inner\.mode = .c. is not one of'):
        config_from(Outer, {'o.inner.mode': 'c'}, 'o')
    with pytest.raises(InputError, match=r'tracker\.max_iterations must be an int'):
        config_from(TrackerConfig, {'tracker.max_iterations': 2.5}, 'tracker')
    # a combination the config refuses (its own __post_init__), as one line
    with pytest.raises(InputError, match=r'^s\.\* parameters: p2 must be greater') as info:
        config_from(StereoConfig, {'s.p1': 100, 's.p2': 50}, 's')
    assert '\n' not in str(info.value)


def test_the_core_configs_keep_their_combination_checks():
    with pytest.raises(InputError, match='multiple of 16'):
        StereoConfig(disparity_range=50)
    with pytest.raises(InputError, match='StereoConfig.disparity_range = 8 is below'):
        StereoConfig(disparity_range=8)
    with pytest.raises(InputError, match='min_depth_m < max_depth_m'):
        DisparityForegroundConfig(min_depth_m=2.0, max_depth_m=1.0)
    with pytest.raises(InputError, match="TrackerConfig.point_kind = 'euclid' is not one"):
        TrackerConfig(point_kind='euclid')
    with pytest.raises(InputError, match='FrameConfig.max_points = 0 is below'):
        FrameConfig(max_points=0)


def test_yaml_section_writes_values_that_read_back_with_their_types():
    params = (Param('t.tiny', 1e-6, 'tiny'), Param('t.big', 2.5e20, 'big'),
              Param('t.list', [1e-7, 0.5], 'list'), Param('t.count', 3, 'count'),
              Param('t.name', "it's", 'a quote'), Param('t.empty', '', 'empty'),
              Param('t.far', float('inf'), 'far'), Param('t.flag', False, 'flag'))
    text = yaml_section('some_node', params)
    assert text.startswith('/**/some_node:\n  ros__parameters:\n    # tiny\n    t.tiny: 1.0e-06')
    values = yaml.safe_load(text)['/**/some_node']['ros__parameters']
    assert values == {p.name: p.default for p in params}
    assert all(type(values[p.name]) is type(p.default) for p in params)


def test_the_yaml_check_finds_every_kind_of_difference(tmp_path):
    sections = {'a_node': params_of(Outer, 'o'),
                'b_node': (Param('x', 1, 'x'), Param('y', 2.0, 'y'))}
    path = tmp_path / 'params.yaml'
    write_yaml_file(path, sections)
    assert check_yaml_file(path, sections) == []
    config = yaml.safe_load(path.read_text())
    assert config['/**/a_node']['ros__parameters']['o.inner.gain'] == 1.5
    text = path.read_text()
    path.write_text(text.replace('o.count: 3', 'o.count: 4').replace('    x: 1\n', ''))
    differences = check_yaml_file(path, sections)
    assert differences == ['/**/a_node: o.count = 4, declared default 3',
                           '/**/b_node: x is missing (default 1)']
    path.write_text(text.replace('o.width_m: 0.5', 'o.width_m: 0.5\n    o.extra: 1')
                    .replace('o.count: 3', 'o.count: 3.0') + '/**/c_node:\n  {}\n')
    differences = check_yaml_file(path, sections)
    assert any('section /**/c_node is not a declared node' in d for d in differences)
    assert '/**/a_node: o.extra is not a declared parameter' in differences
    assert '/**/a_node: o.count = 3.0, declared default 3' in differences   # its type
    path.write_text(text.replace('# Width, metres.', '# old text'))
    assert len(check_yaml_file(path, sections)) == 1      # values fine, comments stale
    path.write_text('/**/a_node:\n  ros__parameters: {}\n')
    assert f'{path}: no section /**/b_node with ros__parameters' in check_yaml_file(
        path, sections)
    with pytest.raises(InputError, match='cannot read'):
        check_yaml_file(tmp_path / 'missing.yaml', sections)
