"""Initialisation: from clicked key points (the paper's way) or automatically.

*From clicks* (DESIGN.md §5): the user clicks a few named key points in one raw image
pair. Clicks are good in the image and poor in depth — with a 12 cm baseline at 2.5–3 m,
2 px of click noise is 10–40 cm of triangulated depth — so each click's depth comes from
the stereo points around it in the left image (their median), and triangulation of the
click pair is only the fallback. The 3-D key points then give a pose and a first shape
(:func:`bodyfit_ros.fit.keypoint_fit.fit_to_keypoints`), and the first data fit settles
the rest.

*Automatically* (beyond the paper): the person's stereo points (already gated by the
silhouette) give the position and height; a standing body is placed there under a few
heading hypotheses (facing the camera, away, either side), each fitted to the frame's data,
and the lowest cost wins.
"""

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from bodyfit_ros.errors import FitError, InputError
from bodyfit_ros.fit.keypoint_fit import fit_to_keypoints
from bodyfit_ros.keypoints import KEYPOINT_INDEX, KEYPOINT_NAMES, REQUIRED_CLICKS
from bodyfit_ros.vision.camera import StereoCameraModel
from bodyfit_ros.yaml_file import read_yaml

#: Rest-pose keypoints of a 1.75 m person relative to the pelvis, in a frame with x = the
#: person's left, y = up, z = forward (metres); used to build heading hypotheses.
_STANDING = {
    'pelvis': (0.0, 0.0, 0.0), 'neck': (0.0, 0.55, 0.0), 'head': (0.0, 0.72, 0.0),
    'l_shoulder': (0.18, 0.50, 0.0), 'r_shoulder': (-0.18, 0.50, 0.0),
    'l_elbow': (0.24, 0.22, 0.0), 'r_elbow': (-0.24, 0.22, 0.0),
    'l_wrist': (0.28, -0.02, 0.0), 'r_wrist': (-0.28, -0.02, 0.0),
    'l_hip': (0.09, 0.0, 0.0), 'r_hip': (-0.09, 0.0, 0.0),
    'l_knee': (0.10, -0.43, 0.0), 'r_knee': (-0.10, -0.43, 0.0),
    'l_ankle': (0.11, -0.85, 0.0), 'r_ankle': (-0.11, -0.85, 0.0),
}
_STANDING_HEIGHT_M = 1.75

#: How far behind the visible skin each joint centre lies, metres (about the radius of
#: the body there): the depth stereo gives at a click is the skin's. The trunk's and the
#: head's (pelvis 10 cm, neck base 8 cm, head 10 cm, hips 8.5 cm) are the skin depths in
#: front of the joints of the rendered person facing the camera, and about an adult's
#: (a head is about 20 cm deep; BENCHMARKS.md has what the earlier 6–8 cm cost).
JOINT_DEPTH_BEHIND_SURFACE_M = {
    'pelvis': 0.10, 'neck': 0.08, 'head': 0.10, 'l_shoulder': 0.06, 'r_shoulder': 0.06,
    'l_hip': 0.085, 'r_hip': 0.085, 'l_knee': 0.055, 'r_knee': 0.055, 'l_elbow': 0.04,
    'r_elbow': 0.04, 'l_wrist': 0.03, 'r_wrist': 0.03, 'l_ankle': 0.04, 'r_ankle': 0.04,
}


@dataclass(frozen=True)
class Clicks:
    """Clicked key points of one raw image pair (``clicks.yaml``, DESIGN.md §5).

    Attributes
    ----------
    frame : int
        0-based index of the left image message of the clicked pair.
    stamp_ns : int
        Header stamp of that pair, nanoseconds.
    left, right : dict of str to (float, float)
        Raw-image pixel coordinates ``(u, v)`` by keypoint name.
    """

    frame: int
    stamp_ns: int
    left: dict
    right: dict

    def validate(self, width: int, height: int) -> None:
        """Check names and that every click lies inside a ``width`` × ``height`` image."""
        for side, clicks in (('left', self.left), ('right', self.right)):
            unknown = sorted(set(clicks) - set(KEYPOINT_INDEX))
            if unknown:
                raise InputError(f'clicks: unknown keypoint names in {side}: '
                                 f'{", ".join(unknown)}')
            for name, (u, v) in clicks.items():
                if not (0 <= u < width and 0 <= v < height):
                    raise InputError(f'clicks: {side} {name} at ({u:g}, {v:g}) lies outside '
                                     f'the {width}x{height} image')
        missing = [n for n in REQUIRED_CLICKS if n not in self.left]
        if missing:
            raise InputError(f'clicks: the left image lacks {", ".join(missing)} (needed: '
                             f'{", ".join(REQUIRED_CLICKS)})')


def load_clicks(path) -> Clicks:
    """Read and check the structure of a ``clicks.yaml`` file.

    Raises
    ------
    InputError
        The file is missing, not YAML, or not of the documented form.
    """
    path = Path(path)
    data = read_yaml(path, 'clicks')
    if not isinstance(data, dict):
        raise InputError(f'clicks: {path} must hold a mapping with frame, stamp_ns, left, '
                         f'right')
    try:
        frame, stamp = int(data['frame']), int(data['stamp_ns'])
        sides = {}
        for side in ('left', 'right'):
            sides[side] = {str(k): (float(v[0]), float(v[1]))
                           for k, v in (data.get(side) or {}).items()}
    except (KeyError, TypeError, ValueError, IndexError) as err:
        raise InputError(f'clicks: {path} is malformed ({type(err).__name__}: {err}); '
                         f'expected {{frame, stamp_ns, left: {{name: [u, v]}}, right: ...}}'
                         ) from None
    return Clicks(frame, stamp, sides['left'], sides['right'])


def click_targets(clicks: Clicks, stereo: StereoCameraModel, points=None,
                  window_px: float = 4.0, min_support: int = 5,
                  max_depth_spread_m: float = 0.5) -> dict:
    """3-D positions of clicked key points, in the left rectified optical frame.

    Parameters
    ----------
    clicks : Clicks
    stereo : StereoCameraModel
    points : ndarray, shape (N, 3) or (H, W, 3), optional
        The pair's stereo points (NaN = invalid), for the depth of each click.
    window_px : float
        Radius around a left click whose stereo points give its depth, pixels.
    min_support : int
        Stereo points needed there; otherwise the click pair is triangulated.
    max_depth_spread_m : float
        A click deeper or nearer than this from the clicks' median depth takes the median
        (a click at the body's edge that hit the background).

    Returns
    -------
    dict of str to ndarray, shape (3,)
    """
    clicks.validate(stereo.left.width, stereo.left.height)
    names = list(clicks.left)
    uv_left = stereo.left.raw_to_rectified_pixels(np.array([clicks.left[n] for n in names]))
    cloud = None
    if points is not None:
        cloud = np.asarray(points, dtype=float).reshape(-1, 3)
        cloud = cloud[np.all(np.isfinite(cloud), axis=1)]
        P = stereo.left.calibration.P
        h = cloud @ P[:, :3].T + P[:, 3]
        cloud_uv = h[:, :2] / h[:, 2:]
    depths = {}
    for i, name in enumerate(names):
        if cloud is not None and len(cloud):
            near = np.hypot(*(cloud_uv - uv_left[i]).T) <= window_px
            if np.count_nonzero(near) >= min_support:
                # The nearest third: at a body's edge the window also holds background.
                depths[name] = float(np.percentile(cloud[near, 2], 33))
        if name not in depths and name in clicks.right:
            uv_right = stereo.right.raw_to_rectified_pixels(np.array([clicks.right[name]]))[0]
            disparity = uv_left[i, 0] - uv_right[0] - stereo.delta_cx
            if disparity > 0.5:
                depths[name] = stereo.f_px * stereo.baseline_m / disparity
    if depths:
        # A click whose depth is far from the others' (a miss onto the background, or a
        # triangulation thrown off by click noise) takes the person's median depth.
        person = float(np.median(list(depths.values())))
        for name, depth in depths.items():
            if abs(depth - person) > max_depth_spread_m:
                depths[name] = person
    targets = {}
    for i, name in enumerate(names):
        if name not in depths:
            continue
        # Stereo sees the skin; the keypoint is a joint centre behind it.
        depth = depths[name] + JOINT_DEPTH_BEHIND_SURFACE_M.get(name, 0.04)
        targets[name] = stereo.left.back_project(uv_left[i:i + 1], depth, rectified=True)[0]
    if 'pelvis' not in targets and not {'l_hip', 'r_hip'} <= set(targets):
        raise FitError('clicks: no depth for the pelvis (no stereo points near it and no '
                       'usable right click)')
    return targets


def click_sigmas(targets: dict, f_px: float, baseline_m: float, pixel_sigma_px: float,
                 disparity_sigma_px: float, anatomy_sigma_m: float) -> tuple[dict, dict]:
    """A priori σ of clicked key points across and along their viewing rays (eq. 10).

    Across the ray a click is as good as the clicking: ``pixel_sigma_px`` at the target's
    depth z is ``pixel_sigma_px * z / f`` metres. Along the ray its depth is the stereo
    points' (:func:`click_targets`), whose disparity error gives ``z**2 / (f * B)``
    metres per pixel, plus the spread of how far the joint centre lies behind the skin
    (:data:`JOINT_DEPTH_BEHIND_SURFACE_M`), added in quadrature. At 640×480 (f ≈ 500 px,
    B = 0.12 m) and 2.7 m with the defaults of the tracker (2 px, 0.25 px, 2 cm) that is
    1.1 cm across and 3.6 cm along; at 320×240, 2.2 cm and 6.4 cm.

    Parameters
    ----------
    targets : dict of str to ndarray, shape (3,)
        Keypoint positions in the left rectified optical frame, metres.
    f_px : float
        Rectified focal length, pixels.
    baseline_m : float
        Stereo baseline, metres.
    pixel_sigma_px : float
        σ of a click in the image, pixels.
    disparity_sigma_px : float
        σ of the stereo disparity a click's depth comes from, pixels.
    anatomy_sigma_m : float
        σ of the joint centre's depth behind the visible skin, metres.

    Returns
    -------
    across, along : dict of str to float
        σ by keypoint name, metres.
    """
    if f_px <= 0 or baseline_m <= 0:
        raise FitError(f'click_sigmas: focal length {f_px} px and baseline {baseline_m} m '
                       'must be positive')
    across, along = {}, {}
    for name, target in targets.items():
        depth = max(float(target[2]), 1e-3)
        across[name] = pixel_sigma_px * depth / f_px
        along[name] = float(np.hypot(depth ** 2 / (f_px * baseline_m) * disparity_sigma_px,
                                     anatomy_sigma_m))
    return across, along


def standing_targets(centre, height_m: float, left_dir, up_dir) -> dict:
    """Keypoints of a person standing at ``centre`` (the pelvis) with given axes.

    Parameters
    ----------
    centre : ndarray, shape (3,)
        Pelvis position, metres.
    height_m : float
        The person's height.
    left_dir, up_dir : ndarray, shape (3,)
        Unit vectors of the person's left and of up, in the world frame.
    """
    left = np.asarray(left_dir, float) / np.linalg.norm(left_dir)
    up = np.asarray(up_dir, float) / np.linalg.norm(up_dir)
    forward = np.cross(left, up)
    scale = height_m / _STANDING_HEIGHT_M
    return {name: np.asarray(centre) + scale * (x * left + y * up + z * forward)
            for name, (x, y, z) in _STANDING.items()}


@dataclass(frozen=True)
class PlacementGuess:
    """Where a person stands, from the stereo points."""

    pelvis: np.ndarray
    height_m: float
    up: np.ndarray


def guess_placement(points: np.ndarray, min_points: int = 200,
                    surface_offset_m: float = 0.1) -> PlacementGuess | None:
    """Pelvis position and height of a standing person from their stereo points.

    The camera is assumed roughly upright (up = −y of the optical frame). The visible
    points lie on the front of the body, so the centre is pushed ``surface_offset_m``
    further along the viewing direction. Returns None with too few points.
    """
    points = np.asarray(points, dtype=float)
    if len(points) < min_points:
        return None
    up = np.array([0.0, -1.0, 0.0])
    height_along = points @ up
    top, bottom = np.percentile(height_along, [99.5, 0.5])
    height = float(np.clip(top - bottom, 1.2, 2.1))
    centre = np.median(points, axis=0)
    view = centre / np.linalg.norm(centre)
    centre = centre + surface_offset_m * view
    # The pelvis sits at about 52 % of the height above the soles.
    centre = centre + up * ((bottom + 0.52 * height) - centre @ up)
    return PlacementGuess(centre, height, up)


def heading_hypotheses(body, guess: PlacementGuess, count: int = 4,
                       shape: np.ndarray | None = None) -> list:
    """Standing poses at the guessed place, turned to ``count`` headings.

    Parameters
    ----------
    body : BodyModel
    guess : PlacementGuess
    count : int
    shape : ndarray, shape (n_shape,), optional
        A known shape (a held one, :meth:`Tracker.hold_shape`): the poses are fitted at
        it; by default at the default body's lengths scaled to the guessed height.

    Returns
    -------
    list of (pose, shape)
        Pose (n_dof,) and its shape.
    """
    view = guess.pelvis / np.linalg.norm(guess.pelvis)
    # Facing the camera, the person's left is the camera's +x (image right).
    facing_left = np.cross(guess.up, view)
    facing_left /= np.linalg.norm(facing_left)
    out = []
    for k in range(count):
        angle = 2 * np.pi * k / count
        left = (np.cos(angle) * facing_left
                + np.sin(angle) * np.cross(guess.up, facing_left))
        targets = standing_targets(guess.pelvis, guess.height_m, left, guess.up)
        if shape is None:
            shape0 = body.default_shape().copy()
            shape0[body.n_parts:] *= guess.height_m / _STANDING_HEIGHT_M
        else:
            shape0 = body.check_shape(shape)
        pose, fitted, _ = fit_to_keypoints(body, targets, shape0=shape0, free_shape=False)
        out.append((pose, fitted))
    return out


def check_click_order(order) -> tuple[str, ...]:
    """Validate ``init.click_order``: known, distinct names including the pelvis or hips."""
    order = tuple(str(n) for n in order)
    unknown = [n for n in order if n not in KEYPOINT_NAMES]
    if unknown:
        raise InputError(f'init.click_order: unknown keypoint names {unknown}; known: '
                         f'{", ".join(KEYPOINT_NAMES)}')
    if len(set(order)) != len(order):
        raise InputError(f'init.click_order names a keypoint twice: {list(order)}')
    if 'pelvis' not in order and not {'l_hip', 'r_hip'} <= set(order):
        raise InputError('init.click_order must include the pelvis (or both hips)')
    return order


class ClickCollector:
    """3-D points clicked one after the other, named by a fixed order (no ROS).

    Parameters
    ----------
    order : sequence of str
        Keypoint names in click order.
    """

    def __init__(self, order):
        self.order = check_click_order(order)
        self.points: list[np.ndarray] = []
        self.frame_id: str | None = None

    @property
    def next_name(self) -> str:
        """The keypoint to click next."""
        return self.order[len(self.points)]

    def prompt(self) -> str:
        """One line telling the user what to click next."""
        k = len(self.points)
        return (f'/clicked_point: click the {self.order[k]} next ({k + 1} of '
                f'{len(self.order)}; order: {", ".join(self.order)})')

    def add(self, point, frame_id: str) -> dict | None:
        """Take one click; returns ``{name: (3,)}`` when the set is complete.

        Raises
        ------
        InputError
            A non-finite point, or a frame differing from the set's first click.
        """
        p = np.asarray(point, dtype=float).reshape(3)
        if not np.all(np.isfinite(p)):
            raise InputError(f'clicked point {p.tolist()} is not finite')
        if self.points and frame_id != self.frame_id:
            raise InputError(f'clicked point in frame {frame_id!r}, the previous ones in '
                             f'{self.frame_id!r}; click all in one frame')
        if not self.points:
            self.frame_id = frame_id
        self.points.append(p)
        if len(self.points) < len(self.order):
            return None
        targets = dict(zip(self.order, self.points, strict=True))
        self.points = []
        return targets
