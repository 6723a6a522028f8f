"""Throttled log, node parameter specs (and config/bodyfit.yaml), Fast DDS profiles."""

import xml.etree.ElementTree as ET
from dataclasses import replace

import pytest

from bodyfit_ros.errors import InputError
from bodyfit_ros.nodes import silhouette_node, stereo_node
from bodyfit_ros.ros import fastdds
from bodyfit_ros.ros.params import Param, descriptor, parameters_help
from bodyfit_ros.ros.throttle import ThrottledLog
from bodyfit_ros.settings import check_yaml_file, node_sections, params_of
from bodyfit_ros.vision.disparity_silhouette import DisparitySilhouetteConfig
from bodyfit_ros.vision.silhouette import CleanupConfig, ColorBackgroundConfig
from bodyfit_ros.vision.stereo import StereoConfig


class FakeLogger:
    def __init__(self):
        self.lines = []

    def warning(self, message):
        self.lines.append(('warning', message))

    def error(self, message):
        self.lines.append(('error', message))


def test_throttled_log_once_per_period_per_key():
    now = [0.0]
    logger = FakeLogger()
    log = ThrottledLog(logger, period_s=5.0, clock=lambda: now[0])
    assert log.warning('encoding', 'bad encoding')
    assert not log.warning('encoding', 'bad encoding')
    assert log.error('size', 'bad size')        # another key is independent
    now[0] = 5.1
    assert log.warning('encoding', 'bad encoding')
    assert logger.lines[-1] == ('warning', 'bad encoding [1 similar message(s) suppressed]')
    assert len(logger.lines) == 3


def test_param_specs_check_ranges_and_choices():
    p = Param('x', 1.0, 'x', min=0.0, max=2.0)
    assert p.check(1.5) is None
    assert 'above its maximum' in p.check(3.0)
    assert 'not one of' in Param('m', 'a', 'm', choices=('a', 'b')).check('c')
    assert 'must be a bool' in Param('b', True, 'b').check(1)
    with pytest.raises(InputError, match='default'):
        Param('y', 5, 'y', min=0, max=2)
    d = descriptor(p)
    assert d.floating_point_range[0].to_value == 2.0 and d.description == 'x'


def test_the_bundled_yaml_equals_the_declared_defaults(repo_root):
    sections = node_sections()
    assert list(sections) == ['stereo_node', 'silhouette_node', 'tracker_node']
    differences = check_yaml_file(repo_root / 'config' / 'bodyfit.yaml', sections)
    assert not differences, '\n'.join(differences + [
        'regenerate: python -m bodyfit_ros.settings --write config/bodyfit.yaml'])


@pytest.mark.parametrize('module', [stereo_node, silhouette_node])
def test_every_node_parameter_is_described_and_listed_in_help(module):
    for p in module.PARAMS:
        assert p.description and p.description[-1] in '.)', p.name
    assert all(p.name in parameters_help(module.PARAMS) for p in module.PARAMS)


def test_node_parameters_of_config_fields_come_from_the_settings():
    stereo = {p.name: p for p in stereo_node.PARAMS}
    matcher = {p.name: p for p in params_of(StereoConfig, '')}
    assert stereo['correlation_window_size'] == replace(matcher['block_size'],
                                                        name='correlation_window_size')
    assert stereo['speckle_size'] == matcher['speckle_size']
    silhouette = {p.name: p for p in silhouette_node.PARAMS}
    for config_cls, prefix in ((ColorBackgroundConfig, 'color'), (CleanupConfig, 'cleanup')):
        for p in params_of(config_cls, prefix):
            assert silhouette[p.name] == p
    assert silhouette['disparity.refine_edges'].read_only          # runtime=False
    values = {p.name: p.default for p in silhouette_node.PARAMS}
    color, disparity, cleanup = silhouette_node.configs_from(values)
    assert (color, cleanup) == (ColorBackgroundConfig(), CleanupConfig())
    assert disparity == DisparitySilhouetteConfig()
    values.update({'cleanup.max_components': 3, 'disparity.max_depth_m': 4.0,
                   'color.shadow_max_chroma': 0.05})
    color, disparity, cleanup = silhouette_node.configs_from(values)
    assert cleanup.max_components == 3 and color.shadow_max_chroma == 0.05
    assert disparity.disparity.max_depth_m == 4.0
    with pytest.raises(InputError, match='cleanup.min_area_fraction = 1.5 is above'):
        silhouette_node.configs_from({**values, 'cleanup.min_area_fraction': 1.5})


def test_stereo_node_defaults_make_a_valid_matcher():
    values = {p.name: p.default for p in stereo_node.PARAMS}
    config = stereo_node.stereo_config_from(values)
    assert config == StereoConfig(algorithm='sgbm', block_size=5)
    values.update(stereo_algorithm=0, correlation_window_size=15, full_dp=True)
    assert stereo_node.stereo_config_from(values).algorithm == 'bm'


def test_help_works_without_ros(capsys):
    with pytest.raises(SystemExit) as exit_info:
        stereo_node.main(['--help'])
    assert exit_info.value.code == 0
    out = capsys.readouterr().out
    assert 'usage' in out and 'sync.tolerance_ms' in out


def test_fastdds_profile_selection(repo_root):
    env = {}
    path, ours = fastdds.use_large_message_profile(env)
    assert ours and env['FASTRTPS_DEFAULT_PROFILES_FILE'] == path
    assert path == str(repo_root / 'config' / fastdds.PROFILE_NAME)
    user = {'FASTRTPS_DEFAULT_PROFILES_FILE': '/etc/mine.xml'}
    assert fastdds.use_large_message_profile(user) == ('/etc/mine.xml', False)
    assert user['FASTRTPS_DEFAULT_PROFILES_FILE'] == '/etc/mine.xml'


def test_fastdds_profile_is_well_formed(repo_root):
    root = ET.parse(repo_root / 'config' / fastdds.PROFILE_NAME).getroot()
    ns = {'f': 'http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles'}
    shm = root.find('.//f:transport_descriptor[f:type="SHM"]', ns)
    assert int(shm.find('f:segment_size', ns).text) >= 16 * 2**20
    participant = root.find('f:participant', ns)
    assert participant.get('is_default_profile') == 'true'


def test_tracker_node_declares_the_tracker_and_frame_settings():
    from bodyfit_ros.fit.frame import FrameConfig
    from bodyfit_ros.fit.tracker import TrackerConfig
    from bodyfit_ros.nodes import tracker_node

    declared = {p.name: p for p in tracker_node.PARAMS}
    for p in params_of(TrackerConfig, 'tracker') + params_of(FrameConfig, 'frame'):
        q = declared[p.name]
        assert (q.default, type(q.default), q.min, q.max, q.choices, q.read_only) == (
            p.default, type(p.default), p.min, p.max, p.choices, p.read_only), p.name
    assert {n for n in declared if n.startswith(('tracker.', 'frame.'))} == {
        p.name for p in params_of(TrackerConfig, 'tracker') + params_of(FrameConfig, 'frame')}
