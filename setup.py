"""ament_python build of bodyfit_ros (``colcon build`` and ``pip install -e .`` both use it)."""

from glob import glob

from setuptools import find_packages, setup

package_name = 'bodyfit_ros'

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(include=[package_name, package_name + '.*']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
        ('share/' + package_name + '/config', glob('config/*')),
        ('share/' + package_name + '/launch', glob('launch/*.launch.py')),
    ],
    package_data={package_name: ['data/*']},
    install_requires=['setuptools'],
    zip_safe=False,
    maintainer='bodyfit_ros developers',
    maintainer_email='dev@bodyfit-ros.invalid',
    description='Body shape and motion from stereo: metaballs fitted by weighted LM.',
    license='Apache-2.0',
    entry_points={
        'console_scripts': [
            'stereo_node = bodyfit_ros.nodes.stereo_node:main',
            'silhouette_node = bodyfit_ros.nodes.silhouette_node:main',
            'tracker_node = bodyfit_ros.nodes.tracker_node:main',
            'pipeline = bodyfit_ros.nodes.pipeline:main',
            'play_bag = bodyfit_ros.tools.play_bag:main',
            'evaluate = bodyfit_ros.tools.evaluate:main',
            'make_demo_bag = bodyfit_ros.tools.make_demo_bag:main',
            'model_demo = bodyfit_ros.tools.model_demo:main',
            'track_bag = bodyfit_ros.tools.track_bag:main',
            'refine_shape = bodyfit_ros.tools.refine_shape:main',
        ],
    },
)
