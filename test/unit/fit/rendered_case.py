"""One rendered, tracked frame's observation terms, for the kernels' agreement tests."""

from dataclasses import dataclass, replace

from bodyfit_ros.driver import DriverConfig, StereoFrameDriver
from bodyfit_ros.model.default_body import default_body
from bodyfit_ros.synth import MotionSegment, SequenceConfig, StereoRenderer
from bodyfit_ros.tools.synthetic_eval import simulated_clicks

EMPTY_FRAMES = 2


@dataclass(frozen=True)
class RenderedCase:
    """The tracker's body, state and terms on the first tracked frame of ``arms``."""

    body: object
    pose: object
    shape: object
    terms: list


def rendered_case() -> RenderedCase:
    """Render ``arms`` (320×240), start from clicks and track one frame."""
    config = SequenceConfig(motion=(MotionSegment('arms', 2 / 15.0),), fps=15,
                            empty_frames=EMPTY_FRAMES)
    renderer = StereoRenderer(config)
    base = DriverConfig()
    silhouettes = replace(base.silhouettes, background=replace(base.silhouettes.background,
                                                               learn_frames=EMPTY_FRAMES))
    driver = StereoFrameDriver(default_body(), *renderer.calibration,
                               replace(base, silhouettes=silhouettes),
                               clicks=simulated_clicks(renderer, EMPTY_FRAMES, 2.0, 0))
    rendered = [renderer.render_frame(i) for i in range(config.frame_count)]
    for frame in rendered[:EMPTY_FRAMES + 1]:
        driver.process(frame.left_raw, frame.right_raw, frame.stamp_ns)
    frame = rendered[EMPTY_FRAMES + 1]
    observations = driver.process(frame.left_raw, frame.right_raw,
                                  frame.stamp_ns).observations
    tracker = driver.tracker
    return RenderedCase(tracker.body, tracker._track.poses[-1], tracker.shape,
                        tracker.terms(observations))
