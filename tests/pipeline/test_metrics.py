"""Tracking metrics on hand-made point sets."""

import numpy as np
import pytest

from pipeline.metrics import tracking_metrics


def test_metrics_match_hand_computation():
    target = np.zeros((4, 3))
    sim = np.array([[0.005, 0, 0], [0, 0.015, 0], [0, 0, 0.025], [0.04, 0, 0]])
    m = tracking_metrics(sim, target)
    d = np.array([0.005, 0.015, 0.025, 0.04])
    assert m["mean_m"] == pytest.approx(d.mean())
    assert m["rmse_m"] == pytest.approx(np.sqrt((d**2).mean()))
    assert (m["pck_1cm"], m["pck_2cm"], m["pck_3cm"]) == (0.25, 0.5, 0.75)


def test_identical_sets_are_perfect_and_shapes_checked():
    x = np.random.default_rng(0).normal(size=(10, 3))
    m = tracking_metrics(x, x)
    assert m["mean_m"] == 0 and m["pck_1cm"] == 1.0
    with pytest.raises(ValueError, match="must both have shape"):
        tracking_metrics(x, x[:5])
