"""The animation-model files ``refine_shape`` writes (DESIGN.md §5).

``model.yaml`` (per-part width and length coefficients, the resulting segment and bone
lengths in metres), ``body.urdf`` (:func:`bodyfit_ros.model.io.to_urdf`), ``motion.bvh``
(:func:`bodyfit_ros.model.bvh.write_bvh`), ``body.ply`` (the rest-pose skin,
:func:`bodyfit_ros.model.mesh.skin_mesh`) and ``refined/`` (a rosbag2 MCAP bag of one
``sensor_msgs/JointState`` per frame, stamped with the input stamps).
"""

from pathlib import Path

import numpy as np
import yaml

from bodyfit_ros.atomic import write_text_atomic
from bodyfit_ros.model.bvh import write_bvh
from bodyfit_ros.model.io import write_urdf
from bodyfit_ros.model.mesh import skin_mesh, write_ply
from bodyfit_ros.tools.bagio import write_joint_states

#: ``format`` of model.yaml.
MODEL_FORMAT = 'bodyfit_refined_shape'
#: Topic of the refined bag.
JOINT_STATES_TOPIC = '/joint_states'


def model_document(body, shape, tracked_shape=None) -> dict:
    """model.yaml's content.

    ``parts`` maps each part to its ``width`` and ``length`` coefficient (1 = default
    body); ``segment_lengths_m`` holds the rest-pose distances of
    :data:`bodyfit_ros.keypoints.SEGMENTS` (the key of a truth ``shape.yaml``, so the
    evaluator reads it too); ``bone_lengths_m`` every scaled joint offset.
    """
    B = body.n_parts
    shape = body.check_shape(shape)

    def parts(values):
        return {name: {'width': round(float(values[b]), 6),
                       'length': round(float(values[B + b]), 6)}
                for b, name in enumerate(body.part_names)}

    document = {
        'format': MODEL_FORMAT, 'version': 1,
        'parts': parts(shape),
        'segment_lengths_m': {k: round(v, 6) for k, v in body.segment_lengths(shape).items()},
        'bone_lengths_m': {name: round(float(v), 6) for name, v in
                           zip(body.dof_names, body.bone_lengths(shape), strict=True) if v > 0},
    }
    if tracked_shape is not None:
        document['tracked'] = {
            'parts': parts(body.check_shape(tracked_shape)),
            'segment_lengths_m': {k: round(v, 6) for k, v in
                                  body.segment_lengths(tracked_shape).items()}}
    return document


def frame_time_s(stamps_ns) -> float:
    """Median spacing of the stamps in seconds (1/15 s for fewer than two)."""
    stamps = np.asarray(stamps_ns, dtype=np.int64)
    if len(stamps) < 2:
        return 1.0 / 15.0
    step = float(np.median(np.diff(stamps))) / 1e9
    return step if step > 0 else 1.0 / 15.0


def write_model_files(out: Path, body, shape, poses, stamps_ns, tracked_shape=None,
                      frame_id: str = '') -> None:
    """Write model.yaml, body.urdf, motion.bvh, body.ply and refined/ into ``out``.

    Parameters
    ----------
    out : Path
        The (temporary) output directory.
    body : BodyModel
    shape : ndarray, shape (n_shape,)
    poses : ndarray, shape (F, n_dof)
        One pose per frame with a pose, in order.
    stamps_ns : sequence of int, length F
        The frames' input stamps.
    tracked_shape : ndarray, optional
        Also recorded in model.yaml (``tracked``).
    frame_id : str
        Header frame of the JointState messages.
    """
    out = Path(out)
    write_text_atomic(out / 'model.yaml', yaml.safe_dump(
        model_document(body, shape, tracked_shape), sort_keys=False))
    write_urdf(out / 'body.urdf', body, shape)
    write_bvh(out / 'motion.bvh', body, shape, poses, frame_time_s(stamps_ns))
    vertices, faces = skin_mesh(body, shape)
    write_ply(out / 'body.ply', vertices, faces)
    names = list(body.dof_names)
    write_joint_states(out / 'refined',
                       ((int(s), names, np.asarray(p, float)) for s, p in
                        zip(stamps_ns, poses, strict=True)),
                       topic=JOINT_STATES_TOPIC, frame_id=frame_id)
