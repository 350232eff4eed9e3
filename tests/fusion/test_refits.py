"""The causal adaptive filter's refits: the schedule and its take-up frames, the likelihood-ratio tests that
keep honest variances, and incremental refits that learn on their new frames with the earlier evidence."""

import dataclasses

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from vkfpos_filter.datasets.simulation import handheld_trajectory, simulate_predictions
from vkfpos_filter.fusion.adaptive import learned_scales, refit_scales
from vkfpos_filter.fusion.backends import choose
from vkfpos_filter.fusion.inputs import prefix, vector_inputs
from vkfpos_filter.fusion.options import FilterOptions
from vkfpos_filter.fusion.refit_schedule import (
    FIRST_REFIT,
    FIRST_TAKE_UP,
    causal_spans,
    refit_frames,
    take_up_frame,
    taken_up_at,
)
from vkfpos_filter.fusion.sequences import filter_sequence
from vkfpos_filter.noise.em import NO_EVIDENCE, map_log_factors


@given(st.integers(1, 5000))
@settings(max_examples=60, deadline=None)
def test_each_refit_is_taken_up_once_at_a_fixed_later_frame(N):
    refits = refit_frames(N)
    take_ups = [k for k in range(N) if taken_up_at(k) is not None]
    assert take_ups == [take_up_frame(c) for c in refits]  # every take-up frame is one of the N
    assert all(c < take_up_frame(c) < 2 * c for c in refits)  # after its refit, before the next
    assert [taken_up_at(k) for k in take_ups] == refits
    spans = causal_spans(np.ones((1, N), bool))
    assert [lo for lo, _, _ in spans] == [0] + take_ups and spans[-1][1] == N
    assert [c for _, _, c in spans] == [0] + refits


def test_the_first_learned_factors_are_taken_up_after_the_first_refit():
    assert FIRST_TAKE_UP == take_up_frame(FIRST_REFIT) > FIRST_REFIT


def _honest(n, seed):
    t, T = handheld_trajectory(n, seed=seed)
    return simulate_predictions(t, T, seed=seed + 1, heteroscedastic=0.3, outlier_rate=0.02), T


@pytest.mark.parametrize("seed", [211, 213, 215])
def test_honest_variances_come_out_as_they_went_in(seed):
    """Honest heteroscedastic variances with gross APR errors: no refit rejects the networks' variances at
    the 99.9 % level, so the default filter is the fixed one (at 95 % some refits moved an RPR factor to
    x0.12 or x6 on such inputs)."""
    p, _ = _honest(1000, seed)
    adaptive, fixed = filter_sequence(p), filter_sequence(p, noise="fixed")
    assert adaptive.noise.apr == (1.0, 1.0) and adaptive.noise.rpr == (1.0, 1.0)
    np.testing.assert_array_equal(adaptive.poses, fixed.poses)


def _overconfident(n, seed):
    t, T = handheld_trajectory(n, seed=seed)
    p = simulate_predictions(t, T, seed=seed + 1, heteroscedastic=0.3, outlier_rate=0.02)
    shift = np.log(0.1)
    return dataclasses.replace(p, apr_log_var=p.apr_log_var + shift, rpr_log_var=p.rpr_log_var + shift), T


def test_variances_off_by_ten_are_found_at_the_first_refit_or_the_next():
    """Both networks' variances reported x0.1 (gross APR errors too): the refit on the first 40 frames finds
    the factor of 10 in most sequences (8 of these 10); in the others EM on 40 frames, with most APRs
    gated out, ends far off (an RPR factor of 10^4 in one), and the refits on every frame at 80 and 160
    correct it: by frame 400 every sequence has it."""
    found = 0
    for seed in range(230, 240):
        p, _ = _overconfident(FIRST_REFIT, seed)
        apr, valid, rpr = vector_inputs([p], 1.0, 1.0)
        scales = refit_scales(apr, valid, rpr, FilterOptions(), choose(), None)
        found += all(4.0 < f < 25.0 for f in scales.apr)
        if seed in (232, 239):  # the two found far off here
            later = filter_sequence(_overconfident(400, seed)[0]).noise
            assert all(4.0 < f < 25.0 for f in later.apr + later.rpr)
    assert found >= 7


def test_map_m_step_with_carried_evidence_equals_it_on_all_the_ratios():
    rng = np.random.default_rng(5)
    ratios = rng.chisquare(3, size=(1, 200, 2)) / 3 * np.array([2.0, 0.5])
    mask = rng.random((1, 200)) < 0.9
    mu = np.array([0.3, -0.2])
    first, rest = mask.copy(), mask.copy()
    first[:, 120:], rest[:, :120] = False, False
    carried = (ratios[first].sum(axis=0), int(first.sum()))
    np.testing.assert_allclose(
        map_log_factors(ratios, rest, mu, carried), map_log_factors(ratios, mask, mu), rtol=1e-12
    )


def test_evidence_is_a_sum_and_its_likelihood_peaks_at_the_mean_ratio():
    rng = np.random.default_rng(6)
    apr, rpr = rng.chisquare(3, size=(1, 50, 2)) / 3 * 2.0, rng.chisquare(3, size=(1, 49, 2)) / 3 * 0.5
    kept, steps = np.ones((1, 50), bool), np.ones((1, 49), bool)
    whole = NO_EVIDENCE.joined(50, apr, kept, rpr, steps)
    halves = NO_EVIDENCE.joined(20, apr[:, :20], kept[:, :20], rpr[:, :19], steps[:, :19])
    halves = halves.joined(50, apr[:, 20:], kept[:, 20:], rpr[:, 19:], steps[:, 19:])
    np.testing.assert_allclose(np.concatenate((halves.apr_sum, halves.rpr_sum)),
                               np.concatenate((whole.apr_sum, whole.rpr_sum)), rtol=1e-12)  # fmt: skip
    assert (halves.frames, halves.apr_count, halves.rpr_count) == (50, 50, 49)
    best = np.log(np.concatenate((whole.apr_sum / 50, whole.rpr_sum / 49)))
    for step in np.eye(4) * 0.05:
        assert whole.log_likelihood(best) > max(whole.log_likelihood(best + step), whole.log_likelihood(best - step))


def test_an_incremental_refit_learns_what_a_refit_on_every_frame_learns():
    """Reported variances off by x3 and x0.3: the refit at 320 on frames 160-319 with the evidence of 0-159
    finds the APR factors a refit on all 320 frames finds to 2 %, in fewer EM steps."""
    t, T = handheld_trajectory(320, seed=219)
    p = simulate_predictions(t, T, seed=220, heteroscedastic=0.3)
    p = dataclasses.replace(p, apr_log_var=p.apr_log_var + np.log(3.0), rpr_log_var=p.rpr_log_var + np.log(0.3))
    apr, valid, rpr = vector_inputs([p], 1.0, 1.0)
    options, backend = FilterOptions(), choose()
    first = refit_scales(prefix(apr, 160), valid[:, :160], prefix(rpr, 159), options, backend, None)
    assert first.evidence is not None and first.evidence.frames == 160
    step = refit_scales(apr, valid, rpr, options, backend, first)
    whole = learned_scales(apr, valid, rpr, options, backend, previous=first)
    assert step.evidence.frames == 320
    np.testing.assert_allclose(step.apr, whole.apr, rtol=0.02)  # the APR's: well identified
    for rpr in (step.rpr, whole.rpr):  # the RPR's, less identified (1/0.3 the truth): within 30 % of it
        np.testing.assert_allclose(rpr, 1 / 0.3, rtol=0.3)
    assert step.apr[0] == pytest.approx(1 / 3, rel=0.1) and step.iterations < whole.iterations


def test_a_refit_whose_new_frames_persist_refits_on_every_frame(monkeypatch):
    """Where the new frames' APR errors look persistent, the refit goes back to every frame (the AR(1)
    inflation needs the variogram over all of them)."""
    import vkfpos_filter.fusion.adaptive as adaptive

    t, T = handheld_trajectory(320, seed=221)
    white = simulate_predictions(t[:160], T[:160], seed=222)
    persistent = simulate_predictions(t, T, seed=222, apr_correlation=0.95)
    p = dataclasses.replace(persistent, apr_pose=np.concatenate((white.apr_pose, persistent.apr_pose[160:])))
    apr, valid, rpr = vector_inputs([p], 1.0, 1.0)
    options, backend = FilterOptions(), choose()
    first = refit_scales(prefix(apr, 160), valid[:, :160], prefix(rpr, 159), options, backend, None)
    windows = []
    learn = adaptive.learned_scales
    monkeypatch.setattr(
        adaptive, "learned_scales", lambda a, v, *rest, **kw: windows.append(v.shape[1]) or learn(a, v, *rest, **kw)
    )
    scales = refit_scales(apr, valid, rpr, options, backend, first)
    assert windows == [160, 320] and max(scales.apr_correlation) > 0.5
