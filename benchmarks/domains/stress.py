"""The synthetic stress test of Appendix A.2: 1-DoF sequences with 2 or 3 segments and non-geometric dwell.

A 1-D operator (a :class:`~benchmarks.domains.common.SubjectStyle` drawn per sequence) drives a second-order
plant through

- ``"2seg"``: rest (Gamma dwell, mean 2 s, shape 5) | stroke up to a level in ≈1.2 s and settle;
- ``"3seg"``: rest (Gamma dwell) | stroke (≈1.2 s) | hold (bimodal dwell: 1 s or 3 s);

with a monotone power warp of the operator's clock (exponent uniform in [0.9, 1.1]), additive white noise
σ = 0.02, and 10 % of the samples dropped at random (isolated NaN rows).  50 sequences per family; a seeded
80/20 train/test split is recorded per sequence in ``info[m]["split"]`` and returned by :func:`split_indices`.
"""

from __future__ import annotations

import numpy as np

from benchmarks.domains.common import (
    DomainData,
    Dwell,
    DwellLaw,
    Move,
    draw_styles,
    observe,
    render_schedule,
    track,
)
from core.errors import ConfigurationError

__all__ = ["stress", "split_indices", "PHASES"]

PHASES = {"2seg": ("rest", "stroke"), "3seg": ("rest", "stroke", "hold")}
REST = DwellLaw("gamma", mean=2.0, shape=5.0, minimum=0.6)
HOLD = DwellLaw("bimodal", mean=1.0, long_mean=3.0, p_long=0.5, shape=8.0, minimum=0.4)


def stress(
    family: str = "2seg",
    *,
    n_sequences: int = 50,
    rate: float = 50.0,
    noise: float = 0.02,
    drop_fraction: float = 0.10,
    warp: tuple[float, float] = (0.9, 1.1),
    train_fraction: float = 0.8,
    seed: int = 3,
) -> DomainData:
    """Simulate one family of the Appendix A.2 stress test.

    Parameters
    ----------
    family : {"2seg", "3seg"}
    n_sequences : int
        50 in the paper.
    rate : float
        Sampling rate (Hz).
    noise : float
        White noise σ (0.02).
    drop_fraction : float
        Fraction of samples dropped (0.10).
    warp : (float, float)
        Range of the warp exponent.
    train_fraction : float
        Share of sequences marked ``"train"`` (the rest ``"test"``).
    seed : int

    Returns
    -------
    DomainData
        1-D positions; subjects ``"seq-<m>"``.
    """
    if family not in PHASES:
        raise ConfigurationError(f"unknown stress family {family!r}; use '2seg' or '3seg'")
    if n_sequences < 2 or rate <= 0:
        raise ConfigurationError("need at least 2 sequences and a positive rate")
    rng = np.random.default_rng(seed)
    dt = 1.0 / rate
    styles = draw_styles(n_sequences, rng, tremor_scale=0.05, bandwidth=(10.0, 16.0))
    order = rng.permutation(n_sequences)
    n_train = int(round(train_fraction * n_sequences))
    split = np.empty(n_sequences, dtype=object)
    split[order[:n_train]] = "train"
    split[order[n_train:]] = "test"
    demos, bounds, subjects, cleans, infos = [], [], [], [], []
    for m, style in enumerate(styles):
        tempo = style.tempo
        level = np.array([rng.uniform(0.8, 1.2)])
        schedule: list[Move | Dwell] = [Dwell(REST.sample(rng) * tempo, (), "rest")]
        if family == "2seg":
            schedule.append(Move(level, 1.2 * tempo + 0.5, "stroke"))  # + settle time at the level
        else:
            schedule += [Move(level, 1.2 * tempo, "stroke"), Dwell(HOLD.sample(rng) * tempo, (), "hold")]
        gamma = float(rng.uniform(*warp))
        ref, _, b = render_schedule(np.zeros(1), schedule, dt, warp_exponent=gamma, style=style, rng=None)
        pos = track(ref, dt, style, rng)
        demo = observe(
            pos,
            dt,
            rng,
            noise=noise,
            drop_fraction=drop_fraction,
            drop_mode="nan",
            max_run=1,
            name=f"stress-{family}-{m}",
        )
        demos.append(demo)
        bounds.append(b)
        subjects.append(f"seq-{m}")
        cleans.append(pos)
        infos.append(
            {
                "warp_exponent": gamma,
                "split": str(split[m]),
                "dwell_s": tuple(float(p.duration) for p in schedule if isinstance(p, Dwell)),
            }
        )
    return DomainData(
        name=f"Stress GT-{family}",
        demos=tuple(demos),
        boundaries=tuple(bounds),
        dt=dt,
        n_phases=len(PHASES[family]),
        phase_names=PHASES[family],
        subjects=tuple(subjects),
        clean=tuple(cleans),
        info=tuple(infos),
        metadata={
            "rate_hz": rate,
            "seed": seed,
            "family": family,
            "noise": noise,
            "drop_fraction": drop_fraction,
            "warp": warp,
            "train_fraction": train_fraction,
        },
        units="m",
    )


def split_indices(data: DomainData) -> tuple[np.ndarray, np.ndarray]:
    """Indices of the ``"train"`` and ``"test"`` sequences of a stress suite."""
    labels = np.array([info.get("split", "train") for info in data.info])
    return np.flatnonzero(labels == "train"), np.flatnonzero(labels == "test")
