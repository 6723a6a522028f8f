"""The compiled inside and interpenetration terms agree with their numpy predecessors."""

import fit_reference as reference
import numpy as np
from fit_helpers import facing_pose
from test_inside import P_LEFT, P_RIGHT, model_mask

from bodyfit_ros.fit.inside import InsideSilhouette, SilhouetteView
from bodyfit_ros.fit.interpenetration import Interpenetration


def assert_terms_agree(got, want, rtol=1e-9, atol=1e-9):
    np.testing.assert_allclose(got.residuals, want.residuals, rtol=rtol, atol=atol)
    np.testing.assert_array_equal(got.valid, want.valid)
    np.testing.assert_allclose(got.jac_pose, want.jac_pose, rtol=rtol,
                               atol=atol * max(1.0, np.abs(want.jac_pose).max()))
    if want.jac_shape is None:
        assert got.jac_shape is None
    else:
        # The shape columns are numpy, not compiled (their predecessors were zeros): the
        # central-difference tests of test_inside and test_interpenetration check them.
        assert got.jac_shape.shape == want.jac_shape.shape
    np.testing.assert_array_equal(got.active, want.active)


def inside_cases(body, rendered):
    """(term, body, pose, shape): silhouettes of shifted model poses, and the rendered."""
    rng = np.random.default_rng(31)
    for _ in range(4):
        pose = facing_pose(body, rng=rng, spread=0.12)
        shape = body.default_shape()
        drawn = pose.copy()
        drawn[:3] += rng.normal(0.0, 0.06, 3)           # partly outside the silhouettes
        views = tuple(SilhouetteView.from_mask(P, model_mask(body, drawn, shape, P))
                      for P in (P_LEFT, P_RIGHT))
        yield InsideSilhouette(views), body, pose, shape
    for term in rendered.terms:
        if isinstance(term, InsideSilhouette):
            for shift in (0.0, 0.05):
                pose = rendered.pose.copy()
                pose[0] += shift
                yield term, rendered.body, pose, rendered.shape


def test_inside_agrees_with_the_reference(body, rendered):
    outside = 0
    for term, case_body, pose, shape in inside_cases(body, rendered):
        for want_shape in (False, True):
            got = term.evaluate(case_body, pose, shape, want_shape)
            want = reference.inside_evaluate(term, case_body, pose, shape, want_shape)
            assert_terms_agree(got, want)
            outside += int(np.count_nonzero(got.residuals))
    assert outside > 50                                 # the cases have points outside


def test_interpenetration_agrees_with_the_reference(body, rendered):
    rng = np.random.default_rng(32)
    term = Interpenetration.for_body(body)
    inside = 0
    for _ in range(6):
        pose = facing_pose(body, rng=rng, spread=0.35)   # folded limbs: pairs inside
        for want_shape in (False, True):
            got = term.evaluate(body, pose, body.default_shape(), want_shape)
            want = reference.interpenetration_evaluate(term, body, pose, body.default_shape(),
                                                       want_shape)
            # |a| from A_j (c_i − c_j) here, from A_j c_i − A_j c_j there: the depths
            # agree to the rounding of ~3 m coordinates.
            assert_terms_agree(got, want, rtol=1e-9, atol=1e-12)
        inside += len(got.active)
    assert inside > 10
    for term in rendered.terms:
        if isinstance(term, Interpenetration):
            got = term.evaluate(rendered.body, rendered.pose, rendered.shape, False)
            want = reference.interpenetration_evaluate(term, rendered.body, rendered.pose,
                                                       rendered.shape, False)
            assert_terms_agree(got, want, rtol=1e-9, atol=1e-12)
