"""evaluate: accuracy of predicted keypoints against the synthetic truth (DESIGN.md §7).

``evaluate TRUTH PRED [--json]`` where TRUTH is a ``truth.csv`` or the directory holding
it (and, optionally, ``shape.yaml`` with the true segment lengths) and PRED a
``keypoints.csv`` (DESIGN.md §5). Frames are paired by ``stamp_ns``. Printed: MPJPE,
PA-MPJPE, per-keypoint errors, limb-length errors and coverage, ending with one line::

    summary: MPJPE 23.4 mm, PA-MPJPE 18.1 mm, limb-length error 3.2 %, coverage 100.0 %
    (60/60 frames)

(on one line).

Definitions (all errors are Euclidean distances):

- MPJPE: mean over all paired (frame, keypoint) of ``|p - t|``, in mm.
- PA-MPJPE: the same after aligning each predicted frame to its truth frame with the
  similarity transform (rotation, translation, scale) of least squares (Umeyama 1991).
- Limb-length error: per segment of ``bodyfit_ros.keypoints.SEGMENTS``, the median
  predicted length over the predicted frames vs the true length (``shape.yaml`` when
  given, else the median over the truth frames), ``|pred - true| / true`` in %; the
  reported figure is the mean over the segments.
- Coverage: the percentage of truth frames with a prediction.

Python API: :func:`evaluate_keypoints` (returns an :class:`EvaluationResult`),
:func:`read_keypoints_csv`, :func:`write_keypoints_csv`, :func:`read_shape_yaml`.
"""

import argparse
import csv
import json
import math
import os
import sys
from collections.abc import Mapping
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from bodyfit_ros.errors import EvaluationError
from bodyfit_ros.keypoints import KEYPOINT_INDEX, KEYPOINT_NAMES, SEGMENTS
from bodyfit_ros.tools.cli import run_tool
from bodyfit_ros.yaml_file import read_yaml

CSV_COLUMNS = ('frame', 'stamp_ns', 'name', 'x', 'y', 'z')


@dataclass(frozen=True, eq=False)
class KeypointTable:
    """Keypoints per frame, keyed by stamp.

    Attributes
    ----------
    stamps : ndarray, shape (F,), int64
        Sorted, unique header stamps (ns).
    frames : ndarray, shape (F,), int64
        Left image index of each stamp.
    points : ndarray, shape (F, 15, 3)
        Metres; NaN where a keypoint is missing.
    source : str
        Where it came from (for messages).
    """

    stamps: np.ndarray
    frames: np.ndarray
    points: np.ndarray
    source: str = '<memory>'

    def __len__(self) -> int:
        return len(self.stamps)

    @classmethod
    def from_arrays(cls, stamps, points, frames=None, source: str = '<memory>'):
        """Build from ``stamps`` (F,), ``points`` (F, 15, 3) and optional ``frames`` (F,)."""
        stamps = np.asarray(stamps, dtype=np.int64).reshape(-1)
        points = np.asarray(points, dtype=float)
        if points.shape != (len(stamps), len(KEYPOINT_NAMES), 3):
            raise EvaluationError(f'{source}: points must have shape ({len(stamps)}, '
                                  f'{len(KEYPOINT_NAMES)}, 3), got {points.shape}')
        frames = (np.arange(len(stamps), dtype=np.int64) if frames is None
                  else np.asarray(frames, dtype=np.int64).reshape(-1))
        if len(np.unique(stamps)) != len(stamps):
            raise EvaluationError(f'{source}: duplicate stamp_ns')
        if np.any(np.isinf(points)):
            raise EvaluationError(f'{source}: infinite coordinates')
        order = np.argsort(stamps)
        return cls(stamps[order], frames[order], points[order], source)

    @classmethod
    def from_mapping(cls, mapping: Mapping, source: str = '<memory>'):
        """Build from ``{stamp_ns: (15, 3) array}``."""
        stamps = sorted(int(s) for s in mapping)
        points = np.array([np.asarray(mapping[s], dtype=float) for s in stamps]).reshape(
            len(stamps), len(KEYPOINT_NAMES), 3)
        return cls.from_arrays(stamps, points, source=source)


def read_keypoints_csv(path: str | os.PathLike) -> KeypointTable:
    """Read a ``keypoints.csv`` / ``truth.csv`` (header ``frame,stamp_ns,name,x,y,z``).

    Raises
    ------
    EvaluationError
        Missing columns, unknown keypoint names, unparsable or non-finite numbers, a
        keypoint given twice in one frame, or one stamp with two frame indices; the
        message names the file and line.
    """
    path = Path(path)
    if not path.is_file():
        raise EvaluationError(f'no such file: {path}')
    try:
        return _read_keypoints_csv(path)
    except UnicodeDecodeError:
        raise EvaluationError(f'{path} is not a UTF-8 text file') from None
    except csv.Error as err:
        raise EvaluationError(f'{path}: not a CSV file ({err})') from None


def _read_keypoints_csv(path: Path) -> KeypointTable:
    with path.open(newline='', encoding='utf-8') as handle:
        reader = csv.DictReader(handle)
        header = [h.strip() for h in (reader.fieldnames or [])]
        missing = [c for c in CSV_COLUMNS if c not in header]
        if missing:
            raise EvaluationError(f'{path}: header must contain {",".join(CSV_COLUMNS)}; '
                                  f'missing {",".join(missing)}')
        reader.fieldnames = header
        frames: dict[int, int] = {}
        points: dict[int, np.ndarray] = {}
        for line, row in enumerate(reader, start=2):
            try:
                stamp = int(row['stamp_ns'])
                frame = int(row['frame'])
                xyz = [float(row[c]) for c in 'xyz']
            except (TypeError, ValueError) as err:
                raise EvaluationError(f'{path}:{line}: cannot parse row {row}') from err
            if not (0 <= stamp < 2**63 and 0 <= frame < 2**63):
                raise EvaluationError(f'{path}:{line}: stamp_ns and frame must be in '
                                      f'[0, 2^63), got {stamp} and {frame}')
            name = (row['name'] or '').strip()
            if name not in KEYPOINT_INDEX:
                raise EvaluationError(f'{path}:{line}: unknown keypoint name {name!r}')
            if not all(math.isfinite(v) for v in xyz):
                raise EvaluationError(f'{path}:{line}: non-finite coordinate')
            if frames.setdefault(stamp, frame) != frame:
                raise EvaluationError(f'{path}:{line}: stamp_ns {stamp} has frame {frame} '
                                      f'and {frames[stamp]}')
            pts = points.setdefault(stamp, np.full((len(KEYPOINT_NAMES), 3), np.nan))
            k = KEYPOINT_INDEX[name]
            if not np.isnan(pts[k, 0]):
                raise EvaluationError(f'{path}:{line}: {name} given twice for stamp_ns '
                                      f'{stamp}')
            pts[k] = xyz
    stamps = sorted(points)
    return KeypointTable.from_arrays(
        stamps, np.array([points[s] for s in stamps]).reshape(-1, len(KEYPOINT_NAMES), 3),
        [frames[s] for s in stamps], source=str(path))


def write_keypoints_csv(path: str | os.PathLike, table: KeypointTable) -> Path:
    """Write ``table`` as ``keypoints.csv`` (missing keypoints are left out)."""
    from bodyfit_ros.atomic import write_text_atomic

    lines = [','.join(CSV_COLUMNS)]
    for stamp, frame, pts in zip(table.stamps, table.frames, table.points, strict=True):
        for name, (x, y, z) in zip(KEYPOINT_NAMES, pts, strict=True):
            if np.isfinite(x):
                lines.append(f'{int(frame)},{int(stamp)},{name},{x:.6f},{y:.6f},{z:.6f}')
    return write_text_atomic(path, '\n'.join(lines) + '\n')


def read_shape_yaml(path: str | os.PathLike) -> dict[str, float]:
    """True segment lengths (metres) from a ``shape.yaml`` (key ``segment_lengths_m``)."""
    path = Path(path)
    doc = read_yaml(path, 'shape file', EvaluationError)
    lengths = doc.get('segment_lengths_m') if isinstance(doc, dict) else None
    if not isinstance(lengths, dict):
        raise EvaluationError(f'{path}: expected a mapping segment_lengths_m')
    out = {}
    for name, value in lengths.items():
        if name not in SEGMENTS:
            raise EvaluationError(f'{path}: unknown segment {name!r}')
        try:
            out[name] = float(value)
        except (TypeError, ValueError) as err:
            raise EvaluationError(f'{path}: segment {name} is not a number') from err
        if not (math.isfinite(out[name]) and out[name] > 0):
            raise EvaluationError(f'{path}: segment {name} must be a positive length')
    return out


@dataclass(frozen=True)
class EvaluationResult:
    """Accuracy figures of one prediction against one truth.

    Attributes
    ----------
    mpjpe_mm, pa_mpjpe_mm : float
        Mean per-joint position error, raw and after per-frame Procrustes with scale.
    per_keypoint_mm : dict of str to float
        Mean error per keypoint (NaN if never predicted).
    limb_length_error_pct : float
        Mean over the segments of the relative length error.
    segment_errors_pct, segment_true_m, segment_pred_m : dict of str to float
    coverage_pct : float
    truth_frames, matched_frames : int
    unmatched_predictions : int
        Predicted frames whose stamp is in no truth frame.
    frame_index_mismatches : int
        Matched frames whose ``frame`` column differs between the files.
    per_frame_mpjpe_mm : dict of int to float
        MPJPE of every matched frame, keyed by stamp_ns.
    """

    mpjpe_mm: float
    pa_mpjpe_mm: float
    per_keypoint_mm: dict
    limb_length_error_pct: float
    segment_errors_pct: dict
    segment_true_m: dict
    segment_pred_m: dict
    coverage_pct: float
    truth_frames: int
    matched_frames: int
    unmatched_predictions: int
    frame_index_mismatches: int
    per_frame_mpjpe_mm: dict = field(default_factory=dict)

    def summary(self) -> str:
        """The one-line summary."""
        return (f'summary: MPJPE {self.mpjpe_mm:.1f} mm, PA-MPJPE {self.pa_mpjpe_mm:.1f} mm, '
                f'limb-length error {self.limb_length_error_pct:.1f} %, coverage '
                f'{self.coverage_pct:.1f} % ({self.matched_frames}/{self.truth_frames} '
                f'frames)')

    def to_json(self) -> dict:
        """A JSON-ready dict (NaN → null)."""
        def clean(value):
            if isinstance(value, dict):
                return {str(k): clean(v) for k, v in value.items()}
            if isinstance(value, float) and not math.isfinite(value):
                return None
            return value
        return clean(asdict(self))


def procrustes_align(pred: np.ndarray, truth: np.ndarray) -> np.ndarray:
    """Similarity transform of ``pred`` that best fits ``truth`` (least squares).

    Solves ``min_{s, R, t} sum_i |s R p_i + t - q_i|^2`` with ``R`` a rotation (Umeyama's
    closed form, reflections excluded).

    Parameters
    ----------
    pred, truth : ndarray, shape (N, 3)
        Corresponding points, N >= 3.

    Returns
    -------
    ndarray, shape (N, 3)
        The aligned prediction.
    """
    mu_p, mu_t = pred.mean(axis=0), truth.mean(axis=0)
    P, T = pred - mu_p, truth - mu_t
    var_p = (P ** 2).sum()
    if var_p <= 1e-18:
        return np.broadcast_to(mu_t, pred.shape).copy()
    U, S, Vt = np.linalg.svd(T.T @ P)
    d = np.sign(np.linalg.det(U @ Vt)) or 1.0
    D = np.diag([1.0, 1.0, d])
    R = U @ D @ Vt
    scale = float(np.trace(np.diag(S) @ D) / var_p)
    return scale * P @ R.T + mu_t


def _as_table(value, name: str) -> KeypointTable:
    if isinstance(value, KeypointTable):
        return value
    if isinstance(value, (str, os.PathLike)):
        return read_keypoints_csv(value)
    if isinstance(value, Mapping):
        return KeypointTable.from_mapping(value, source=name)
    raise EvaluationError(f'{name}: expected a KeypointTable, a path or a mapping '
                          f'stamp_ns -> (15, 3) array, got {type(value).__name__}')


def _segment_lengths(points: np.ndarray) -> dict[str, float]:
    out = {}
    for seg, (a, b) in SEGMENTS.items():
        d = np.linalg.norm(points[:, KEYPOINT_INDEX[a]] - points[:, KEYPOINT_INDEX[b]], axis=1)
        d = d[np.isfinite(d)]
        out[seg] = float(np.median(d)) if d.size else math.nan
    return out


def evaluate_keypoints(truth, pred, segment_truth: Mapping[str, float] | None = None,
                       ) -> EvaluationResult:
    """Compare predicted keypoints with the truth (frames paired by stamp_ns).

    Parameters
    ----------
    truth, pred : KeypointTable, path-like or mapping ``{stamp_ns: (15, 3)}``
        Metres, same frame. Truth must be complete (all 15 keypoints per frame).
    segment_truth : mapping, optional
        True segment lengths (metres), e.g. from :func:`read_shape_yaml`; default: the
        median lengths of the truth frames.

    Returns
    -------
    EvaluationResult

    Raises
    ------
    EvaluationError
        Malformed input, an incomplete truth, or no predicted frame pairing with a truth
        frame.
    """
    truth = _as_table(truth, 'truth')
    pred = _as_table(pred, 'prediction')
    if len(truth) == 0:
        raise EvaluationError(f'{truth.source}: no truth frames')
    if np.isnan(truth.points).any():
        raise EvaluationError(f'{truth.source}: truth frames must have all '
                              f'{len(KEYPOINT_NAMES)} keypoints')
    if len(pred) == 0:
        raise EvaluationError(f'{pred.source}: no predicted frames')
    common, ti, pi = np.intersect1d(truth.stamps, pred.stamps, return_indices=True)
    if common.size == 0:
        raise EvaluationError(
            f'no predicted frame pairs with a truth frame by stamp_ns (truth '
            f'{truth.stamps[0]}..{truth.stamps[-1]}, prediction {pred.stamps[0]}..'
            f'{pred.stamps[-1]}): wrong files?')
    T = truth.points[ti]
    P = pred.points[pi]
    err = np.linalg.norm(P - T, axis=2) * 1000.0  # (F, 15) mm, NaN where not predicted
    present = np.isfinite(err)
    if not present.any():
        raise EvaluationError(f'{pred.source}: the paired frames hold no keypoint')
    pa = []
    for f in range(len(common)):
        ok = present[f]
        if ok.sum() >= 3:
            aligned = procrustes_align(P[f, ok], T[f, ok])
            pa.extend(np.linalg.norm(aligned - T[f, ok], axis=1) * 1000.0)
    per_kp = {name: (float(np.nanmean(err[:, k])) if present[:, k].any() else math.nan)
              for k, name in enumerate(KEYPOINT_NAMES)}
    true_len = dict(segment_truth) if segment_truth else _segment_lengths(truth.points)
    pred_len = _segment_lengths(pred.points)
    seg_err = {s: abs(pred_len[s] - true_len[s]) / true_len[s] * 100.0
               for s in SEGMENTS if s in true_len and math.isfinite(pred_len[s])}
    per_frame = {int(s): float(np.nanmean(e)) for s, e, ok in zip(common, err, present,
                                                                   strict=True) if ok.any()}
    return EvaluationResult(
        mpjpe_mm=float(err[present].mean()),
        pa_mpjpe_mm=float(np.mean(pa)) if pa else math.nan,
        per_keypoint_mm=per_kp,
        limb_length_error_pct=float(np.mean(list(seg_err.values()))) if seg_err else math.nan,
        segment_errors_pct=seg_err,
        segment_true_m={s: float(v) for s, v in true_len.items()},
        segment_pred_m=pred_len,
        coverage_pct=100.0 * len(common) / len(truth),
        truth_frames=len(truth),
        matched_frames=int(len(common)),
        unmatched_predictions=int(len(pred) - len(common)),
        frame_index_mismatches=int(np.sum(truth.frames[ti] != pred.frames[pi])),
        per_frame_mpjpe_mm=per_frame)


def resolve_truth(path: str | os.PathLike) -> tuple[Path, Path | None]:
    """``(truth.csv, shape.yaml or None)`` for a truth file or a directory holding it."""
    path = Path(path)
    if path.is_dir():
        csv_path = path / 'truth.csv'
        if not csv_path.is_file():
            raise EvaluationError(f'{path} holds no truth.csv')
        shape = path / 'shape.yaml'
        return csv_path, shape if shape.is_file() else None
    if not path.is_file():
        raise EvaluationError(f'no such truth file or directory: {path}')
    shape = path.with_name('shape.yaml')
    return path, shape if shape.is_file() else None


def format_report(result: EvaluationResult, truth_name: str, pred_name: str) -> str:
    """The human-readable report, ending with the summary line."""
    lines = [f'truth: {truth_name} ({result.truth_frames} frames)',
             f'prediction: {pred_name} ({result.matched_frames} frames paired, '
             f'{result.unmatched_predictions} without a truth frame)']
    if result.frame_index_mismatches:
        lines.append(f'warning: {result.frame_index_mismatches} paired frames have a '
                     f'different frame index')
    lines.append('per-keypoint error (mm):')
    lines += [f'  {name:<12s} {value:8.1f}' for name, value in result.per_keypoint_mm.items()]
    lines.append('segment lengths (m):   true    pred   error %')
    for seg in SEGMENTS:
        if seg in result.segment_errors_pct:
            lines.append(f'  {seg:<16s} {result.segment_true_m[seg]:7.3f} '
                         f'{result.segment_pred_m[seg]:7.3f} '
                         f'{result.segment_errors_pct[seg]:8.1f}')
    worst = max(result.per_frame_mpjpe_mm.values())
    lines.append(f'per-frame MPJPE: median '
                 f'{np.median(list(result.per_frame_mpjpe_mm.values())):.1f} mm, '
                 f'worst {worst:.1f} mm')
    lines.append(result.summary())
    return '\n'.join(lines)


def build_parser() -> argparse.ArgumentParser:
    """The command-line interface."""
    p = argparse.ArgumentParser(
        prog='evaluate',
        description='Compare predicted keypoints (keypoints.csv) with the truth: MPJPE, '
                    'PA-MPJPE, per-keypoint errors, limb-length error and coverage; frames '
                    'are paired by stamp_ns.')
    p.add_argument('truth', type=Path,
                   help='truth.csv, or the directory holding truth.csv (and shape.yaml)')
    p.add_argument('pred', type=Path,
                   help='predicted keypoints.csv, or a directory holding one (a refine_shape '
                        'output)')
    p.add_argument('--shape', type=Path, default=None,
                   help='shape.yaml with the true segment lengths (default: beside truth)')
    p.add_argument('--json', action='store_true', help='print the result as JSON')
    return p


def _main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    truth_csv, shape = resolve_truth(args.truth)
    shape = args.shape or shape
    lengths = read_shape_yaml(shape) if shape is not None else None
    pred = args.pred / 'keypoints.csv' if args.pred.is_dir() else args.pred
    result = evaluate_keypoints(read_keypoints_csv(truth_csv), read_keypoints_csv(pred),
                                segment_truth=lengths)
    if args.json:
        print(json.dumps(result.to_json(), indent=2, sort_keys=True))
    else:
        print(format_report(result, str(truth_csv), str(pred)))
    return 0


def main(argv=None) -> None:
    """Console-script entry point."""
    sys.exit(run_tool('evaluate', _main, argv))


if __name__ == '__main__':
    main()
