"""Camouflage regression (issue 13): clothes printed with the wall's pattern, no lead-in."""

from dataclasses import replace

import numpy as np
import pytest

from bodyfit_ros.driver import DriverConfig
from bodyfit_ros.synth.presets import silhouette_preset
from bodyfit_ros.tools.synthetic_eval import track_rendered

#: Person frames left out of the IoU while the silhouettes settle (as bench_silhouettes).
SETTLE_FRAMES = 5


@pytest.mark.slow
def test_camouflage_without_a_lead_in_keeps_the_silhouettes_on_the_person():
    """The guided silhouettes and the tracker together, 2 s at 320x240.

    Measured (bench_silhouettes.py --only camouflage --no-lead-in-only): 0.68 / 0.67 mean
    IoU left / right, MPJPE 105 mm; before the near region blocked the background's
    learning, the background learned the person's uncovered side and the silhouettes
    shrank: 0.44 / 0.44, 175 mm.
    """
    base = DriverConfig()
    config = replace(base, silhouettes=replace(base.silhouettes, method='guided'))
    run = track_rendered(silhouette_preset('camouflage', 320, 240, 0, 2.0), config,
                         init='clicks')
    assert run.evaluation.coverage_pct == 100.0
    assert run.evaluation.mpjpe_mm < 140.0, run.evaluation.summary()
    for side in ('left', 'right'):
        scored = np.array(run.silhouette_iou[side][SETTLE_FRAMES:])
        assert scored.mean() > 0.6, (side, scored.round(2))
        assert scored.min() > 0.45, (side, scored.round(2))
    assert np.mean(run.model_mask_used[SETTLE_FRAMES:]) == 1.0
