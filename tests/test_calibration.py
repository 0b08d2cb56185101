"""Weight self-calibration (Eq 8–10): softmax reparameterisation, learning on a pure-noise feature, determinism,
stopping rules, executor independence."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from core.demos import Demonstration
from core.errors import ConfigurationError
from core.segmentation.calibration import calibrate_weights, position_scale, sod_objective, softmax

SEED = 424244
FAST = {"n_init": 1, "max_iter": 2}
N_PHASES = 4


def _min_jerk(n: int) -> np.ndarray:
    u = np.linspace(0, 1, n, endpoint=False)
    return 10 * u**3 - 15 * u**4 + 6 * u**5


def _demos(m: int, n_samples: int, n_phases: int, seed: int, concentration: float = 30.0) -> list[Demonstration]:
    """Point-to-point moves through jittered waypoints (stops at every boundary), random phase durations
    (Dirichlet fractions; a low ``concentration`` makes them vary a lot between demonstrations)."""
    rng = np.random.default_rng(seed)
    way = rng.normal(size=(n_phases + 1, 2))
    out = []
    for i in range(m):
        lens = np.maximum((rng.dirichlet(np.full(n_phases, concentration)) * n_samples).astype(int), 25)
        lens[-1] = n_samples - lens[:-1].sum()
        pts = way + rng.normal(0, 0.05, way.shape)
        y = np.concatenate([pts[k] + _min_jerk(lens[k])[:, None] * (pts[k + 1] - pts[k]) for k in range(n_phases)])
        out.append(Demonstration(y + rng.normal(0, 0.002, y.shape), dt=0.01, name=f"d{i}"))
    return out


class _ReversedExecutor:
    max_workers = 2

    def map(self, fn, items):  # type: ignore[no-untyped-def]
        items = list(items)
        return [fn(x) for x in items[::-1]][::-1]


@pytest.fixture(scope="module")
def noisy_inputs():  # type: ignore[no-untyped-def]
    """Inputs whose fourth feature (DCR) is replaced by uniform noise; the alignment observes the saliency only.

    Phase durations vary strongly between demonstrations, so that an uninformative saliency (which leaves the
    HSMM with its duration model, i.e. roughly proportional splits) aligns badly.
    """
    from core.segmentation import build_inputs

    inputs = build_inputs(_demos(6, 300, N_PHASES, SEED, concentration=4.0), observation=("saliency",))
    rng = np.random.default_rng(SEED)
    feats = []
    for f in inputs.features:
        norm, raw = np.array(f.normalised), np.array(f.raw)
        noise = rng.uniform(0, 1, norm.shape[0])
        norm[:, 3] = raw[:, 3] = noise
        feats.append(dataclasses.replace(f, raw=raw, normalised=norm))
    return dataclasses.replace(inputs, features=feats)


def test_softmax_maps_onto_the_simplex() -> None:
    z = np.array([[0.0, 0.0, 0.0, 0.0], [1000.0, 0.0, -1000.0, 3.0], [-2.0, 1.0, 0.5, 0.1]])
    w = softmax(z)
    np.testing.assert_allclose(w.sum(axis=1), 1.0)
    assert np.all(w >= 0) and np.all(np.isfinite(w))
    np.testing.assert_allclose(w[0], 0.25)
    np.testing.assert_allclose(softmax(z[2] + 7.0), w[2])  # shift invariance
    np.testing.assert_allclose(np.log(w[2] / w[2, 0]), z[2] - z[2, 0])


def test_learned_weights_lower_sod_when_one_feature_is_noise(noisy_inputs) -> None:  # type: ignore[no-untyped-def]
    cal = calibrate_weights(noisy_inputs, N_PHASES, random_state=SEED, max_evaluations=25, max_generations=4,
                            popsize=6, n_restarts=0, hsmm_options=FAST)
    equal_sod, _ = sod_objective(noisy_inputs, np.full(4, 0.25), N_PHASES, hsmm_options={**FAST, "random_state": SEED})
    assert cal.initial_sod == pytest.approx(equal_sod)
    assert cal.sod < 0.9 * equal_sod, (cal.sod, equal_sod, cal.weights, SEED)
    assert cal.weights[3] < 0.25  # the noise feature lost weight
    # The reported optimum is reproducible and J = SOD/ℓ + λ‖w‖² (Eq 10).
    sod, _ = sod_objective(noisy_inputs, cal.weights, N_PHASES, hsmm_options={**FAST, "random_state": SEED})
    assert sod == pytest.approx(cal.sod)
    assert cal.objective == pytest.approx(sod / position_scale(noisy_inputs) + 0.01 * float(cal.weights @ cal.weights))
    # Bookkeeping.
    assert cal.n_calls == 1 + sum(6 for _ in cal.trace)
    assert cal.trace[-1].n_calls == cal.n_calls
    assert cal.time_per_call > 0 and cal.wall_time >= cal.time_per_call
    assert cal.objective <= min(r.best_j for r in cal.trace) + 1e-12
    assert np.isclose(cal.weights.sum(), 1.0)


def test_calibration_is_deterministic_and_executor_independent(noisy_inputs) -> None:  # type: ignore[no-untyped-def]
    options = dict(random_state=SEED + 1, max_evaluations=9, max_generations=2, popsize=4, n_restarts=0,
                   hsmm_options=FAST)
    events: list[dict] = []
    a = calibrate_weights(noisy_inputs, N_PHASES, progress=lambda stage, **info: events.append(dict(info, stage=stage)),
                          **options)
    b = calibrate_weights(noisy_inputs, N_PHASES, executor="serial", **options)
    # An executor that evaluates in reverse order on "two workers" (chunks) but returns in order: the result must
    # not depend on where or in which order candidates run.  (Process pools are tested in test_parallel; spawning
    # workers that import the whole stack is too slow for this suite.)
    c = calibrate_weights(noisy_inputs, N_PHASES, executor=_ReversedExecutor(), **options)
    for other in (b, c):
        np.testing.assert_array_equal(a.weights, other.weights)
        assert [r.best_j for r in a.trace] == [r.best_j for r in other.trace]
    assert len(events) == len(a.trace) == 2 and all(e["stage"] == "calibration" for e in events)


def test_stopping_rules_and_restarts(noisy_inputs) -> None:  # type: ignore[no-untyped-def]
    # A trace-ratio threshold above 1 stops every run after its first generation; the restart doubles the population.
    cal = calibrate_weights(noisy_inputs, N_PHASES, random_state=SEED, trace_ratio=10.0, popsize=3, n_restarts=1,
                            max_evaluations=30, hsmm_options=FAST)
    assert cal.stop_reasons == ["trace_ratio", "trace_ratio"]
    assert [r.restart for r in cal.trace] == [0, 1]
    assert cal.n_calls == 1 + 3 + 6
    # The evaluation budget is honoured.
    capped = calibrate_weights(noisy_inputs, N_PHASES, random_state=SEED, popsize=3, n_restarts=0, max_evaluations=7,
                               hsmm_options=FAST)
    assert capped.n_calls <= 7 and capped.stop_reasons == ["max_evaluations"]


@pytest.mark.parametrize(
    "bad", [{"lam": -1.0}, {"sigma0": 0.0}, {"max_evaluations": 0}, {"n_restarts": -1}, {"popsize": 1},
            {"executor": "threads"}],
)
def test_bad_options_raise(noisy_inputs, bad) -> None:  # type: ignore[no-untyped-def]
    with pytest.raises(ConfigurationError):
        calibrate_weights(noisy_inputs, N_PHASES, **bad)


def test_the_worker_payload_survives_pickling(noisy_inputs) -> None:  # type: ignore[no-untyped-def]
    """What a spawn-based pool ships: a module-level function and a picklable task with the cached inputs."""
    import pickle

    from core.segmentation.calibration import _evaluate_chunk, _Task

    task = _Task(noisy_inputs, N_PHASES, np.zeros((1, 4)), 0.01, position_scale(noisy_inputs), 50, {},
                 {**FAST, "random_state": SEED})
    fn, copy = pickle.loads(pickle.dumps((_evaluate_chunk, task)))
    assert fn is _evaluate_chunk
    (j, sod, seconds), = fn(copy)
    equal_sod, _ = sod_objective(noisy_inputs, np.full(4, 0.25), N_PHASES, hsmm_options={**FAST, "random_state": SEED})
    assert sod == pytest.approx(equal_sod) and seconds > 0
    assert j == pytest.approx(sod / position_scale(noisy_inputs) + 0.01 * 0.25)


def test_the_objective_decodes_from_the_initialisation_without_an_e_step() -> None:
    """max_iter=0 (the objective's default) decodes exactly what max_iter=1 did: one E-step without its M-step
    leaves the initial parameters in place, so J(w) is unchanged and the forward–backward pass is saved."""
    from core.hsmm import HSMM
    from core.segmentation import build_inputs
    from core.segmentation.calibration import DEFAULT_OBJECTIVE_HSMM_OPTIONS

    assert DEFAULT_OBJECTIVE_HSMM_OPTIONS["max_iter"] == 0
    inputs = build_inputs(_demos(4, 300, N_PHASES, SEED))
    w = np.array([0.4, 0.3, 0.2, 0.1])
    j0, b0 = sod_objective(inputs, w, N_PHASES, hsmm_options={"n_init": 1, "max_iter": 0})
    # (with EM on, align() also fits from the consensus restart; the comparison is of the one fit)
    j1, b1 = sod_objective(inputs, w, N_PHASES, hsmm_options={"n_init": 1, "max_iter": 1, "consensus_restart": False})
    assert j0 == j1
    for a, b in zip(b0, b1):
        np.testing.assert_array_equal(a, b)
    obs = inputs.observations(w)
    model = HSMM(N_PHASES, n_init=1, max_iter=0).fit(obs)
    assert np.isnan(model.log_likelihood_) and model.n_iter_ == 0
    with pytest.raises(ConfigurationError, match="n_init=1"):
        HSMM(N_PHASES, n_init=2, max_iter=0).fit(obs)
    with pytest.raises(ConfigurationError, match="non-negative"):
        HSMM(N_PHASES, max_iter=-1).fit(obs)
