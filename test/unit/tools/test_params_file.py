"""Tracker settings from a ROS parameters file, read without ROS."""

import pytest

from bodyfit_ros.errors import InputError
from bodyfit_ros.fit.frame import FrameConfig
from bodyfit_ros.fit.tracker import TrackerConfig
from bodyfit_ros.params_file import (
    frame_config_from,
    read_node_parameters,
    tracker_config_from,
)


def test_the_bundled_file_gives_the_defaults(repo_root):
    values = read_node_parameters(repo_root / 'config' / 'bodyfit.yaml', 'tracker_node')
    assert 'tracker.max_iterations' in values and 'frame.max_points' in values
    assert tracker_config_from(values) == TrackerConfig()
    assert frame_config_from(values) == FrameConfig()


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
    tracker = tracker_config_from(values)
    assert tracker.max_iterations == 4
    assert tracker.point_sigma_m == 1.0 and isinstance(tracker.point_sigma_m, float)
    assert frame_config_from(values).max_points == 500
    assert read_node_parameters(path, 'silhouette_node') == {}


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
    with pytest.raises(InputError, match='tracker.\\* parameters'):
        tracker_config_from({'tracker.no_such_setting': 1})
    with pytest.raises(InputError, match='frame.\\* parameters'):
        frame_config_from({'frame.no_such_setting': 1})
