"""The tracked ``arms`` sequence the per-frame benchmarks share (not a benchmark itself).

``bench_tracker.py`` times every stage of its frames; ``bench_rays.py`` times the ray
terms on its last frame. Both start the track the same way, here.
"""

from dataclasses import replace

from bodyfit_ros.driver import DriverConfig, StereoFrameDriver
from bodyfit_ros.model.default_body import default_body
from bodyfit_ros.synth import MotionSegment, SequenceConfig, StereoRenderer
from bodyfit_ros.tools.synthetic_eval import simulated_clicks

#: Frames without a person before the clicked one (the silhouettes' background).
EMPTY_FRAMES = 2


def start_arms_track(frames: int, driver_config: DriverConfig = DriverConfig()):
    """Render the ``arms`` motion at 320×240, 15 fps, and start tracking it from clicks.

    The whole motion is played over ``frames`` tracked frames (fewer frames: faster
    motion). The track starts from simulated clicks (2 px noise, seed 0) on the first
    person frame.

    Parameters
    ----------
    frames : int
        Frames to track after the clicked one.
    driver_config : DriverConfig
        Its silhouettes are set to the colour ``background`` learned from the empty frames
        rendered first (``background.learn_frames`` = those frames).

    Returns
    -------
    driver : StereoFrameDriver
        Initialised on the clicked frame.
    to_track : list of SyntheticFrame
        The ``frames`` rendered frames after the clicked one.
    """
    config = SequenceConfig(motion=(MotionSegment('arms', (frames + 1) / 15.0),), fps=15,
                            empty_frames=EMPTY_FRAMES)
    renderer = StereoRenderer(config)
    silhouettes = driver_config.silhouettes
    # the colour background of the empty frames (what ``auto`` settles on here), so that
    # the benchmarks can call its per-camera stages themselves
    driver_config = replace(driver_config, silhouettes=replace(
        silhouettes, method='background',
        background=replace(silhouettes.background, learn_frames=EMPTY_FRAMES)))
    driver = StereoFrameDriver(default_body(), *renderer.calibration, driver_config,
                               clicks=simulated_clicks(renderer, EMPTY_FRAMES, 2.0, 0))
    rendered = [renderer.render_frame(i) for i in range(config.frame_count)]
    for frame in rendered[:EMPTY_FRAMES + 1]:
        driver.process(frame.left_raw, frame.right_raw, frame.stamp_ns)
    return driver, rendered[EMPTY_FRAMES + 1:]
