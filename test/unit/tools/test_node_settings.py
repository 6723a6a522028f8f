"""The nodes' parameters and the offline driver's settings are one set of defaults."""

import pytest

from bodyfit_ros.driver import DriverConfig
from bodyfit_ros.errors import InputError
from bodyfit_ros.nodes import silhouette_node, stereo_node, tracker_node
from bodyfit_ros.tools.node_settings import driver_config_from_file


def defaults(module) -> dict:
    return {p.name: p.default for p in module.PARAMS}


def test_each_nodes_defaults_are_the_drivers_defaults():
    config = DriverConfig()
    assert stereo_node.stereo_stage_config_from(defaults(stereo_node)) == config.stereo
    assert silhouette_node.silhouette_config_from(defaults(silhouette_node)) == \
        config.silhouettes
    assert tracker_node.tracking_config_from(defaults(tracker_node)) == config.tracking
    assert defaults(tracker_node)['silhouettes.enabled'] == config.use_silhouettes


def test_the_bundled_params_file_gives_the_default_driver(repo_root):
    assert driver_config_from_file(repo_root / 'config' / 'bodyfit.yaml') == DriverConfig()


def test_a_params_file_sets_each_stage(tmp_path):
    path = tmp_path / 'params.yaml'
    path.write_text('/**/tracker_node:\n  ros__parameters:\n    tracker.max_iterations: 4\n'
                    '    floor.remove: true\n'
                    '/**/stereo_node:\n  ros__parameters:\n    subpixel.enabled: false\n'
                    '    disparity_range: 32\n'
                    '/**/silhouette_node:\n  ros__parameters:\n'
                    '    background.learn_frames: 5\n    cleanup.open_radius_px: 2\n')
    config = driver_config_from_file(path)
    assert config.tracking.tracker.max_iterations == 4 and config.tracking.floor.remove
    assert not config.stereo.refine_subpixel and config.stereo.matcher.disparity_range == 32
    assert config.silhouettes.background.learn_frames == 5
    assert config.silhouettes.cleanup.open_radius_px == 2


@pytest.mark.parametrize('text, message', [
    ('/**/other_node:\n  ros__parameters:\n    x: 1\n', 'no section for node tracker_node'),
    ('/**/tracker_node:\n  ros__parameters:\n    tracker.nope: 1\n', 'tracker.nope'),
    ('/**/tracker_node:\n  ros__parameters:\n    tracker.max_iterations: 1\n'
     '/**/stereo_node:\n  ros__parameters:\n    subpixel.typo: 1\n', 'subpixel.typo'),
    ('/**/tracker_node:\n  ros__parameters:\n    tracker.max_iterations: 0\n',
     'tracker.max_iterations'),
    ('/**/tracker_node:\n  ros__parameters:\n    tracker.max_iterations: 1\n'
     '/**/silhouette_node:\n  ros__parameters:\n    background.learn_frames: 0\n',
     'background.learn_frames'),
])
def test_bad_params_files_are_refused_with_one_line(tmp_path, text, message):
    path = tmp_path / 'params.yaml'
    path.write_text(text)
    with pytest.raises(InputError, match=message.replace('.', r'\.')) as caught:
        driver_config_from_file(path)
    assert '\n' not in str(caught.value)


def test_a_wildcard_section_reaches_a_stage_without_its_own_section(tmp_path):
    path = tmp_path / 'params.yaml'
    path.write_text('/**:\n  ros__parameters:\n    subpixel.enabled: false\n'
                    '/**/tracker_node:\n  ros__parameters:\n    tracker.max_iterations: 4\n')
    config = driver_config_from_file(path)
    assert not config.stereo.refine_subpixel
    assert config.tracking.tracker.max_iterations == 4
