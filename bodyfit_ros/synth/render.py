"""Rendering synthetic stereo frames with exact truth (ray casting, numpy/OpenCV only)."""

from dataclasses import dataclass

import cv2
import numpy as np

from bodyfit_ros.errors import InputError
from bodyfit_ros.keypoints import KEYPOINT_NAMES, SEGMENTS
from bodyfit_ros.synth.body import body_primitives, bounding_candidates, intersect, surface_normals
from bodyfit_ros.synth.config import BodyShape, SequenceConfig
from bodyfit_ros.synth.rig import RawCamera, build_rig
from bodyfit_ros.synth.skeleton import PosedSkeleton, forward_kinematics, motion_pose
from bodyfit_ros.synth.texture import ValueNoise3D, body_albedo, floor_albedo, wall_albedo
from bodyfit_ros.vision.calibration import CameraCalibration


@dataclass(frozen=True, eq=False)
class SyntheticFrame:
    """One rendered stereo pair and its truth.

    Attributes
    ----------
    index : int
        0-based frame index (= index of the left image message in a written bag).
    stamp_ns : int
        Header stamp of all four messages of the pair.
    left_raw, right_raw : ndarray, shape (H, W, 3), uint8
        Raw (distorted, noisy) RGB images.
    left_mask, right_mask : ndarray, shape (H, W), bool
        True person pixels of the raw images (pixel centre ray hits the body).
    left_depth, right_depth : ndarray, shape (H, W), float32
        Depth (z, metres) of the person in each raw camera's optical frame; ``inf`` where
        the pixel does not see the person.
    left_scene_depth, right_scene_depth : ndarray, shape (H, W), float32
        Depth of the nearest surface (person, wall or floor); finite everywhere.
    keypoints : ndarray, shape (15, 3), or None
        The truth keypoints (``bodyfit_ros.keypoints.KEYPOINT_NAMES`` order), metres, left
        optical frame; ``None`` when nobody is in view.
    """

    index: int
    stamp_ns: int
    left_raw: np.ndarray
    right_raw: np.ndarray
    left_mask: np.ndarray
    right_mask: np.ndarray
    left_depth: np.ndarray
    right_depth: np.ndarray
    left_scene_depth: np.ndarray
    right_scene_depth: np.ndarray
    keypoints: np.ndarray | None

    @property
    def person_visible(self) -> bool:
        """Whether the person is in view in this frame."""
        return self.keypoints is not None


@dataclass(frozen=True, eq=False)
class SyntheticSequence:
    """A rendered sequence.

    Attributes
    ----------
    config : SequenceConfig
    calibration : tuple of CameraCalibration
        ``(left, right)``: raw K, D and the rectified pair's R, P.
    frames : tuple of SyntheticFrame
    segment_lengths : dict of str to float
        True lengths (metres) of the segments of ``bodyfit_ros.keypoints.SEGMENTS`` in the
        rest pose (all but ``spine`` are rigid, so they hold in every frame).
    left_background, right_background : ndarray, shape (H, W, 3), uint8
        The empty scene without sensor noise or blur (a "given background image").
    """

    config: SequenceConfig
    calibration: tuple[CameraCalibration, CameraCalibration]
    frames: tuple[SyntheticFrame, ...]
    segment_lengths: dict
    left_background: np.ndarray
    right_background: np.ndarray

    @property
    def first_person_frame(self) -> int | None:
        """Index of the first frame with the person in view (``None`` if none)."""
        return next((f.index for f in self.frames if f.person_visible), None)


def segment_lengths(shape: BodyShape) -> dict[str, float]:
    """True rest-pose segment lengths of ``shape`` (metres, keys of ``SEGMENTS``)."""
    skel = forward_kinematics(shape, {}, 0.0, np.array([0.0, 1.0, 3.0]), 1.0)
    kp = dict(zip(KEYPOINT_NAMES, skel.keypoints(), strict=True))
    return {seg: float(np.linalg.norm(kp[a] - kp[b])) for seg, (a, b) in SEGMENTS.items()}


class _RayTiles:
    """Square tiles of pixel rays with their bounding cones, for culling primitives.

    A tile's cone (unit axis, half angle) contains all its rays, so a bounding sphere that
    misses the cone misses every ray of the tile: culling by tiles first and by rays
    second selects exactly the rays a per-ray test over the whole image would.
    """

    def __init__(self, unit: np.ndarray, shape: tuple[int, int], size: int = 8):
        h, w = shape
        self.shape, self.size = shape, size
        th, tw = -(-h // size), -(-w // size)
        rows = np.minimum(np.arange(h) // size, th - 1)
        cols = np.minimum(np.arange(w) // size, tw - 1)
        tile_of = (rows[:, None] * tw + cols[None, :]).ravel()
        axis = np.zeros((th * tw, 3))
        np.add.at(axis, tile_of, unit)
        axis /= np.linalg.norm(axis, axis=1, keepdims=True)
        cos = np.ones(th * tw)
        np.minimum.at(cos, tile_of, np.einsum('ij,ij->i', unit, axis[tile_of]))
        self.axis = axis
        self.half_angle = np.arccos(np.clip(cos, -1.0, 1.0)) + 1e-9
        self.grid = (th, tw)

    def candidates(self, centre: np.ndarray, radius: float) -> np.ndarray:
        """Indices of the rays of tiles whose cone meets the sphere (camera-relative)."""
        dist = float(np.linalg.norm(centre))
        if dist <= radius:
            return np.arange(self.shape[0] * self.shape[1])
        beta = np.arcsin(radius / dist)
        theta = np.arccos(np.clip(self.axis @ (centre / dist), -1.0, 1.0))
        hit = (theta <= self.half_angle + beta).reshape(self.grid)
        if not hit.any():
            return np.zeros(0, dtype=np.int64)
        pix = np.repeat(np.repeat(hit, self.size, axis=0), self.size, axis=1)
        return np.flatnonzero(pix[:self.shape[0], :self.shape[1]])


class _CameraView:
    """Per-camera constants: rays and the static background."""

    def __init__(self, camera: RawCamera, scene, rig_cfg, noise: ValueNoise3D):
        self.camera = camera
        cal = camera.calibration
        self.shape = (cal.height, cal.width)
        self.dirs = camera.pixel_rays()
        self.unit = self.dirs / np.linalg.norm(self.dirs, axis=1, keepdims=True)
        self._tiles = _RayTiles(self.unit, self.shape)
        self.origin = camera.centre.astype(float)
        light = np.asarray(scene.light_direction, dtype=float)
        self.light = light / np.linalg.norm(light)
        self.ambient = float(scene.ambient)
        # The room: a wall at z = wall_distance_m, a floor at y = camera_height_m.
        o, d = self.origin, self.dirs
        t_wall = (scene.wall_distance_m - o[2]) / d[:, 2]
        with np.errstate(divide='ignore', invalid='ignore'):
            t_floor = np.where(d[:, 1] > 1e-9, (rig_cfg.camera_height_m - o[1]) / d[:, 1],
                               np.inf)
        floor = t_floor < t_wall
        t_bg = np.where(floor, t_floor, t_wall)
        hit = o + t_bg[:, None] * d
        colour = np.empty((len(d), 3))
        colour[~floor] = wall_albedo(hit[~floor, 0], hit[~floor, 1], noise,
                                       scene.wall_style) * self._shade(
            np.array([0.0, 0.0, -1.0]))
        colour[floor] = floor_albedo(hit[floor, 0], hit[floor, 2], noise) * self._shade(
            np.array([0.0, -1.0, 0.0]))
        self.bg_colour = colour
        self.bg_t = t_bg

    def _shade(self, normals):
        lam = np.maximum(np.asarray(normals) @ self.light, 0.0)
        return self.ambient + (1.0 - self.ambient) * 1.1 * lam

    def render(self, prims, noise, clothing: str = 'default'):
        """Linear colour (N, 3), person mask (N,), person t (N,), scene t (N,)."""
        n = len(self.dirs)
        best_t = np.full(n, np.inf)
        best_p = np.full(n, -1, dtype=np.int64)
        for k, prim in enumerate(prims):
            idx = self._tiles.candidates(prim.centre - self.origin, prim.radius)
            idx = idx[bounding_candidates(prim, self.origin, self.unit[idx])]
            if idx.size == 0:
                continue
            t = intersect(prim, self.origin, self.dirs[idx])
            closer = t < best_t[idx]
            best_t[idx[closer]] = t[closer]
            best_p[idx[closer]] = k
        colour = self.bg_colour.copy()
        mask = best_p >= 0
        for k, prim in enumerate(prims):
            idx = np.flatnonzero(best_p == k)
            if idx.size == 0:
                continue
            pts = self.origin + best_t[idx, None] * self.dirs[idx]
            normals = surface_normals(prim, pts)
            # Normals facing away from the camera come from grazing hits: flip them.
            facing = np.einsum('ij,ij->i', normals, self.dirs[idx]) > 0
            normals[facing] *= -1.0
            q = (pts - prim.origin) @ prim.frame
            albedo = body_albedo(prim.material, q, prim.texture_offset, noise, clothing)
            colour[idx] = albedo * self._shade(normals)[:, None]
        scene_t = np.where(mask, best_t, self.bg_t)
        return colour, mask, np.where(mask, best_t, np.inf), scene_t


class StereoRenderer:
    """Renders the frames of a :class:`SequenceConfig` one at a time.

    Parameters
    ----------
    config : SequenceConfig
    """

    def __init__(self, config: SequenceConfig):
        self.config = config
        self.left_camera, self.right_camera = build_rig(config.rig)
        self.noise = ValueNoise3D(config.seed)
        self.views = (_CameraView(self.left_camera, config.scene, config.rig, self.noise),
                      _CameraView(self.right_camera, config.scene, config.rig, self.noise))
        self.spot = np.array([config.scene.person_lateral_m, config.rig.camera_height_m,
                              config.scene.person_distance_m])

    @property
    def calibration(self) -> tuple[CameraCalibration, CameraCalibration]:
        """``(left, right)`` calibrations."""
        return self.left_camera.calibration, self.right_camera.calibration

    def stamp_ns(self, index: int) -> int:
        """Header stamp of frame ``index``."""
        return int(self.config.start_stamp_ns + round(index * 1e9 / self.config.fps))

    def skeleton(self, index: int) -> PosedSkeleton | None:
        """The posed skeleton of frame ``index`` (``None`` for a leading empty frame)."""
        k = index - int(self.config.empty_frames)
        if k < 0:
            return None
        angles, yaw = motion_pose(self.config.motion, k / self.config.fps)
        return forward_kinematics(self.config.body, angles, yaw, self.spot,
                                  self.config.rig.camera_height_m)

    def background(self, side: int) -> np.ndarray:
        """The empty scene of camera ``side`` (0 left, 1 right), noise-free, uint8."""
        view = self.views[side]
        gain = 1.0 if side == 0 else self.config.scene.right_gain
        img = np.clip(view.bg_colour * gain, 0.0, 1.0).reshape(*view.shape, 3)
        return np.round(_encode(img) * 255.0).astype(np.uint8)

    def render_frame(self, index: int) -> SyntheticFrame:
        """Render frame ``index`` (deterministic: depends only on the config and index)."""
        if not 0 <= index < self.config.frame_count:
            raise InputError(f'frame index {index} outside [0, {self.config.frame_count})')
        skel = self.skeleton(index)
        prims = body_primitives(skel) if skel is not None else []
        out = {}
        for side, view in enumerate(self.views):
            colour, mask, person_t, scene_t = view.render(prims, self.noise,
                                                          self.config.scene.clothing)
            out[side] = (self._sensor(colour.reshape(*view.shape, 3), index, side),
                         mask.reshape(view.shape),
                         person_t.reshape(view.shape).astype(np.float32),
                         scene_t.reshape(view.shape).astype(np.float32))
        return SyntheticFrame(
            index=index, stamp_ns=self.stamp_ns(index),
            left_raw=out[0][0], right_raw=out[1][0], left_mask=out[0][1],
            right_mask=out[1][1], left_depth=out[0][2], right_depth=out[1][2],
            left_scene_depth=out[0][3], right_scene_depth=out[1][3],
            keypoints=None if skel is None else skel.keypoints())

    def _sensor(self, linear: np.ndarray, index: int, side: int) -> np.ndarray:
        scene = self.config.scene
        img = linear * (1.0 if side == 0 else scene.right_gain)
        img = _encode(np.clip(img, 0.0, 1.0)) * 255.0
        if scene.blur_sigma_px > 0:
            img = cv2.GaussianBlur(img, (0, 0), scene.blur_sigma_px,
                                   borderType=cv2.BORDER_REFLECT)
        if scene.noise_sigma > 0:
            rng = np.random.default_rng(np.random.SeedSequence(
                [int(self.config.seed), 0x4015E, int(index), int(side)]))
            img = img + rng.normal(0.0, scene.noise_sigma, img.shape)
        return np.clip(np.round(img), 0, 255).astype(np.uint8)


def _encode(linear: np.ndarray) -> np.ndarray:
    """A simple display gamma (1/2.2) from linear shading to image values in [0, 1]."""
    return np.power(linear, 1.0 / 2.2)


def render_sequence(config: SequenceConfig | None = None) -> SyntheticSequence:
    """Render a whole synthetic stereo sequence with its truth.

    Parameters
    ----------
    config : SequenceConfig, optional
        Defaults to ``SequenceConfig()`` (320x240, 15 fps, 5 empty frames, mixed motion).

    Returns
    -------
    SyntheticSequence
    """
    config = config if config is not None else SequenceConfig()
    renderer = StereoRenderer(config)
    frames = tuple(renderer.render_frame(i) for i in range(config.frame_count))
    return SyntheticSequence(config=config, calibration=renderer.calibration, frames=frames,
                             segment_lengths=segment_lengths(config.body),
                             left_background=renderer.background(0),
                             right_background=renderer.background(1))
