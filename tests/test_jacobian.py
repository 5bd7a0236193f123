"""The stated value-space posterior next to ValueWalk's (``python -m experiments jacobian``)."""

import numpy as np
import pytest

from experiments import jacobian
from experiments.files import read_csv


@pytest.mark.parametrize(
    "options, message",
    [
        ({"size": 1}, "size"),
        ({"num_warmup": 10}, "num_warmup"),  # the adapted Laplace metric needs a window
        ({"num_samples": 1}, "num_samples"),
        ({"seed": -1}, "seed"),
    ],
)
def test_bad_settings_are_refused(options, message):
    with pytest.raises(ValueError, match=message):
        jacobian.JacobianConfig(**options)


def test_the_diagonal_gaussian_wasserstein_distance():
    mean, sd = np.array([0.0, 1.0]), np.array([1.0, 2.0])
    assert jacobian.wasserstein_diagonal(mean, sd, mean, sd) == 0.0
    # W2 of two 1-d normals is sqrt((m1 - m2)^2 + (s1 - s2)^2); components add in squares
    shifted = jacobian.wasserstein_diagonal(mean, sd, mean + [3.0, 0.0], sd + [0.0, 4.0])
    np.testing.assert_allclose(shifted, 5.0)


@pytest.mark.slow
def test_a_run_writes_cells_that_agree_with_its_summary(tmp_path):
    config = jacobian.JacobianConfig(size=2, num_warmup=100, num_samples=300)
    result = jacobian.run(config)
    paths = jacobian.write(result, tmp_path)
    assert [p.name for p in paths] == ["cells.csv", "summary.csv", "jacobian.png"]
    assert (tmp_path / "jacobian.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    cells = read_csv(tmp_path / "cells.csv")
    summary = read_csv(tmp_path / "summary.csv")[0]
    assert [(c["row"], c["column"]) for c in cells] == [(0, 0), (0, 1), (1, 0), (1, 1)]
    assert summary["states"] == 5
    stated = np.array([[c["stated_mean"], c["stated_sd"]] for c in cells])
    valuewalk = np.array([[c["valuewalk_mean"], c["valuewalk_sd"]] for c in cells])
    difference = (valuewalk[:, 0] - stated[:, 0]) / stated[:, 1]
    np.testing.assert_allclose([c["mean_difference_sd"] for c in cells], difference, rtol=1e-5)
    np.testing.assert_allclose([c["sd_ratio"] for c in cells], valuewalk[:, 1] / stated[:, 1])
    np.testing.assert_allclose(
        summary["wasserstein"], np.sqrt(np.sum((stated - valuewalk) ** 2)), rtol=1e-5
    )
    z = np.array([c["mean_difference_z"] for c in cells])
    np.testing.assert_allclose(summary["max_abs_mean_difference_z"], np.max(np.abs(z)))
    # the z divides the same difference by its Monte Carlo error, far below the sd
    assert np.all(np.sign(z) == np.sign(difference))
    assert np.all(np.abs(z) >= np.abs(difference))
    for name in jacobian.POSTERIORS:
        assert summary[f"{name}_max_rhat"] < 1.1 and summary[f"{name}_min_ess"] > 50
