"""``refine_shape``'s visual report: one self-contained HTML page with embedded PNG plots.

Plots (matplotlib, Agg): per-frame residual cost and inlier ratio, tracked and refined;
joint-angle curves; the shape coefficients and segment lengths before and after the
refinement; and a contact sheet of the fitted model drawn over camera images spread over
the sequence, both cameras (:func:`overlay_model`: the model's projected outline in green,
its keypoint skeleton in red).
"""

import base64
import html
import io
from dataclasses import dataclass, field

import cv2
import numpy as np

from bodyfit_ros.fit.inside import model_silhouette
from bodyfit_ros.keypoints import KEYPOINT_NAMES, SEGMENTS

#: Joints whose angle curves the report plots.
PLOTTED_JOINTS = ('l_p_shoulder', 'r_p_shoulder', 'l_elbow', 'r_elbow', 'l_p_hip', 'r_p_hip',
                  'l_knee', 'r_knee', 'waist')

_KEYPOINT_INDEX = {name: k for k, name in enumerate(KEYPOINT_NAMES)}


@dataclass
class ReportData:
    """What the report shows.

    Attributes
    ----------
    title : str
    frames : ndarray of int, shape (F,)
        Sequence indices of the frames with a pose.
    tracked_cost, refined_cost : ndarray, shape (F,)
        Each frame's observation cost (NaN where not refined).
    tracked_inliers, refined_inliers : ndarray, shape (F,)
    tracked_poses, refined_poses : ndarray, shape (F, n_dof), radians / metres
    dof_names : tuple of str
    shape_names : tuple of str
    tracked_shape, refined_shape : ndarray, shape (n_shape,)
    tracked_segments, refined_segments : dict of str to float, metres
    sheet : list of (int, ndarray, ndarray)
        ``(frame, left overlay RGB, right overlay RGB)``.
    lines : list of str
        Summary lines (what was left out, costs, time).
    """

    title: str
    frames: np.ndarray
    tracked_cost: np.ndarray
    refined_cost: np.ndarray
    tracked_inliers: np.ndarray
    refined_inliers: np.ndarray
    tracked_poses: np.ndarray
    refined_poses: np.ndarray
    dof_names: tuple
    shape_names: tuple
    tracked_shape: np.ndarray
    refined_shape: np.ndarray
    tracked_segments: dict
    refined_segments: dict
    sheet: list = field(default_factory=list)
    lines: list = field(default_factory=list)


def as_rgb8(image: np.ndarray) -> np.ndarray:
    """A raw image (RGB, mono8 or mono16) as (H, W, 3) uint8 RGB."""
    image = np.asarray(image)
    if image.dtype == np.uint16:
        image = (image >> 8).astype(np.uint8)
    if image.ndim == 2:
        image = np.repeat(image[:, :, None], 3, axis=2)
    return np.ascontiguousarray(image[:, :, :3].astype(np.uint8))


def overlay_model(image_raw: np.ndarray, camera, body, pose, shape) -> np.ndarray:
    """The model at ``pose``/``shape`` drawn over one camera's raw image.

    Parameters
    ----------
    image_raw : ndarray, shape (H, W[, 3])
    camera : CameraModel
        The camera (its rectified ``P`` in the stereo frame, its raw distortion).
    body : BodyModel
    pose : ndarray, shape (n_dof,)
    shape : ndarray, shape (n_shape,)

    Returns
    -------
    ndarray, shape (H, W, 3), uint8 RGB
    """
    out = as_rgb8(image_raw)
    height, width = out.shape[:2]
    rectified = model_silhouette(body, pose, shape, camera.calibration.P, (height, width))
    raw_mask = camera.unrectify(rectified.astype(np.uint8) * 255) > 0
    tint = out.copy()
    tint[raw_mask] = (0.6 * tint[raw_mask] + 0.4 * np.array([0, 255, 0])).astype(np.uint8)
    out = tint
    contours, _ = cv2.findContours(raw_mask.astype(np.uint8), cv2.RETR_EXTERNAL,
                                   cv2.CHAIN_APPROX_NONE)
    cv2.drawContours(out, contours, -1, (0, 255, 0), 1)
    uv = camera.project(body.keypoints(pose, shape).positions)
    for a, b in SEGMENTS.values():
        pa, pb = uv[_KEYPOINT_INDEX[a]], uv[_KEYPOINT_INDEX[b]]
        if np.all(np.isfinite(pa)) and np.all(np.isfinite(pb)):
            cv2.line(out, tuple(int(round(v)) for v in pa), tuple(int(round(v)) for v in pb),
                     (255, 40, 40), 1, cv2.LINE_AA)
    return out


def sheet_frames(frames, count: int = 6) -> list:
    """Up to ``count`` frames spread evenly over ``frames`` (first and last included)."""
    frames = list(frames)
    if len(frames) <= count:
        return frames
    picks = np.unique(np.round(np.linspace(0, len(frames) - 1, count)).astype(int))
    return [frames[k] for k in picks]


def _png(fig) -> str:
    buffer = io.BytesIO()
    fig.savefig(buffer, format='png', dpi=90, bbox_inches='tight')
    return base64.b64encode(buffer.getvalue()).decode('ascii')


def _figures(data: ReportData) -> list[tuple[str, str]]:
    import matplotlib
    matplotlib.use('Agg')
    from matplotlib import pyplot as plt

    figures = []
    fig, (ax_cost, ax_in) = plt.subplots(2, 1, figsize=(8, 5), sharex=True)
    ax_cost.plot(data.frames, data.tracked_cost, 'o-', ms=3, label='tracked')
    ax_cost.plot(data.frames, data.refined_cost, 'o-', ms=3, label='refined')
    ax_cost.set_ylabel('cost (eq. 11)')
    ax_cost.legend()
    ax_in.plot(data.frames, 100 * data.tracked_inliers, 'o-', ms=3, label='tracked')
    ax_in.plot(data.frames, 100 * data.refined_inliers, 'o-', ms=3, label='refined')
    ax_in.set_ylabel('stereo inliers %')
    ax_in.set_xlabel('frame')
    figures.append(('Per-frame residual and inlier ratio', _png(fig)))
    plt.close(fig)

    names = [n for n in PLOTTED_JOINTS if n in data.dof_names]
    fig, axes = plt.subplots(len(names), 1, figsize=(8, 1.4 * len(names)), sharex=True)
    for ax, name in zip(np.atleast_1d(axes), names, strict=True):
        k = data.dof_names.index(name)
        ax.plot(data.frames, np.degrees(data.tracked_poses[:, k]), '-', label='tracked')
        ax.plot(data.frames, np.degrees(data.refined_poses[:, k]), '-', label='refined')
        ax.set_ylabel(f'{name}\n(deg)', fontsize=8)
    np.atleast_1d(axes)[0].legend(fontsize=8)
    np.atleast_1d(axes)[-1].set_xlabel('frame')
    figures.append(('Joint angles', _png(fig)))
    plt.close(fig)

    fig, (ax_shape, ax_seg) = plt.subplots(1, 2, figsize=(12, 5))
    y = np.arange(len(data.shape_names))
    ax_shape.barh(y - 0.2, data.tracked_shape, 0.4, label='tracked')
    ax_shape.barh(y + 0.2, data.refined_shape, 0.4, label='refined')
    ax_shape.set_yticks(y, data.shape_names, fontsize=7)
    ax_shape.axvline(1.0, color='k', lw=0.5)
    ax_shape.set_xlabel('coefficient (1 = default body)')
    ax_shape.legend(fontsize=8)
    segs = list(data.tracked_segments)
    y = np.arange(len(segs))
    ax_seg.barh(y - 0.2, [data.tracked_segments[s] for s in segs], 0.4, label='tracked')
    ax_seg.barh(y + 0.2, [data.refined_segments[s] for s in segs], 0.4, label='refined')
    ax_seg.set_yticks(y, segs, fontsize=8)
    ax_seg.set_xlabel('segment length (m)')
    figures.append(('Shape before and after refinement', _png(fig)))
    plt.close(fig)

    if data.sheet:
        figures.append(('Fitted model on the camera images (left | right)',
                        contact_sheet_png(data.sheet)))
    return figures


def contact_sheet_png(sheet) -> str:
    """The contact sheet as a base64 PNG: one row per frame, left and right images."""
    rows = []
    for frame, left, right in sheet:
        row = np.concatenate([left, np.full((left.shape[0], 4, 3), 255, np.uint8), right],
                             axis=1)
        row = row.copy()
        cv2.putText(row, f'frame {frame}', (4, 14), cv2.FONT_HERSHEY_SIMPLEX, 0.45,
                    (255, 255, 0), 1, cv2.LINE_AA)
        rows.append(row)
        rows.append(np.full((4, row.shape[1], 3), 255, np.uint8))
    image = np.concatenate(rows[:-1], axis=0)
    ok, encoded = cv2.imencode('.png', cv2.cvtColor(image, cv2.COLOR_RGB2BGR))
    return base64.b64encode(encoded.tobytes()).decode('ascii')


def report_html(data: ReportData) -> str:
    """The report page (self-contained: every image is an embedded PNG)."""
    parts = [f'<!DOCTYPE html>\n<html><head><meta charset="utf-8"><title>'
             f'{html.escape(data.title)}</title><style>body{{font-family:sans-serif;'
             f'max-width:1100px;margin:auto}} img{{max-width:100%}} td,th{{padding:2px 8px;'
             f'text-align:right}}</style></head><body>',
             f'<h1>{html.escape(data.title)}</h1>', '<ul>']
    parts += [f'<li>{html.escape(line)}</li>' for line in data.lines]
    parts.append('</ul><h2>Segment lengths (m)</h2><table><tr><th>segment</th>'
                 '<th>tracked</th><th>refined</th></tr>')
    for name, before in data.tracked_segments.items():
        parts.append(f'<tr><td>{html.escape(name)}</td><td>{before:.3f}</td>'
                     f'<td>{data.refined_segments[name]:.3f}</td></tr>')
    parts.append('</table>')
    for caption, png in _figures(data):
        parts.append(f'<h2>{html.escape(caption)}</h2>'
                     f'<img alt="{html.escape(caption)}" src="data:image/png;base64,{png}">')
    parts.append('</body></html>\n')
    return '\n'.join(parts)
