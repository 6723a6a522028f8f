"""The tracked ``arms`` sequence the per-frame benchmarks share (not a benchmark itself).

``bench_tracker.py`` times every stage of its frames; ``bench_rays.py`` times the ray
terms on its last frame. Both start the track the same way, here.
"""

from dataclasses import replace

from bodyfit_ros.fit.pipeline import PipelineConfig, StereoTrackingPipeline
from bodyfit_ros.model.default_body import default_body
from bodyfit_ros.synth import MotionSegment, SequenceConfig, StereoRenderer
from bodyfit_ros.tools.synthetic_eval import simulated_clicks

#: Frames without a person before the clicked one (the silhouettes' background).
EMPTY_FRAMES = 2


def start_arms_track(frames: int, pipeline_config: PipelineConfig = PipelineConfig()):
    """Render the ``arms`` motion at 320×240, 15 fps, and start tracking it from clicks.

    The whole motion is played over ``frames`` tracked frames (fewer frames: faster
    motion). The track starts from simulated clicks (2 px noise, seed 0) on the first
    person frame.

    Parameters
    ----------
    frames : int
        Frames to track after the clicked one.
    pipeline_config : PipelineConfig
        Its ``background_frames`` is set to the empty frames rendered first.

    Returns
    -------
    pipeline : StereoTrackingPipeline
        Initialised on the clicked frame.
    to_track : list of SyntheticFrame
        The ``frames`` rendered frames after the clicked one.
    """
    config = SequenceConfig(motion=(MotionSegment('arms', (frames + 1) / 15.0),), fps=15,
                            empty_frames=EMPTY_FRAMES)
    renderer = StereoRenderer(config)
    pipeline = StereoTrackingPipeline(default_body(), *renderer.calibration,
                                      replace(pipeline_config,
                                              background_frames=EMPTY_FRAMES))
    rendered = [renderer.render_frame(i) for i in range(config.frame_count)]
    for frame in rendered[:EMPTY_FRAMES]:
        pipeline.process(frame.left_raw, frame.right_raw, frame.stamp_ns)
    first = rendered[EMPTY_FRAMES]
    pipeline.initialize_from_clicks(simulated_clicks(renderer, EMPTY_FRAMES, 2.0, 0),
                                    first.left_raw, first.right_raw, first.stamp_ns)
    return pipeline, rendered[EMPTY_FRAMES + 1:]
