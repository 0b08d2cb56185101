"""Real, hand-labelled demonstrations (ICSC-HMM test data, N. Figueroa; SimPL-2.0, ``data/LICENSE-icsc_hmm-*``).

Layout of the ``.npz`` files (``/work/shared/data/README.md``): ``demo{i}__X`` (T, k) recordings, ``demo{i}__labels``
(T,) phase ids written by the data set's author; the boundaries of a label sequence z are the t with
z[t] ≠ z[t−1] (:func:`label_boundaries`).

What we feed the pipeline (our choices):

- ``wiping_fender`` — 2 demonstrations, 9 labelled segments each (N = 9): positions x, y, z and the force
  (fx, fy, fz) as the ``force`` channel.  The two recordings have periods 0.00968 s and 0.00975 s; both are used on
  their mean period without resampling, so the sample indices — and the labels — are exact (the time base is off by
  at most 0.35 %).
- ``grating_robotframe`` — 12 series, 3 segments each (N = 3), positions x, y, z; the rate is undocumented, we
  assume 100 Hz.  The 12 series form 3 groups of 4 near-identical ones, so they are not 12 independent
  demonstrations; they are segmented jointly as one set.
- ``peeling`` — 2 demonstrations with 45 and 33 labelled segments: the phase counts differ, so each is segmented on
  its own (M = 1, N = its segment count), 100 Hz.  The 26 columns are the wiping layout twice (x y z, unit
  quaternion, force, torque — for the active, then the passive arm; columns 3–6 and 16–19 have unit norm); as for
  wiping we feed the active arm's position, its force as the ``force`` channel, and the passive arm's position and
  force as the ``passive`` channel (fixed from the layout before any peeling score was seen with it).

``max_samples`` truncates every recording to its first samples (labels and N follow), for quick runs.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from benchmarks.domains.common import DomainData
from core.demos import Demonstration
from core.errors import ConfigurationError

__all__ = ["DATASETS", "RealGroup", "label_boundaries", "load"]

DATASETS = ("wiping_fender", "grating_robotframe", "peeling")
#: Peeling columns 13–15 and 20–22: the passive arm's position and force (the recording is two copies of the
#: wiping layout — x y z, a unit quaternion, force, torque — side by side; columns 3–6 and 16–19 have unit norm).
PASSIVE_ARM = np.r_[13:16, 20:23]
DEFAULT_DIR = Path(__file__).resolve().parent / "data"


def label_boundaries(labels: np.ndarray) -> np.ndarray:
    """Indices t with z[t] ≠ z[t − 1] (the first sample of every segment after the first)."""
    z = np.asarray(labels).reshape(-1)
    return (np.flatnonzero(z[1:] != z[:-1]) + 1).astype(np.int64)


@dataclass(frozen=True, eq=False)
class RealGroup:
    """Demonstrations that are segmented together (same N)."""

    name: str
    positions: tuple[np.ndarray, ...]
    channels: tuple[dict[str, np.ndarray], ...]
    boundaries: tuple[np.ndarray, ...]
    dt: float
    n_kinds: int = 0  # how many distinct labels the author used (phases that recur count once)

    @property
    def n_phases(self) -> int:
        return int(self.boundaries[0].size) + 1

    def as_domain(self) -> DomainData:
        """The group as a :class:`~benchmarks.domains.common.DomainData` (``clean`` = the recorded positions)."""
        demos = tuple(
            Demonstration(p, dt=self.dt, channels=c or None, name=f"{self.name}[{i}]")
            for i, (p, c) in enumerate(zip(self.positions, self.channels))
        )
        return DomainData(
            name=self.name,
            demos=demos,
            boundaries=self.boundaries,
            dt=self.dt,
            n_phases=self.n_phases,
            phase_names=tuple(f"segment-{k + 1}" for k in range(self.n_phases)),
            subjects=tuple(f"{self.name}-{i}" for i in range(len(demos))),
            clean=self.positions,
            info=tuple({} for _ in demos),
            metadata={"source": "ICSC-HMM (N. Figueroa), SimPL-2.0"},
            units="m",
        )


def load(name: str, *, data_dir: Path | str | None = None, max_samples: int | None = None) -> list[RealGroup]:
    """Load one data set as groups of demonstrations with their hand-label boundaries.

    Parameters
    ----------
    name : {"wiping_fender", "grating_robotframe", "peeling"}
    data_dir : path, optional
        Folder with the ``.npz`` files (default ``benchmarks/data``).
    max_samples : int, optional
        Keep only the first ``max_samples`` samples of each recording.
    """
    if name not in DATASETS:
        raise ConfigurationError(f"unknown data set {name!r}; use one of {DATASETS}")
    path = Path(data_dir or DEFAULT_DIR) / f"{name}.npz"
    if not path.exists():
        raise FileNotFoundError(f"{path} not found")
    with np.load(path, allow_pickle=False) as data:
        n = int(data["n_demos"])
        xs = [np.asarray(data[f"demo{i}__X"], dtype=float) for i in range(n)]
        zs = [np.asarray(data[f"demo{i}__labels"]) for i in range(n)]
        dts = np.asarray(data["dt"], dtype=float).reshape(-1) if "dt" in data.files else None
    if max_samples is not None:
        xs = [x[: int(max_samples)] for x in xs]
        zs = [z[: int(max_samples)] for z in zs]
    bounds = [label_boundaries(z) for z in zs]
    kinds = [int(np.unique(z).size) for z in zs]
    if name == "wiping_fender":
        dt = float(np.mean(dts)) if dts is not None else 0.01
        counts = {b.size for b in bounds}
        if len(counts) == 1:
            return [
                RealGroup(
                    name,
                    tuple(x[:, :3] for x in xs),
                    tuple({"force": x[:, 7:10]} for x in xs),
                    tuple(bounds),
                    dt,
                    max(kinds),
                )
            ]
        return [
            RealGroup(f"{name}[{i}]", (x[:, :3],), ({"force": x[:, 7:10]},), (b,), dt, k)
            for i, (x, b, k) in enumerate(zip(xs, bounds, kinds))
        ]
    if name == "grating_robotframe":
        keep = [i for i, b in enumerate(bounds) if b.size == bounds[0].size]
        return [
            RealGroup(
                name,
                tuple(xs[i][:, :3] for i in keep),
                tuple({} for _ in keep),
                tuple(bounds[i] for i in keep),
                0.01,
                max(kinds[i] for i in keep),
            )
        ]
    dt = float(dts[0]) if dts is not None and dts.size else 0.01
    return [
        RealGroup(f"{name}[{i}]", (x[:, :3],), ({"force": x[:, 7:10], "passive": x[:, PASSIVE_ARM]},), (b,), dt, k)
        for i, (x, b, k) in enumerate(zip(xs, bounds, kinds))
        if b.size >= 1
    ]
