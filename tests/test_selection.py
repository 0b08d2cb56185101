"""Model selection over N: AE (Eq 19), BIC (Eq 20), the normalised joint criterion J(N) (Sec 3.10)."""

from __future__ import annotations

import pickle

import numpy as np
import pytest

from core.errors import ConfigurationError
from core.hsmm import HSMM
from core.hsmm.reference import sample_left_to_right
from core.metrics import alignment_error
from core.selection import (
    CandidateTask,
    choose_admitted,
    collapsed_fraction,
    common_decimation,
    effective_bic,
    fit_candidate,
    joint_criterion,
    merge_weakest_state,
    normalise_curve,
    select_n_phases,
    state_separation,
    transition_separation,
)

SEED = 31


def _three_phase_data(n_demos: int = 5):
    rng = np.random.default_rng(SEED)
    means = np.array([[0.0, 0.0], [3.0, 0.0], [3.0, 3.0]])
    obs, bnd = sample_left_to_right(
        means, np.full((3, 2), 0.5), np.full(3, 25.0), np.array([1.6, 2.0, 1.4]), n_demos, rng
    )
    return obs, bnd


class CountingExecutor:
    """An executor that records how it was used (and pickles the work, as a process pool would)."""

    def __init__(self) -> None:
        self.calls = 0
        self.items = 0

    def map(self, fn, items):  # type: ignore[no-untyped-def]
        self.calls += 1
        items = list(items)
        self.items += len(items)
        fn = pickle.loads(pickle.dumps(fn))
        return [fn(pickle.loads(pickle.dumps(it))) for it in items]


def test_normalised_curves_and_joint_criterion_by_hand() -> None:
    ae = np.array([4.0, 2.0, 1.0, 1.0])
    bic = np.array([10.0, 11.0, 14.0, 20.0])
    np.testing.assert_allclose(normalise_curve(ae), [1.0, 1 / 3, 0.0, 0.0], atol=1e-11)
    ae_n, bic_n, j = joint_criterion(ae, bic)
    np.testing.assert_allclose(bic_n, [0.0, 0.1, 0.4, 1.0], atol=1e-11)
    np.testing.assert_allclose(j, ae_n + bic_n)
    np.testing.assert_allclose(j, [1.0, 1 / 3 + 0.1, 0.4, 1.0], atol=1e-11)
    # a constant curve normalises to zeros (ε keeps it finite)
    np.testing.assert_array_equal(normalise_curve([5.0, 5.0, 5.0]), [0.0, 0.0, 0.0])


def test_selection_finds_the_generating_number_of_phases() -> None:
    obs, _ = _three_phase_data()
    res = select_n_phases(obs, (2, 3, 4, 5), dt=0.1, hsmm_options={"n_init": 1, "random_state": SEED})
    assert res.n_values.tolist() == [2, 3, 4, 5]
    assert res.best_bic == 3, f"seed {SEED}: BIC {res.bic}"
    assert res.best == 3, f"seed {SEED}: J {res.j}"
    np.testing.assert_allclose(res.j, res.ae_norm + res.bic_norm)
    assert res.j[res.n_values.tolist().index(res.best)] == res.j.min()
    for cand in res.candidates:
        assert all(b.shape == (cand.n_states - 1,) for b in cand.boundaries)
        assert cand.ae == pytest.approx(alignment_error(cand.boundaries, 0.1))  # Eq (19) in seconds
        n_obs = sum(X.shape[0] for X in obs)
        assert cand.bic == pytest.approx(-2 * cand.model.score(obs) + cand.n_parameters * np.log(n_obs))


def test_bic_penalty_ignores_forbidden_transitions() -> None:
    obs, _ = _three_phase_data(3)
    cand = fit_candidate(CandidateTask(3, obs, None, {"n_init": 1, "max_iter": 3}, 1.0))
    k = 2
    assert cand.n_parameters == 3 * (k + k * (k + 1) // 2 + 2)  # no start / transition parameters


def test_executor_runs_the_sweep_and_the_worker_pickles() -> None:
    obs, _ = _three_phase_data(3)
    ex = CountingExecutor()
    res = select_n_phases(obs, (2, 3), hsmm_options={"n_init": 1, "max_iter": 5}, executor=ex)
    # the sweep with its merge source N = 4, then the merged restarts of N = 2 from 3 and N = 3 from 4
    assert ex.calls == 2 and ex.items == 5
    assert [c.n_states for c in res.candidates] == [2, 3]  # the merge source is not a candidate
    serial = select_n_phases(obs, (2, 3), hsmm_options={"n_init": 1, "max_iter": 5})
    np.testing.assert_allclose(res.bic, serial.bic)
    np.testing.assert_allclose(res.ae, serial.ae)


def test_init_boundaries_and_progress_are_used() -> None:
    obs, bnd = _three_phase_data(3)
    seen: list[int] = []
    events: list[dict] = []

    def init(n: int) -> list[np.ndarray] | None:
        seen.append(n)
        return [b.copy() for b in bnd] if n == 3 else None

    res = select_n_phases(
        obs,
        (2, 3),
        init_boundaries=init,
        hsmm_options={"n_init": 1},
        progress=lambda stage, **kw: events.append(dict(kw, stage=stage)),
    )
    assert seen == [2, 3, 4]  # N = 4: the merge source of the largest candidate
    assert [e["n_states"] for e in events] == [2, 3] and events[0]["stage"] == "selection"
    for b_hat, b in zip(res.candidate(3).boundaries, bnd):
        assert np.abs(b_hat - b).max() <= 3


def test_all_candidates_share_one_decimation() -> None:
    rng = np.random.default_rng(SEED)
    obs, _ = sample_left_to_right(
        np.array([[0.0], [3.0], [6.0]]), np.full((3, 1), 0.4), np.full(3, 30.0), np.full(3, 12.0), 2, rng
    )  # phases of ~360 samples
    res = select_n_phases(obs, (2, 3), hsmm_options={"n_init": 1, "max_iter": 3, "duration_budget": 128})
    r = {c.model.decimation_ for c in res.candidates}
    assert len(r) == 1
    assert r.pop() == common_decimation([X.shape[0] for X in obs], 2, 128) > 1


def test_selection_errors() -> None:
    obs, _ = _three_phase_data(2)
    with pytest.raises(ConfigurationError, match="n_values"):
        select_n_phases(obs, (3,))
    res = select_n_phases(obs, (2, 3), hsmm_options={"n_init": 1, "max_iter": 2})
    with pytest.raises(ConfigurationError, match="candidates"):
        res.candidate(7)
    assert isinstance(res.candidate(2).model, HSMM)
    assert set(res.to_dict()) >= {"n_values", "ae", "bic", "ae_norm", "bic_norm", "j", "best"}


def test_effective_bic_by_hand_and_as_the_default_criterion() -> None:
    # c = 1 is Eq (20); c tempers the likelihood and shrinks the sample count
    assert effective_bic(-100.0, 10, 1000, 1.0) == pytest.approx(200.0 + 10 * np.log(1000))
    assert effective_bic(-100.0, 10, 1000, 4.0) == pytest.approx(50.0 + 10 * np.log(250))
    assert effective_bic(-100.0, 10, 1000, 0.3) == effective_bic(-100.0, 10, 1000, 1.0)  # c is at least 1
    obs, _ = _three_phase_data()
    options = {"n_init": 1, "random_state": SEED}
    res = select_n_phases(obs, (2, 3, 4, 5), dt=0.1, hsmm_options=options, correlation_time=0.3)
    for cand, value in zip(res.candidates, res.bic_eff):
        c = 0.3 / (0.1 * cand.model.decimation_)
        assert value == pytest.approx(effective_bic(cand.log_likelihood, cand.n_parameters, cand.n_obs, c))
    assert res.criterion == "effective-bic" and res.best == res.best_bic_eff == 3
    paper = select_n_phases(obs, (2, 3, 4, 5), dt=0.1, hsmm_options=options, criterion="j")
    assert paper.best == paper.best_j == int(paper.n_values[np.argmin(paper.j)])
    with pytest.raises(ConfigurationError, match="criterion"):
        select_n_phases(obs, (2, 3), dt=0.1, criterion="aic")


def test_state_separation_by_hand() -> None:
    # half-way between the neighbours, equal to a neighbour, off the segment by 2, beyond its end (clipped λ)
    assert state_separation(np.array([[0.0, 0.0], [1.0, 0.0], [2.0, 0.0]])) == pytest.approx([0.0])
    assert state_separation(np.array([[0.0, 0.0], [0.0, 0.0], [2.0, 0.0]])) == pytest.approx([0.0])
    assert state_separation(np.array([[0.0, 0.0], [1.0, 2.0], [2.0, 0.0]])) == pytest.approx([2.0])
    assert state_separation(np.array([[0.0, 0.0], [3.0, 1.0], [2.0, 0.0]])) == pytest.approx([np.sqrt(2.0)])
    # one value per interior state; neighbours that coincide leave the plain distance
    sep = state_separation(np.array([[0.0], [5.0], [0.0], [0.0]]))
    assert sep == pytest.approx([5.0, 0.0])
    assert state_separation(np.zeros((2, 3))).shape == (0,)
    with pytest.raises(ConfigurationError, match="means"):
        state_separation(np.zeros(3))


def _dwells_and_ramps(dwells: list[list[float]], dwell_samples: tuple[int, int], ramp_samples: tuple[int, int],
                      seed: int, n_demos: int) -> list[np.ndarray]:
    """Three dwell phases at the points ``dwells`` joined by linear ramps, each length drawn in its range (ends
    excluded), 2-D, noise 0.3."""
    rng = np.random.default_rng(seed)
    A, B, C = (np.array(p) for p in dwells)
    (d0, d1), (r0, r1) = dwell_samples, ramp_samples

    def ramp(p: np.ndarray, q: np.ndarray, n: int) -> np.ndarray:
        return p + np.linspace(0.0, 1.0, n, endpoint=False)[:, None] * (q - p)

    out = []
    for _ in range(n_demos):
        a, n1, b, n2, c = (int(v) for v in rng.integers([d0, r0, d0, r0, d0], [d1, r1, d1, r1, d1]))
        X = np.concatenate([np.tile(A, (a, 1)), ramp(A, B, n1), np.tile(B, (b, 1)), ramp(B, C, n2),
                            np.tile(C, (c, 1))])
        out.append(X + rng.normal(scale=0.3, size=X.shape))
    return out


def _ramp_data(seed: int = 3, n_demos: int = 6) -> list[np.ndarray]:
    """Three dwell phases A → B → C joined by linear ramps of 25–34 samples (2-D, noise 0.3)."""
    return _dwells_and_ramps([[0.0, 0.0], [4.0, 0.0], [4.0, 4.0]], (50, 70), (25, 35), seed, n_demos)


def test_min_separation_refuses_ramp_states() -> None:
    obs = _ramp_data()
    options = {"n_init": 1, "random_state": 0, "covariance": "diag"}
    plain = select_n_phases(obs, (2, 3, 4, 5), hsmm_options=options, correlation_time=1.0)
    assert plain.best > 3  # the likelihood pays for states on the ramps
    assert plain.admitted.all()
    res = select_n_phases(obs, (2, 3, 4, 5), hsmm_options=options, correlation_time=1.0, min_separation=1.0)
    np.testing.assert_array_equal(res.bic_eff, plain.bic_eff)  # same fits, same curve
    for cand, sep in zip(res.candidates, res.separation):
        assert sep == pytest.approx(float(np.min(state_separation(cand.model.means_), initial=np.inf)))
    np.testing.assert_array_equal(res.admitted, res.separation >= 1.0)
    assert res.best == res.best_bic_eff == 3
    assert res.best == int(res.n_values[res.admitted][np.argmin(res.bic_eff[res.admitted])])
    assert res.to_dict()["admitted"] == res.admitted.tolist()
    with pytest.raises(ConfigurationError, match="min_separation"):
        select_n_phases(obs, (2, 3), hsmm_options=options, min_separation=-1.0)


def test_transition_separation_by_hand() -> None:
    sep = np.array([0.3, 2.0, 0.1])  # interior states 1, 2, 3 of a 5-state fit
    # medians over three demonstrations: 100, 20, 100, 90, 40
    durations = np.array([[100, 20, 100, 90, 40], [90, 25, 110, 80, 45], [110, 15, 90, 100, 35]])
    assert transition_separation(sep, durations, None) == pytest.approx(0.1)  # every interior state examined
    # ρ = 0.5: state 1 (20 < 0.5·100) is brief, state 2 (100 vs 0.5·90) and state 3 (90 vs 0.5·40) are not
    assert transition_separation(sep, durations, 0.5) == pytest.approx(0.3)
    assert transition_separation(sep, durations, 0.1) == np.inf  # no state is that brief: nothing examined
    assert transition_separation(np.zeros(0), np.array([[50, 50]]), 0.5) == np.inf  # N = 2 has no interior state
    with pytest.raises(ConfigurationError, match="durations"):
        transition_separation(sep, durations[:, :4], 0.5)
    with pytest.raises(ConfigurationError, match="transition_ratio"):
        transition_separation(sep, durations, 0.0)


def _line_data(seed: int = 5, n_demos: int = 6) -> list[np.ndarray]:
    """Three dwell phases A → M → C on one line, M half-way (2-D, noise 0.3), joined by ramps of 8–11 samples."""
    return _dwells_and_ramps([[0.0, 0.0], [2.0, 0.0], [4.0, 0.0]], (55, 70), (8, 12), seed, n_demos)


def test_a_long_phase_between_its_neighbours_is_a_phase_with_the_brevity_ratio() -> None:
    """M's mean lies on the segment from A's to C's (separation ≈ 0), as a transition's would, but M lasts as long
    as they do: the separation rule alone refuses N = 3; with the brevity ratio only the brief ramp states are
    examined and N = 3 is chosen."""
    obs = _line_data()
    options = {"n_init": 1, "random_state": 0, "covariance": "diag"}
    values = (2, 3, 4, 5)
    strict = select_n_phases(obs, values, hsmm_options=options, correlation_time=1.0, min_separation=1.0)
    brief = select_n_phases(obs, values, hsmm_options=options, correlation_time=1.0, min_separation=1.0,
                            transition_ratio=0.5)
    np.testing.assert_array_equal(strict.bic_eff, brief.bic_eff)  # same fits, same curve
    three = strict.candidate(3)
    assert state_separation(three.model.means_)[0] < 0.2
    assert strict.best == 2 and not strict.admitted[1]
    assert brief.best == 3 and brief.admitted[1]
    assert brief.separation[1] == np.inf  # M is not brief, so N = 3 has no state the rule examines
    with pytest.raises(ConfigurationError, match="transition_ratio"):
        select_n_phases(obs, (2, 3), hsmm_options=options, transition_ratio=-1.0)


def test_merge_weakest_state_by_hand() -> None:
    # state 1 lies 0.01 off the segment from state 0 to state 2 and nearer state 0: boundary 0 goes
    means = np.array([[0.0, 0.0], [0.4, 0.01], [1.0, 0.0], [3.0, 3.0]])
    merged = merge_weakest_state(means, [np.array([10, 20, 30]), np.array([12, 25, 33])])
    assert [b.tolist() for b in merged] == [[20, 30], [25, 33]]
    # nearer the right neighbour: the boundary between them goes
    means = np.array([[0.0, 0.0], [0.8, 0.01], [1.0, 0.0], [3.0, 3.0]])
    assert merge_weakest_state(means, [np.array([10, 20, 30])])[0].tolist() == [10, 30]
    # the weakest of two interior states is merged (state 2 repeats state 3, so it joins state 3)
    means = np.array([[0.0, 0.0], [2.0, 5.0], [4.0, 0.0], [4.0, 0.0]])
    assert merge_weakest_state(means, [np.array([10, 20, 30])])[0].tolist() == [10, 20]
    with pytest.raises(ConfigurationError, match="at least 3"):
        merge_weakest_state(np.zeros((2, 2)), [np.array([5])])


def test_merged_restarts_never_lower_a_candidates_likelihood() -> None:
    obs = _ramp_data(seed=11)
    options = {"n_init": 1, "random_state": 0, "covariance": "diag"}
    values = (2, 3, 4, 5)
    once = select_n_phases(obs, values, hsmm_options=options, correlation_time=1.0, refit_merged=False)
    both = select_n_phases(obs, values, hsmm_options=options, correlation_time=1.0)
    assert np.all(both.log_likelihood >= once.log_likelihood)
    assert np.any(both.log_likelihood > once.log_likelihood)  # seed 11: the merged restart of N = 4 is likelier
    # every kept restart is the fit from the merged (N + 1)-state boundaries, reproduced by hand; the largest N
    # merges from a 6-state fit made for it alone
    task_options = dict(options, decimation=once.candidate(2).model.decimation_)
    source = fit_candidate(CandidateTask(values[-1] + 1, obs, None, task_options, 1.0))
    for i, n in enumerate(values):
        above = once.candidate(n + 1) if n < values[-1] else source
        start = merge_weakest_state(above.model.means_, above.boundaries)
        refit = fit_candidate(CandidateTask(n, obs, start, task_options, 1.0))
        expected = max(refit.log_likelihood, once.log_likelihood[i])
        assert both.log_likelihood[i] == pytest.approx(expected, rel=1e-12)


def test_collapsed_fraction_and_the_skipped_state_rule_by_hand() -> None:
    # three demonstrations of 100 samples, D_min = 4: the middle state lasts 4, 4 and 30 samples
    bnd = [np.array([40, 44]), np.array([50, 54]), np.array([30, 60])]
    assert collapsed_fraction(bnd, [100, 100, 100], 4, 1.0) == pytest.approx(2 / 3)
    assert collapsed_fraction(bnd, [100, 100, 100], 4, 7.5) == pytest.approx(1.0)  # 30 <= 7.5 * 4
    assert collapsed_fraction([np.array([50])], [100], 4, 1.0) == 0.0
    assert collapsed_fraction([np.zeros(0, dtype=int)], [100], 4, 1.0) == 0.0
    # the rule: refused above the limit, the best admitted BIC_eff wins, the smallest N when nothing passes
    bic = np.array([10.0, 5.0, 1.0])
    chosen, admitted = choose_admitted(bic, np.array([np.inf, 2.0, 2.0]), 1.0, np.array([0.0, 0.2, 0.6]), 0.5)
    assert chosen == 1 and admitted.tolist() == [True, True, False]
    chosen, admitted = choose_admitted(bic, np.array([np.inf, 2.0, 2.0]), 1.0, np.array([0.0, 0.2, 0.6]), None)
    assert chosen == 2 and admitted.all()
    chosen, admitted = choose_admitted(bic, np.array([0.5, 2.0, 2.0]), 1.0, np.array([0.0, 0.9, 0.6]), 0.5)
    assert chosen == 0 and admitted.tolist() == [True, False, False]


def test_select_n_phases_reports_and_applies_the_skipped_state_limit() -> None:
    obs = _ramp_data(seed=3)
    options = {"n_init": 1, "random_state": 0, "covariance": "diag"}
    res = select_n_phases(obs, (2, 3, 4, 5), hsmm_options=options, correlation_time=1.0, max_collapsed=0.0,
                          collapse_factor=1.0)
    lengths = [X.shape[0] for X in obs]
    for cand, frac in zip(res.candidates, res.collapsed):
        d_min = cand.model.min_duration_ * cand.model.decimation_
        assert frac == pytest.approx(collapsed_fraction(cand.boundaries, lengths, d_min, 1.0))
    np.testing.assert_array_equal(res.admitted, res.collapsed <= 0.0)
    assert res.to_dict()["collapsed"] == res.collapsed.tolist()
    with pytest.raises(ConfigurationError, match="max_collapsed"):
        select_n_phases(obs, (2, 3), hsmm_options=options, max_collapsed=1.5)
    with pytest.raises(ConfigurationError, match="collapse_factor"):
        select_n_phases(obs, (2, 3), hsmm_options=options, collapse_factor=0.0)


def test_a_likelier_second_start_above_the_choice_changes_it() -> None:
    obs, bnd = _three_phase_data(4)
    options = {"n_init": 1, "max_iter": 1, "random_state": 0}  # one E-step: the start decides the fit

    def bad_start(n: int) -> list[np.ndarray]:  # N = 3 started with both boundaries inside the first phase
        return [np.array([5, 10]) if n == 3 else np.array([b[0]]) for b in bnd]

    asked: list[int] = []

    def true_start(n: int) -> list[np.ndarray]:
        asked.append(n)
        return [b.copy() for b in bnd]

    kw = dict(init_boundaries=bad_start, hsmm_options=options, correlation_time=1.0, refit_merged=False)
    weak = select_n_phases(obs, (2, 3), **kw)  # type: ignore[arg-type]
    assert weak.best == 2
    strong = select_n_phases(obs, (2, 3), restart=true_start, **kw)  # type: ignore[arg-type]
    assert asked == [3] and strong.best == 3
    # the candidate is exactly the fit from the second start's boundaries, and the curves are recomputed from it
    refit = fit_candidate(CandidateTask(3, obs, [b.copy() for b in bnd],
                                        dict(options, decimation=weak.candidate(2).model.decimation_), 1.0))
    assert strong.candidate(3).log_likelihood == pytest.approx(refit.log_likelihood, rel=1e-12)
    assert strong.log_likelihood[1] > weak.log_likelihood[1] and strong.log_likelihood[0] == weak.log_likelihood[0]
    assert strong.bic_eff[1] < strong.bic_eff[0] and strong.best_bic_eff == 3


def test_a_less_likely_second_start_changes_nothing() -> None:
    obs, bnd = _three_phase_data(4)
    options = {"n_init": 1, "max_iter": 1, "random_state": 0}
    asked: list[int] = []

    def worse(n: int) -> list[np.ndarray]:
        asked.append(n)
        return [3 * np.arange(1, n) for _ in bnd]  # every boundary inside the first phase

    kw = dict(init_boundaries=lambda n: [b.copy() for b in bnd] if n == 3 else None, hsmm_options=options,
              correlation_time=1.0, refit_merged=False)
    plain = select_n_phases(obs, (2, 3, 4), **kw)  # type: ignore[arg-type]
    again = select_n_phases(obs, (2, 3, 4), restart=worse, **kw)  # type: ignore[arg-type]
    assert asked == [plain.best + 1]  # only the N just above the choice, once
    np.testing.assert_array_equal(again.log_likelihood, plain.log_likelihood)
    assert again.best == plain.best
