"""HSMM runtime profile against the paper's Table 2 (Sec 3.5), UAV-Sim row.

Problem: M = 24 demonstrations of T = 2900 samples, N = 6 phases, D_max = 200, 3-D observations.  Because
6 × 200 < 2900, a left-to-right model cannot cover such a sequence, so the problem is the ergodic
explicit-duration HSMM (phases revisited; shifted-Poisson dwell of mean 0.2–0.55 D_max, i.e. 40–110
samples; Gaussian emissions), sampled from known parameters with a fixed seed.  Shifted-Poisson durations
are also what gaussian-hsmm 0.1.0 implements, so both libraries evaluate exactly the same model; the
benchmark reports both log-likelihoods on the same parameters, which agree.

Measured (median over repeats, one thread — ``OMP_NUM_THREADS=1`` etc. are set before numpy is imported):

- ``t_fb``: forward + backward + posteriors (Eq 13–16) over all M demonstrations, given log-emissions — the
  paper's t_fb per EM iteration (paper 3.2 s, goal ≤ 0.32 s);
- ``t_estep`` / ``t_mstep``: a full E-step (emissions, kernels, sufficient statistics) and the M-step;
- ``t_vit``: semi-Markov Viterbi per trajectory, kernel only and via ``HSMM.decode`` (paper 120 ms,
  goal ≤ 12 ms);
- doubling slopes of t_fb in T, N, D_max and M (each should be ≈ 2 for O(N·T·D_max·M));
- JIT: the first call of each kernel in a fresh process (numba ``cache=True``: loading the cached machine
  code, or compiling it on the very first run), reported separately from the steady state;
- gaussian-hsmm 0.1.0 on the same problem (one E-step on a subset of demonstrations, scaled linearly to M —
  its recursions are pure Python loops, too slow to run on all 24 in a benchmark), and the ratio;
- peak RSS: the whole measurement runs in a fresh subprocess that reports ``resource.getrusage`` ru_maxrss
  after our measurements and before gaussian-hsmm (which imports hmmlearn and scikit-learn) runs, with the RSS
  after importing numpy and after importing the numba kernels given separately (paper 610 MB, goal ≤ 300 MB).
- Wall-clock and CPU time (``time.process_time``) are both reported: on a shared machine the wall clock also
  counts time spent waiting for a core.  Doubling slopes and the gaussian-hsmm ratio use CPU time.

Run ``python -m benchmarks.profile_hsmm`` (``--quick`` for a smaller, faster version).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from typing import Any

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import numpy as np  # noqa: E402

PAPER = {"t_fb": 3.2, "t_mstep": 0.9, "t_vit": 0.120, "peak_rss_mb": 610.0}
GOAL = {"t_fb": 0.32, "t_vit": 0.012, "peak_rss_mb": 300.0}


def make_problem(
    n_demos: int, n_samples: int, n_states: int, max_duration: int, seed: int = 0
) -> tuple[list[np.ndarray], dict[str, np.ndarray]]:
    """Sequences (T, 3) sampled from a known ergodic HSMM with shifted-Poisson durations."""
    rng = np.random.default_rng(seed)
    k = 3
    means = rng.normal(0.0, 2.0, size=(n_states, k))
    scales = rng.uniform(0.6, 1.0, size=(n_states, k))
    dur_mean = rng.uniform(0.2 * max_duration, 0.55 * max_duration, size=n_states)
    start = np.full(n_states, 1.0 / n_states)
    trans = rng.dirichlet(np.ones(n_states - 1), size=n_states)
    transmat = np.zeros((n_states, n_states))
    for i in range(n_states):
        transmat[i, [j for j in range(n_states) if j != i]] = trans[i]
    seqs = []
    for _ in range(n_demos):
        out = np.empty((n_samples, k))
        t = 0
        state = int(rng.choice(n_states, p=start))
        while t < n_samples:
            d = min(1 + rng.poisson(dur_mean[state] - 1.0), max_duration, n_samples - t)
            out[t : t + d] = means[state] + scales[state] * rng.standard_normal((d, k))
            t += d
            state = int(rng.choice(n_states, p=transmat[state]))
        seqs.append(out)
    params = {"means": means, "scales": scales, "dur_mean": dur_mean, "start": start, "transmat": transmat}
    return seqs, params


def _model_for(params: dict[str, np.ndarray], max_duration: int) -> Any:
    """An HSMM set to the generating parameters (no fitting)."""
    from core.hsmm import HSMM
    from core.hsmm.durations import DurationModel, _initial_natural
    from core.hsmm.emissions import GaussianMixtureEmission

    n, k = params["means"].shape
    model = HSMM(n, topology="ergodic", duration="poisson", covariance="diag", max_duration=max_duration)
    model.emission_ = GaussianMixtureEmission(
        np.ones((n, 1)), params["means"][:, None, :], (params["scales"] ** 2)[:, None, :], "diag", 0.0
    )
    theta = np.stack([_initial_natural("poisson", float(m), 1.0, max_duration) for m in params["dur_mean"]])
    model.duration_ = DurationModel("poisson", max_duration, theta)
    model.startprob_ = params["start"].copy()
    model.transmat_ = params["transmat"].copy()
    model.max_duration_ = max_duration
    model.decimation_ = 1
    model.n_features_in_ = k
    model._refresh_caches()
    return model


_CPU: dict[str, float] = {}


def _median_time(fn: Any, repeats: int, key: str | None = None) -> float:
    """Median wall-clock time; the median CPU time of this process is kept in ``_CPU[key]``.

    On a shared machine the wall clock includes time the process waited for a core; the CPU time does not, so
    both are reported.
    """
    times, cpu = [], []
    for _ in range(repeats):
        c0 = time.process_time()
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
    if key is not None:
        _CPU[key] = float(np.median(cpu))
        _CPU[key + "_min"] = float(np.min(cpu))
    return float(np.median(times))


def _fb_all(model: Any, cums: list[np.ndarray]) -> None:
    from core.hsmm import kernels

    ls, lt, ld, le = model.log_startprob_, model.log_transmat_, model._log_dur_cache, model._log_end(False)
    for cum in cums:
        alpha, v, ll = kernels.forward(ls, lt, ld, ld, le, cum)
        beta, bstar, _ = kernels.backward(ls, lt, ld, ld, le, cum)
        kernels.posteriors(lt, ld, ld, cum, alpha, v, beta, bstar, ll)


def _cums(model: Any, seqs: list[np.ndarray]) -> list[np.ndarray]:
    from core.hsmm import kernels

    return [kernels.cumulative_log_emissions(model.emission_.log_prob(X)) for X in seqs]


def _t_fb(n_demos: int, n_samples: int, n_states: int, max_duration: int, repeats: int) -> float:
    """Median CPU time of forward-backward over all demonstrations of a fresh problem."""
    seqs, params = make_problem(n_demos, n_samples, n_states, max_duration, seed=1)
    model = _model_for(params, max_duration)
    cums = _cums(model, seqs)
    _median_time(lambda: _fb_all(model, cums), repeats, "_slope")
    _CPU.pop("_slope_min")
    return _CPU.pop("_slope")


def _body(quick: bool) -> dict[str, Any]:
    """The measurements; runs inside a fresh subprocess (see :func:`profile_hsmm`)."""
    import resource

    rss_numpy = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    from core.hsmm import kernels
    from core.hsmm.emissions import EmissionStats

    rss_imports = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0

    m_demos, n_samples, n_states, d_max = (6, 1450, 6, 200) if quick else (24, 2900, 6, 200)
    repeats = 3 if quick else 5
    out: dict[str, Any] = {"problem": {"M": m_demos, "T": n_samples, "N": n_states, "D_max": d_max, "k": 3}}

    # JIT: first calls in this fresh process (cache load or compilation)
    tiny, tiny_params = make_problem(1, 50, 3, 10, seed=2)
    tiny_model = _model_for(tiny_params, 10)
    tc = _cums(tiny_model, tiny)[0]
    ls, lt, ld, le = (
        tiny_model.log_startprob_,
        tiny_model.log_transmat_,
        tiny_model._log_dur_cache,
        tiny_model._log_end(False),
    )
    jit = {}
    t0 = time.perf_counter()
    a, v, ll = kernels.forward(ls, lt, ld, ld, le, tc)
    jit["forward"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    b, bs, _ = kernels.backward(ls, lt, ld, ld, le, tc)
    jit["backward"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    kernels.posteriors(lt, ld, ld, tc, a, v, b, bs, ll)
    jit["posteriors"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    kernels.viterbi(ls, lt, ld, ld, le, tc)
    jit["viterbi"] = time.perf_counter() - t0
    out["jit_first_call_s"] = jit

    seqs, params = make_problem(m_demos, n_samples, n_states, d_max, seed=0)
    model = _model_for(params, d_max)
    cums = _cums(model, seqs)
    out["t_fb"] = _median_time(lambda: _fb_all(model, cums), repeats, "t_fb")

    def e_step() -> None:
        stats = EmissionStats.zeros(n_states, 1, 3, "diag", np.zeros(3))
        for X in seqs:
            _, post = model._e_step(X)
            model.emission_.accumulate(stats, X, post[0])
        e_step.stats = stats  # type: ignore[attr-defined]
        e_step.eta = post[1]  # type: ignore[attr-defined]

    out["t_estep"] = _median_time(e_step, repeats, "t_estep")
    stats, eta = e_step.stats, e_step.eta  # type: ignore[attr-defined]
    out["t_mstep"] = _median_time(
        lambda: (model.emission_.m_step(stats), model.duration_.m_step(eta)), repeats, "t_mstep"
    )

    vit, vit_cpu = [], []
    for cum in cums:
        c0 = time.process_time()
        t0 = time.perf_counter()
        kernels.viterbi(
            model.log_startprob_,
            model.log_transmat_,
            model._log_dur_cache,
            model._log_dur_cache,
            model._log_end(False),
            cum,
        )
        vit.append(time.perf_counter() - t0)
        vit_cpu.append(time.process_time() - c0)
    out["t_vit"] = float(np.median(vit))
    _CPU["t_vit"] = float(np.median(vit_cpu))
    out["t_vit_decode"] = _median_time(lambda: model.decode(seqs[0]), repeats, "t_vit_decode")

    # doubling slopes around a smaller base (T, N, D_max, M each doubled alone)
    base = (6, 725, 3, 50) if quick else (8, 1450, 3, 100)
    m0, t0_, n0, d0 = base
    r = 3
    ref = _t_fb(m0, t0_, n0, d0, r)
    # slopes use CPU time (robust to other processes on a shared machine)
    out["doubling_base"] = {"M": m0, "T": t0_, "N": n0, "D_max": d0, "t_fb": ref}
    out["doubling"] = {
        "T": _t_fb(m0, 2 * t0_, n0, d0, r) / ref,
        "N": _t_fb(m0, t0_, 2 * n0, d0, r) / ref,
        "D_max": _t_fb(m0, t0_, n0, 2 * d0, r) / ref,
        "M": _t_fb(2 * m0, t0_, n0, d0, r) / ref,
    }

    out["peak_rss_mb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0  # before the peer runs

    # gaussian-hsmm 0.1.0 on the same problem and parameters
    try:
        from gaussian_hsmm import GaussianHSMM
    except ImportError:  # pragma: no cover - optional peer
        out["gaussian_hsmm"] = None
    else:
        peer = GaussianHSMM(n_components=n_states, covariance_type="diag", max_duration=d_max, min_covar=0.0)
        peer.startprob_ = params["start"].copy()
        peer.transmat_ = params["transmat"].copy()
        peer.means_ = params["means"].copy()
        peer.covars_ = params["scales"] ** 2
        peer.duration_means_ = params["dur_mean"].copy()
        peer.n_features_ = 3
        peer._update_duration_probabilities()
        subset = 1
        X = np.concatenate(seqs[:subset])
        lengths = np.array([s.shape[0] for s in seqs[:subset]])
        c0 = time.process_time()
        peer_stats = peer._expectation_step(X, lengths)
        t_peer = (time.process_time() - c0) * m_demos / subset
        ours = sum(
            kernels.forward(
                model.log_startprob_,
                model.log_transmat_,
                model._log_dur_cache,
                model._log_dur_cache,
                model._log_end(False),
                c,
            )[2]
            for c in cums[:subset]
        )
        c0 = time.process_time()
        peer._viterbi(peer._compute_log_emissions(seqs[0]))
        t_peer_vit = time.process_time() - c0
        out["gaussian_hsmm"] = {
            "t_estep_scaled": t_peer,
            "t_vit": t_peer_vit,
            "demos_timed": subset,
            "log_likelihood_peer": float(peer_stats["log_likelihood"]),
            "log_likelihood_ours": float(ours),
            "ratio_estep": t_peer / _CPU["t_estep"],
            "ratio_vit": t_peer_vit / _CPU["t_vit_decode"],
        }
    out["cpu"] = dict(_CPU)
    out["load_average"] = list(os.getloadavg())
    out["rss_after_numpy_mb"] = rss_numpy
    out["rss_after_imports_mb"] = rss_imports
    out["peak_rss_with_peer_mb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    return out


def profile_hsmm(quick: bool = False) -> dict[str, Any]:
    """Run the profile in a fresh subprocess (honest peak RSS, one thread) and return the figures."""
    code = (
        "import json, sys; from benchmarks.profile_hsmm import _body; "
        f"print('@@' + json.dumps(_body({bool(quick)!r})))"
    )
    env = dict(os.environ)
    for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS"):
        env[var] = "1"
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    env["PYTHONPATH"] = root + os.pathsep + env.get("PYTHONPATH", "")
    proc = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, env=env, cwd=root, check=False
    )
    if proc.returncode != 0:
        raise RuntimeError(f"benchmark subprocess failed:\n{proc.stderr}")
    line = [x for x in proc.stdout.splitlines() if x.startswith("@@")][-1]
    result: dict[str, Any] = json.loads(line[2:])
    result["paper"] = PAPER
    result["goal"] = GOAL
    return result


def _table(res: dict[str, Any]) -> str:
    p = res["problem"]
    cpu = res["cpu"]
    rows = [
        f"HSMM profile: M={p['M']} T={p['T']} N={p['N']} D_max={p['D_max']} k={p['k']} (ergodic, poisson), "
        "one thread, medians",
        f"{'quantity':34s} {'ours wall':>10s} {'ours cpu':>10s} {'paper':>8s} {'goal':>8s}",
        f"{'forward-backward per EM iter (s)':34s} {res['t_fb']:10.4f} {cpu['t_fb']:10.4f} "
        f"{PAPER['t_fb']:8.2f} {GOAL['t_fb']:8.2f}",
        f"{'  least-disturbed repeat (min cpu)':34s} {'':>10s} {cpu['t_fb_min']:10.4f}",
        f"{'full E-step per EM iter (s)':34s} {res['t_estep']:10.4f} {cpu['t_estep']:10.4f}",
        f"{'M-step per EM iter (s)':34s} {res['t_mstep']:10.4f} {cpu['t_mstep']:10.4f} "
        f"{PAPER['t_mstep']:8.2f}",
        f"{'Viterbi per trajectory (ms)':34s} {1e3 * res['t_vit']:10.2f} {1e3 * cpu['t_vit']:10.2f} "
        f"{1e3 * PAPER['t_vit']:8.1f} {1e3 * GOAL['t_vit']:8.1f}",
        f"{'decode() per trajectory (ms)':34s} {1e3 * res['t_vit_decode']:10.2f} "
        f"{1e3 * cpu['t_vit_decode']:10.2f}",
        f"{'peak RSS (MB), before the peer runs':34s} {res['peak_rss_mb']:10.1f} {'':>10s} "
        f"{PAPER['peak_rss_mb']:8.0f} {GOAL['peak_rss_mb']:8.0f}",
        f"{'RSS after numpy / + numba kernels':34s} {res['rss_after_numpy_mb']:10.1f} "
        f"{res['rss_after_imports_mb']:10.1f}",
        "doubling slopes of t_fb (expect 1.8-2.2): "
        + ", ".join(f"{k}: {v:.2f}x" for k, v in res["doubling"].items()),
        "JIT first call (s): " + ", ".join(f"{k} {v:.3f}" for k, v in res["jit_first_call_s"].items()),
        "machine load average at the end (1, 5, 15 min): "
        + ", ".join(f"{x:.1f}" for x in res["load_average"])
        + f" on {os.cpu_count()} cores",
    ]
    peer = res.get("gaussian_hsmm")
    if peer:
        rows.append(
            f"gaussian-hsmm 0.1.0 (CPU time): E-step {peer['t_estep_scaled']:.1f} s "
            f"(timed on {peer['demos_timed']} demo, scaled to M), Viterbi {1e3 * peer['t_vit']:.0f} ms; "
            f"ratio E-step {peer['ratio_estep']:.0f}x, "
            f"Viterbi {peer['ratio_vit']:.0f}x; log-likelihood peer {peer['log_likelihood_peer']:.6f} "
            f"vs ours {peer['log_likelihood_ours']:.6f}"
        )
    return "\n".join(rows)


def figures(quick: bool = False) -> dict[str, Any]:
    """The part's figures for ``cadence bench profile --out`` (:func:`profile_hsmm`)."""
    return profile_hsmm(quick=quick)


def print_table(res: dict[str, Any]) -> int:
    """Print the part's table from :func:`figures`' dict; 0."""
    print(_table(res))
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="smaller problem, fewer repeats")
    parser.add_argument("--json", action="store_true", help="print the figures as JSON too")
    args = parser.parse_args(argv)
    res = figures(quick=args.quick)
    print_table(res)
    if args.json:
        print(json.dumps(res, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
