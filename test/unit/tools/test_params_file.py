"""Tracker settings from a ROS parameters file, read without ROS."""

import pytest

from bodyfit_ros.errors import InputError
from bodyfit_ros.fit.frame import FrameConfig
from bodyfit_ros.fit.tracker import TrackerConfig
from bodyfit_ros.params_file import read_node_parameters
from bodyfit_ros.settings import config_from


def test_the_bundled_file_gives_the_defaults(repo_root):
    values = read_node_parameters(repo_root / 'config' / 'bodyfit.yaml', 'tracker_node')
    assert 'tracker.max_iterations' in values and 'frame.max_points' in values
    assert config_from(TrackerConfig, values, 'tracker') == TrackerConfig()
    assert config_from(FrameConfig, values, 'frame') == FrameConfig()


def test_sections_are_found_by_node_name_and_nested_groups_flattened(tmp_path):
    path = tmp_path / 'params.yaml'
    path.write_text('/**/stereo_node:\n  ros__parameters:\n    tracker:\n'
                    '      max_iterations: 99\n'
                    '/robot/tracker_node:\n  ros__parameters:\n    tracker:\n'
                    '      max_iterations: 4\n      point_sigma_m: 1\n'
                    '    frame.max_points: 500\n    init.clicks_file: ""\n')
    values = read_node_parameters(path, 'tracker_node')
    assert values == {'tracker.max_iterations': 4, 'tracker.point_sigma_m': 1,
                      'frame.max_points': 500, 'init.clicks_file': ''}
    tracker = config_from(TrackerConfig, values, 'tracker')
    assert tracker.max_iterations == 4
    assert tracker.point_sigma_m == 1.0 and isinstance(tracker.point_sigma_m, float)
    assert config_from(FrameConfig, values, 'frame').max_points == 500


def test_a_file_without_the_nodes_section_is_refused_naming_what_it_has(tmp_path):
    path = tmp_path / 'params.yaml'
    path.write_text('/**/stereo_node:\n  ros__parameters:\n    min_disparity: 0\n'
                    'tracker:\n  ros__parameters:\n    x: 1\n')
    with pytest.raises(InputError, match=r'no section for node tracker_node \(sections: '
                       r'/\*\*/stereo_node, tracker\)$'):
        read_node_parameters(path, 'tracker_node')
    path.write_text('{}\n')
    with pytest.raises(InputError, match=r'sections: none'):
        read_node_parameters(path, 'tracker_node')


def test_wildcard_sections_apply_under_the_nodes_own(tmp_path):
    path = tmp_path / 'params.yaml'
    path.write_text('/**:\n  ros__parameters:\n    use_sim_time: true\n'
                    '    tracker.max_iterations: 7\n    anything.else: 1\n'
                    '/**/tracker_node:\n  ros__parameters:\n    tracker.max_iterations: 4\n')
    values = read_node_parameters(path, 'tracker_node', known={'tracker.max_iterations'})
    assert values == {'use_sim_time': True, 'tracker.max_iterations': 4, 'anything.else': 1}
    only_wildcard = tmp_path / 'all.yaml'
    only_wildcard.write_text('/**:\n  ros__parameters:\n    use_sim_time: true\n')
    assert read_node_parameters(only_wildcard, 'tracker_node') == {'use_sim_time': True}


def test_parameters_the_node_does_not_know_are_refused(tmp_path):
    path = tmp_path / 'params.yaml'
    path.write_text('/**/tracker_node:\n  ros__parameters:\n    tracker:\n'
                    '      max_iteration: 4\n    sync.tolerance_ms: 2.0\n    typo.x: 1\n')
    known = {'tracker.max_iterations', 'sync.tolerance_ms'}
    with pytest.raises(InputError, match=r'unknown tracker_node parameters: '
                       r'tracker\.max_iteration, typo\.x$'):
        read_node_parameters(path, 'tracker_node', known)
    assert read_node_parameters(path, 'tracker_node')['typo.x'] == 1   # unchecked


def test_track_bag_checks_the_params_file_against_tracker_node(tmp_path, repo_root):
    from types import SimpleNamespace

    from bodyfit_ros.tools.bag_track import driver_config

    args = SimpleNamespace(background_frames=None, point_residual=None, no_silhouettes=False,
                           params_file=repo_root / 'config' / 'bodyfit.yaml')
    config = driver_config(args).tracking
    assert config.tracker == TrackerConfig() and config.frame == FrameConfig()
    path = tmp_path / 'params.yaml'
    path.write_text('/**/stereo_node:\n  ros__parameters:\n    min_disparity: 0\n')
    with pytest.raises(InputError, match='no section for node tracker_node'):
        driver_config(SimpleNamespace(**{**vars(args), 'params_file': path}))
    path.write_text('/**/tracker_node:\n  ros__parameters:\n    tracker.max_iteratons: 3\n')
    with pytest.raises(InputError, match='unknown tracker_node parameters: '
                       'tracker.max_iteratons'):
        driver_config(SimpleNamespace(**{**vars(args), 'params_file': path}))
    path.write_text('/**/tracker_node:\n  ros__parameters:\n    tracker.cost_tol: 2.0\n')
    with pytest.raises(InputError, match=r'tracker.cost_tol = 2.0 is above its maximum 1.0'):
        driver_config(SimpleNamespace(**{**vars(args), 'params_file': path}))


def test_bad_files_and_unknown_settings_are_input_errors(tmp_path):
    with pytest.raises(InputError, match='cannot read'):
        read_node_parameters(tmp_path / 'missing.yaml', 'tracker_node')
    binary = tmp_path / 'binary.yaml'
    binary.write_bytes(b'\xff\xfe\x00tracker')
    with pytest.raises(InputError, match='not a text file'):
        read_node_parameters(binary, 'tracker_node')
    bad = tmp_path / 'bad.yaml'
    bad.write_text('a: [')
    with pytest.raises(InputError, match='not valid YAML'):
        read_node_parameters(bad, 'tracker_node')
    bad.write_text('- 1\n- 2\n')
    with pytest.raises(InputError, match='maps node names'):
        read_node_parameters(bad, 'tracker_node')
    bad.write_text('tracker_node:\n  parameters: {}\n')
    with pytest.raises(InputError, match='no ros__parameters'):
        read_node_parameters(bad, 'tracker_node')
    with pytest.raises(InputError, match='unknown tracker.\\* parameters: '
                       'tracker.no_such_setting'):
        config_from(TrackerConfig, {'tracker.no_such_setting': 1}, 'tracker')
    with pytest.raises(InputError, match='frame.\\* parameters'):
        config_from(FrameConfig, {'frame.no_such_setting': 1}, 'frame')
    with pytest.raises(InputError, match='frame.min_depth_m must be a number'):
        config_from(FrameConfig, {'frame.min_depth_m': 'near'}, 'frame')
