"""The compiled field kernel agrees with the former numpy implementation (the oracle).

:meth:`BodyModel.evaluate` runs :func:`bodyfit_ros.model.field_kernel.evaluate_points`;
:func:`model_reference.reference_evaluate` is the numpy code it replaced. They sum in
other orders, so they agree to rounding: every entry within ``1e-9`` of the largest
magnitude of its array (a pose-Jacobian entry is a difference of terms of about
``|x| |grad F|``, so entries near zero carry that much absolute rounding).
"""

import numpy as np
import pytest
from model_helpers import near_skin_points, random_pose, random_shape
from model_reference import reference_evaluate, reference_forward

from bodyfit_ros.fit.keypoint_fit import fit_to_keypoints
from bodyfit_ros.keypoints import KEYPOINT_NAMES
from bodyfit_ros.model import field_kernel, kinematics_kernel
from bodyfit_ros.synth.config import SequenceConfig
from bodyfit_ros.synth.render import StereoRenderer

RELATIVE_TOLERANCE = 1e-9
FLAGS = [(True, True, True), (True, True, False), (False, True, False), (True, False, False),
         (False, False, False), (False, False, True)]
NAMES = ('F', 'dF_dx', 'dF_dpose', 'dF_dshape')


def assert_agree(got, want, tolerance=RELATIVE_TOLERANCE):
    for name in NAMES:
        a, b = getattr(got, name), getattr(want, name)
        assert (a is None) == (b is None), name
        if a is None:
            continue
        assert a.shape == b.shape, name
        scale = float(np.abs(b).max()) if b.size else 0.0
        err = float(np.abs(a - b).max()) if b.size else 0.0
        assert err <= tolerance * max(scale, 1e-300), (name, err, scale)


@pytest.mark.parametrize('seed', range(5))
def test_kernel_agrees_with_numpy_on_random_states(body, seed):
    rng = np.random.default_rng(100 + seed)
    pose = random_pose(body, rng)
    shape = random_shape(body, rng)
    points = near_skin_points(body, pose, shape, 1500, rng, spread=(0.2, 3.0))
    points = np.concatenate([points, rng.uniform(-3, 3, (100, 3)) + pose[:3]])   # far too
    for flags in FLAGS:
        assert_agree(body.evaluate(points, pose, shape, *flags),
                     reference_evaluate(body, points, pose, shape, *flags))


def test_kernel_agrees_with_numpy_on_a_rendered_frame(body):
    """Points of a rendered person (not the metaball model), the model fitted to its joints."""
    renderer = StereoRenderer(SequenceConfig())
    frame = renderer.render_frame(renderer.config.empty_frames + 3)
    view = renderer.views[0]
    t = frame.left_depth.reshape(-1).astype(float)
    hit = np.isfinite(t)
    points = view.origin + t[hit, None] * view.dirs[hit]
    assert len(points) > 500
    targets = dict(zip(KEYPOINT_NAMES, frame.keypoints, strict=True))
    pose, shape, _ = fit_to_keypoints(body, targets)
    for flags in FLAGS[:3]:
        got = body.evaluate(points, pose, shape, *flags)
        assert np.count_nonzero(got.F) > 0.5 * len(points)
        assert_agree(got, reference_evaluate(body, points, pose, shape, *flags))


def test_no_points_and_non_contiguous_points(body):
    rng = np.random.default_rng(7)
    pose, shape = random_pose(body, rng), random_shape(body, rng)
    empty = body.evaluate(np.zeros((0, 3)), pose, shape)
    assert empty.F.shape == (0,) and empty.dF_dpose.shape == (0, body.n_dof)
    assert empty.dF_dshape.shape == (0, body.n_shape)
    points = near_skin_points(body, pose, shape, 200, rng)
    strided = np.asfortranarray(points)[::2]
    assert_agree(body.evaluate(strided, pose, shape),
                 reference_evaluate(body, points[::2], pose, shape))


def test_compiled_kinematics_agree_with_numpy(body):
    rng = np.random.default_rng(11)
    poses = np.stack([random_pose(body, rng, scale=1.0) for _ in range(6)])
    scale = body._offset_scale(body.part_scales(random_shape(body, rng)))
    for q, offset_scale in ((poses, scale), (poses[:1], None)):
        R, t = body.skeleton.forward(q, offset_scale)
        R_ref, t_ref = reference_forward(body.skeleton, q, offset_scale)
        np.testing.assert_allclose(R, R_ref, rtol=0, atol=1e-12)
        np.testing.assert_allclose(t, t_ref, rtol=0, atol=1e-11)
    assert body.skeleton.forward(np.zeros((0, body.n_dof)))[0].shape == (0, body.n_dof, 3, 3)


def test_kernel_is_compiled_for_its_one_signature_only():
    assert len(field_kernel.evaluate_points.signatures) == 1
    with pytest.raises(TypeError):
        field_kernel.evaluate_points(np.zeros((2, 3), dtype=np.float32))
    assert len(kinematics_kernel.forward_kinematics.signatures) == 1
