"""Synthetic renderer: geometry, truth conventions, stereo consistency, determinism."""

import cv2
import numpy as np
import pytest

from bodyfit_ros.errors import InputError
from bodyfit_ros.keypoints import KEYPOINT_INDEX, SEGMENTS
from bodyfit_ros.synth import (
    BodyShape,
    MotionSegment,
    SceneConfig,
    SequenceConfig,
    StereoRenderer,
    StereoRigConfig,
    render_sequence,
    segment_lengths,
)
from bodyfit_ros.synth.body import ELLIPSOID, body_primitives

# One frame of each motion kind, plus the rest pose (frame 2 = first person frame).
MOTION = (MotionSegment('stand', 0.4), MotionSegment('arms', 1.2),
          MotionSegment('walk_turn', 1.2), MotionSegment('bend_squat', 1.2),
          MotionSegment('walk_wave', 1.2))
CONFIG = SequenceConfig(motion=MOTION, empty_frames=2, fps=10.0)
FRAMES = (2, 6, 10, 13, 17, 19, 22, 24, 27, 31, 36, 40, 45, 49)


@pytest.fixture(scope='module')
def renderer():
    return StereoRenderer(CONFIG)


@pytest.fixture(scope='module')
def frames(renderer):
    return {i: renderer.render_frame(i) for i in FRAMES}


def _local_sdf(prim, points):
    # Signed distance (local, scaled units) of points to a primitive: an independent
    # implicit description of the shapes the ray caster intersects.
    w = (points - prim.origin) @ prim.A.T
    if prim.kind == ELLIPSOID:
        return np.linalg.norm(w, axis=1) - 1.0
    L, r1, r2 = prim.length, prim.r1, prim.r2
    b = (r1 - r2) / L
    a = np.sqrt(1 - b * b)
    q = np.hypot(w[:, 0], w[:, 1])
    h = w[:, 2]
    k = -b * q + a * h
    d = q * a + h * b - r1
    d = np.where(k < 0, np.hypot(q, h) - r1, d)
    return np.where(k > a * L, np.hypot(q, h - L) - r2, d)


def test_pixel_rays_reproject_to_their_pixels(renderer):
    for cam in (renderer.left_camera, renderer.right_camera):
        cal = cam.calibration
        rays = cam.pixel_rays()
        uv = cam.project(cam.centre + 3.0 * rays)
        u, v = np.meshgrid(np.arange(cal.width), np.arange(cal.height))
        expected = np.stack([u.ravel(), v.ravel()], axis=1)
        assert np.abs(uv - expected).max() < 1e-3


def test_raw_images_are_distorted_and_rectification_is_consistent(renderer):
    left, right = renderer.calibration
    assert left.distortion_model == right.distortion_model == 'plumb_bob'
    assert np.abs(left.D).max() > 0.01 and np.abs(right.D).max() > 0.01
    assert np.allclose(left.R, np.eye(3)) and not np.allclose(right.R, np.eye(3))
    assert right.baseline_m == pytest.approx(0.12)
    # A left-frame point maps through the rectified P of both cameras to one image row.
    point = np.array([0.3, -0.2, 2.7, 1.0])
    ul, ur = left.P @ point, right.P @ point
    assert ul[1] / ul[2] == pytest.approx(ur[1] / ur[2])
    assert (ul[0] / ul[2] - ur[0] / ur[2]) == pytest.approx(left.P[0, 0] * 0.12 / 2.7)
    # ... and the raw right pixel, rectified with (K, D, R, P), lands there as well.
    raw = renderer.right_camera.project(point[:3])
    rect = cv2.undistortPoints(raw.reshape(1, 1, 2), right.K, right.D, R=right.R, P=right.P)
    assert np.allclose(rect.ravel(), [ur[0] / ur[2], ur[1] / ur[2]], atol=1e-3)


def test_hits_lie_on_the_body_surface_and_inside_no_part(renderer, frames):
    frame = frames[27]
    prims = body_primitives(renderer.skeleton(27))
    rays = renderer.left_camera.pixel_rays()
    idx = np.flatnonzero(frame.left_mask.ravel())
    rng = np.random.default_rng(0)
    idx = rng.choice(idx, 500, replace=False)
    pts = rays[idx] * frame.left_depth.ravel()[idx, None].astype(float)
    sdf = np.array([_local_sdf(p, pts) for p in prims])
    # float32 depth: ~0.2 mm resolution at 3 m; local units are metres / (<= 1) scale.
    assert np.abs(sdf.min(axis=0)).max() < 2e-3


def test_truth_keypoints_project_inside_the_masks(renderer, frames):
    for i, frame in frames.items():
        for cam, mask in ((renderer.left_camera, frame.left_mask),
                          (renderer.right_camera, frame.right_mask)):
            uv = cam.project(frame.keypoints)
            for name, (u, v) in zip(KEYPOINT_INDEX, uv, strict=True):
                c, r = int(round(u)), int(round(v))
                assert 2 <= c < mask.shape[1] - 2 and 2 <= r < mask.shape[0] - 2, (i, name)
                assert mask[r - 2:r + 3, c - 2:c + 3].any(), (i, name)


def test_depth_at_keypoints_agrees_with_the_geometry(renderer, frames):
    for i, frame in frames.items():
        uv = renderer.left_camera.project(frame.keypoints)
        for k, (u, v) in enumerate(uv):
            z = frame.left_depth[int(round(v)), int(round(u))]
            if np.isfinite(z):
                # Joint centres are inside the body: the ray meets the body in front.
                assert z <= frame.keypoints[k, 2] + 0.01, (i, k)
    rest = frames[2]
    uv = renderer.left_camera.project(rest.keypoints)
    for k, (u, v) in enumerate(uv):
        z = rest.left_depth[int(round(v)), int(round(u))]
        # Facing the camera at rest nothing occludes a joint: less than a part's depth
        # radius in front of it.
        assert 0.0 < rest.keypoints[k, 2] - z < 0.125, k
    # Known answer: the pelvis ellipsoid's front surface (semi-axes 0.165/0.125/0.115 m,
    # centre 3.5 cm above and 1.2 cm behind the pelvis point).
    pelvis = rest.keypoints[KEYPOINT_INDEX['pelvis']]
    u, v = uv[KEYPOINT_INDEX['pelvis']]
    ray = renderer.left_camera.pixel_rays()[int(round(v)) * CONFIG.rig.width_px
                                            + int(round(u))]
    hit = ray * rest.left_depth[int(round(v)), int(round(u))]
    rel = hit - (pelvis + np.array([0.0, -0.035, 0.012]))
    assert np.sum((rel / np.array([0.165, 0.125, 0.115])) ** 2) == pytest.approx(1.0,
                                                                                 abs=2e-3)


def test_scene_depth_and_person_depth(frames):
    frame = frames[6]
    assert np.all(np.isfinite(frame.left_scene_depth))
    assert np.array_equal(np.isfinite(frame.left_depth), frame.left_mask)
    on = frame.left_mask
    assert np.allclose(frame.left_depth[on], frame.left_scene_depth[on])
    # The person stands 2.7 m away, the wall is at 4.6 m.
    assert 2.3 < np.median(frame.left_depth[on]) < 3.0
    assert frame.left_scene_depth[~on].max() <= 4.6 + 1e-3


def test_stereo_on_a_rendered_pair_recovers_the_person_depth(renderer, frames):
    left, right = renderer.calibration
    size = (left.width, left.height)
    maps = [cv2.initUndistortRectifyMap(c.K, c.D, c.R, c.P[:, :3], size, cv2.CV_32FC1)
            for c in (left, right)]
    errors = []
    for i in (2, 10, 24, 36):
        frame = frames[i]
        rect = [cv2.remap(img, *m, cv2.INTER_LINEAR) for img, m in
                zip((frame.left_raw, frame.right_raw), maps, strict=True)]
        gray = [cv2.cvtColor(img, cv2.COLOR_RGB2GRAY) for img in rect]
        sgbm = cv2.StereoSGBM_create(minDisparity=0, numDisparities=32, blockSize=5,
                                     P1=8 * 25, P2=32 * 25, uniquenessRatio=5,
                                     mode=cv2.STEREO_SGBM_MODE_SGBM_3WAY)
        disp = sgbm.compute(gray[0], gray[1]).astype(np.float32) / 16.0
        depth_rect = cv2.remap(frame.left_depth, *maps[0], cv2.INTER_NEAREST)
        mask = cv2.remap(frame.left_mask.astype(np.uint8), *maps[0], cv2.INTER_NEAREST)
        inner = cv2.erode(mask, np.ones((5, 5), np.uint8)).astype(bool)
        valid = inner & (disp > 0) & np.isfinite(depth_rect)
        assert valid.sum() > 0.6 * inner.sum(), i
        z = left.P[0, 0] * right.baseline_m / disp[valid]
        errors.append(np.abs(z - depth_rect[valid]))
    err = np.concatenate(errors)
    # 12 cm baseline, f = 250 px at 2.7 m: 1 px of disparity is ~24 cm of depth; SGBM
    # itself is biased by ~0.2 px on the person (measured: 5 cm median |error|).
    assert np.median(err) < 0.08
    assert np.mean(err < 0.25) > 0.85


def test_truth_conventions(frames):
    kp = frames[2].keypoints
    ix = KEYPOINT_INDEX
    # Facing the camera the person's left is image right (+x); up is -y.
    assert kp[ix['l_shoulder'], 0] > kp[ix['r_shoulder'], 0]
    assert kp[ix['l_hip'], 0] > kp[ix['r_hip'], 0]
    assert kp[ix['head'], 1] < kp[ix['neck'], 1] < kp[ix['pelvis'], 1] < kp[ix['l_knee'], 1]
    assert np.allclose(kp[ix['pelvis']], 0.5 * (kp[ix['l_hip']] + kp[ix['r_hip']]))
    # Ankles stand at ankle height above the floor (camera 1.15 m high, looking level).
    shape = CONFIG.body
    ankle_y = CONFIG.rig.camera_height_m - shape.ankle_height_ratio * shape.height_m
    assert kp[ix['l_ankle'], 1] == pytest.approx(ankle_y, abs=1e-9)
    assert kp[ix['pelvis'], 2] == pytest.approx(2.7, abs=0.02)


def test_segment_lengths_are_the_configured_ones_and_rigid(frames):
    shape = BodyShape(height_m=1.62, upper_arm_ratio=0.18, limb_width_scale=1.2)
    lengths = segment_lengths(shape)
    assert lengths['l_upper_arm'] == pytest.approx(0.18 * 1.62)
    assert lengths['r_shin'] == pytest.approx(shape.shin_ratio * 1.62)
    assert lengths['hip_width'] == pytest.approx(shape.hip_width_ratio * 1.62)
    default = segment_lengths(CONFIG.body)
    for frame in frames.values():
        kp = frame.keypoints
        for seg, (a, b) in SEGMENTS.items():
            d = np.linalg.norm(kp[KEYPOINT_INDEX[a]] - kp[KEYPOINT_INDEX[b]])
            if seg != 'spine':  # the spine bends; everything else is rigid
                assert d == pytest.approx(default[seg], abs=1e-9), seg


def test_empty_frames_show_only_the_room(renderer):
    frame = renderer.render_frame(0)
    assert frame.keypoints is None and not frame.person_visible
    assert not frame.left_mask.any() and not frame.right_mask.any()
    assert np.all(np.isinf(frame.left_depth))
    diff = np.abs(frame.left_raw.astype(int) - renderer.background(0).astype(int))
    assert diff.mean() < 3.0


def test_person_is_textured_and_fully_visible(frames):
    for frame in frames.values():
        for mask in (frame.left_mask, frame.right_mask):
            # Fully visible: no person pixel on the image border.
            assert not (mask[0].any() or mask[-1].any() or mask[:, 0].any()
                        or mask[:, -1].any())
    frame = frames[10]
    gray = cv2.cvtColor(frame.left_raw, cv2.COLOR_RGB2GRAY).astype(float)
    lap = np.abs(cv2.Laplacian(cv2.GaussianBlur(gray, (0, 0), 0.7), cv2.CV_64F))
    inner = cv2.erode(frame.left_mask.astype(np.uint8), np.ones((5, 5), np.uint8)) > 0
    assert lap[inner].mean() > 2.0


def test_rendering_is_deterministic_and_seeded():
    cfg = SequenceConfig(motion=(MotionSegment('arms', 0.3),), empty_frames=1, fps=10.0,
                         seed=3)
    a = render_sequence(cfg)
    b = render_sequence(cfg)
    for fa, fb in zip(a.frames, b.frames, strict=True):
        assert fa.left_raw.tobytes() == fb.left_raw.tobytes()
        assert fa.right_raw.tobytes() == fb.right_raw.tobytes()
    c = StereoRenderer(SequenceConfig(motion=cfg.motion, empty_frames=1, fps=10.0,
                                      seed=4)).render_frame(2)
    assert c.left_raw.tobytes() != a.frames[2].left_raw.tobytes()
    assert np.array_equal(c.keypoints, a.frames[2].keypoints)
    assert [f.stamp_ns for f in a.frames] == [cfg.start_stamp_ns + i * 100_000_000
                                              for i in range(len(a.frames))]
    assert a.first_person_frame == 1


def test_noise_free_render_has_no_noise():
    cfg = SequenceConfig(motion=(MotionSegment('stand', 0.2),), empty_frames=1,
                         scene=SceneConfig(noise_sigma=0.0, blur_sigma_px=0.0))
    seq = render_sequence(cfg)
    assert np.array_equal(seq.frames[0].left_raw, seq.left_background)


@pytest.mark.parametrize('kwargs', [
    {'fps': 0.0}, {'empty_frames': -1}, {'motion': ()}, {'max_frames': 0},
])
def test_bad_sequence_configs_raise(kwargs):
    with pytest.raises(InputError):
        SequenceConfig(**kwargs)


def test_bad_parts_raise():
    with pytest.raises(InputError, match='unknown motion kind'):
        MotionSegment('dance', 1.0)
    with pytest.raises(InputError, match='height_m'):
        BodyShape(height_m=3.0)
    with pytest.raises(InputError, match='frame index'):
        StereoRenderer(CONFIG).render_frame(10_000)


def test_proportions_rig_and_scene_are_configurable():
    motion = (MotionSegment('stand', 0.2),)
    base = StereoRenderer(SequenceConfig(motion=motion, empty_frames=0)).render_frame(0)
    wide = StereoRenderer(SequenceConfig(
        motion=motion, empty_frames=0,
        body=BodyShape(limb_width_scale=1.3, torso_width_scale=1.2))).render_frame(0)
    assert wide.left_mask.sum() > 1.15 * base.left_mask.sum()
    assert np.array_equal(wide.keypoints, base.keypoints)  # girth leaves the joints alone
    short = StereoRenderer(SequenceConfig(motion=motion, empty_frames=0,
                                          body=BodyShape(height_m=1.5))).render_frame(0)
    ix = KEYPOINT_INDEX['head']
    assert short.keypoints[ix, 1] - base.keypoints[ix, 1] == pytest.approx(0.25 * 0.933,
                                                                           abs=0.01)
    rig = StereoRigConfig(width_px=160, height_px=120, focal_length_px=150.0, baseline_m=0.2)
    small = StereoRenderer(SequenceConfig(motion=motion, empty_frames=0, rig=rig,
                                          scene=SceneConfig(person_distance_m=3.2)))
    left, right = small.calibration
    assert left.K[0, 0] == 150.0 and right.baseline_m == pytest.approx(0.2)
    frame = small.render_frame(0)
    assert frame.left_raw.shape == (120, 160, 3) and frame.right_mask.shape == (120, 160)
    assert frame.keypoints[KEYPOINT_INDEX['pelvis'], 2] == pytest.approx(3.2, abs=0.02)
