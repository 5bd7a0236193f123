"""The chains' programs run with one BLAS thread, and the user's setting comes back after."""

import contextlib

import numpy as np
import numpyro.distributions as dist
import pytest
from conftest import THREE_STATE_TRANSITIONS
from threadpoolctl import threadpool_info, threadpool_limits

import inference.runtime.sampling
from inference import MH, fit
from inference.runtime.cores import single_threaded_blas
from models import MDP, Demonstration


def _blas_threads():
    return {i["filepath"]: i["num_threads"] for i in threadpool_info() if i["user_api"] == "blas"}


def test_blas_runs_on_one_thread_inside_and_as_before_after():
    assert _blas_threads(), "no BLAS library loaded: nothing to check"
    # a user's own setting, 2 threads, is what must come back
    with threadpool_limits(limits=2, user_api="blas"):
        before = _blas_threads()
        assert set(before.values()) == {2}
        with single_threaded_blas():
            assert set(_blas_threads().values()) == {1}
        assert _blas_threads() == before


@pytest.mark.slow
def test_fits_sample_inside_the_limit(monkeypatch):
    seen = []

    @contextlib.contextmanager
    def recording():
        with single_threaded_blas():
            seen.append(set(_blas_threads().values()))
            yield

    monkeypatch.setattr(inference.runtime.sampling, "single_threaded_blas", recording)
    mdp = MDP(THREE_STATE_TRANSITIONS, discount=0.9)
    demo = Demonstration(mdp, [0, 1, 2], [1, 1, 0])
    post = fit(mdp, demo, dist.Uniform(-1.0, 1.0), kernel=MH(), num_warmup=10, num_samples=5)
    assert np.all(np.isfinite(post.samples["reward"]))
    assert seen == [{1}]
