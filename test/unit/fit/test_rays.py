"""The compiled ray kernels agree with the numpy implementation they replaced."""

import fit_reference as reference
import numpy as np
from fit_helpers import facing_pose

from bodyfit_ros.fit.observations import SilhouetteObservations
from bodyfit_ros.fit.rays import (
    RayQuadratics,
    field_along_rays,
    newton_along_rays,
    ray_quadratics,
    search_along_rays,
)
from bodyfit_ros.vision.camera import Rays

#: Agreement of a kernel with the reference, relative (rounding: different sums).
RTOL = 1e-9


def random_rays(body, pose, shape, rng, count=300):
    """Rays from two camera centres 12 cm apart through points near the model."""
    ell = body.metaball_ellipsoids(pose, shape)
    targets = (ell.centres[rng.integers(0, len(ell.centres), count)]
               + rng.normal(0.0, 0.12, (count, 3)))
    origins = np.zeros((count, 3))
    origins[count // 2:, 0] = -0.12
    directions = targets - origins
    directions /= np.linalg.norm(directions, axis=1, keepdims=True)
    return Rays(origins, directions)


def cases(body, rendered):
    """(body, rays, pose, shape) of random rays and of the rendered frame's ray terms."""
    rng = np.random.default_rng(21)
    for _ in range(3):
        pose = facing_pose(body, rng=rng, spread=0.15)
        shape = body.default_shape() * rng.uniform(0.9, 1.1, body.n_shape)
        yield body, random_rays(body, pose, shape, rng), pose, shape
    for term in rendered.terms:
        if isinstance(term, SilhouetteObservations):
            yield rendered.body, term.rays, rendered.pose, rendered.shape


def assert_quadratics_agree(got: RayQuadratics, want: RayQuadratics):
    np.testing.assert_allclose(got.t_min, want.t_min, rtol=RTOL, atol=1e-12)
    np.testing.assert_allclose(got.d_min, want.d_min, rtol=RTOL, atol=1e-12)
    np.testing.assert_array_equal(got.ray, want.ray)
    np.testing.assert_array_equal(got.first, want.first)
    for name in ('aa', 'ab', 'bb'):
        np.testing.assert_allclose(getattr(got, name), getattr(want, name), rtol=RTOL,
                                   atol=1e-12, err_msg=name)
    assert got.cutoff_d == want.cutoff_d


def test_ray_quadratics_agree_with_the_reference(body, rendered):
    for case_body, rays, pose, shape in cases(body, rendered):
        assert_quadratics_agree(ray_quadratics(case_body, rays, pose, shape),
                                reference.ray_quadratics(case_body, rays, pose, shape))


def test_field_along_rays_agrees_with_the_reference(body, rendered):
    rng = np.random.default_rng(22)
    for case_body, rays, pose, shape in cases(body, rendered):
        q = ray_quadratics(case_body, rays, pose, shape)
        t = np.maximum(q.t_min[np.arange(q.count), np.argmin(q.d_min, axis=1)]
                       + rng.normal(0.0, 0.05, q.count), 0.0)
        # The same quadratics for both: the kernel's sums are the reference's.
        F, dF, d2F = field_along_rays(q, t)
        want_F, want_dF, want_d2F = reference.field_along_rays(q, t)
        np.testing.assert_allclose(F, want_F, rtol=1e-12, atol=1e-300)
        np.testing.assert_allclose(dF, want_dF, rtol=1e-12, atol=1e-12 * np.abs(want_dF).max())
        np.testing.assert_allclose(d2F, want_d2F, rtol=1e-12,
                                   atol=1e-12 * np.abs(want_d2F).max())
        np.testing.assert_allclose(field_along_rays(q, t, derivatives=False), want_F,
                                   rtol=1e-12, atol=1e-300)


def test_search_and_newton_agree_with_the_reference(body, rendered):
    for case_body, rays, pose, shape in cases(body, rendered):
        q = ray_quadratics(case_body, rays, pose, shape)
        start = search_along_rays(q, 4)
        np.testing.assert_array_equal(start, reference.search_along_rays(q, 4))
        for steps in (1, 3):
            np.testing.assert_allclose(newton_along_rays(q, start, steps),
                                       reference.newton_along_rays(q, start, steps),
                                       rtol=RTOL, atol=1e-12)


def test_search_along_rays_is_the_best_of_the_argpartition_candidates():
    # The search's definition: the k metaballs np.argpartition puts first, the largest
    # field among them, ties (rays the field misses, F = 0) to the first listed; the
    # kernel must give exactly that. Quantised values make ties in d_min and F common.
    rng = np.random.default_rng(3)
    for trial in range(200):
        rays, balls = int(rng.integers(1, 40)), int(rng.integers(1, 10))
        d_min = rng.integers(0, 6, size=(rays, balls)) * 0.25
        t_min = rng.integers(-2, 5, size=(rays, balls)) * 0.5
        pairs = np.sort(rng.integers(0, rays, int(rng.integers(0, 3 * rays))))
        bb = rng.uniform(0.5, 3.0, pairs.size)
        aa = np.full(pairs.size, 9.0) if trial % 4 == 0 else rng.uniform(0.0, 2.0, pairs.size)
        ab = -bb * rng.integers(0, 4, pairs.size) * 0.5
        first = np.searchsorted(pairs, np.arange(rays + 1))
        quadratics = RayQuadratics(t_min, d_min, pairs, aa, ab, bb, 1.0, first)
        for candidates in (1, 3, 4, 12):
            k = min(candidates, balls)
            nearest = np.argpartition(d_min, k - 1, axis=1)[:, :k]
            t = np.maximum(np.take_along_axis(t_min, nearest, axis=1), 0.0)
            F = np.column_stack([field_along_rays(quadratics, np.ascontiguousarray(column),
                                                  derivatives=False) for column in t.T])
            expected = t[np.arange(rays), np.argmax(F, axis=1)]
            got = search_along_rays(quadratics, candidates)
            np.testing.assert_array_equal(got, expected)
            np.testing.assert_array_equal(got, reference.search_along_rays(quadratics,
                                                                           candidates))
