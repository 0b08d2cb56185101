"""How a skill turns a prepared demonstration into HSMM observations: the training standardisation.

A :class:`~core.skill.Skill` keeps what :meth:`~core.skill.Skill.align` needs to decode a new demonstration under
the fixed HSMM (semi-Markov Viterbi): the observation parts and their standardisation (pooled mean and std of every
column over the training demonstrations, including the saliency column for w*).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from core.demos import PreparedDemonstration
from core.errors import DemonstrationError

__all__ = ["ObservationModel"]


def _pooled_stats(columns: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """Mean and std of columns pooled over demonstrations, with the rule of core.segmentation (constant → 1)."""
    pooled = np.concatenate(columns, axis=0)
    mean = pooled.mean(axis=0)
    std = pooled.std(axis=0)
    std = np.where(std > 1e-12 * np.maximum(1.0, np.abs(mean)), std, 1.0)
    return mean, std


@dataclass(frozen=True)
class ObservationModel:
    """How HSMM observations o_t are built from a prepared demonstration (the training standardisation).

    Attributes
    ----------
    parts : tuple of str            observation parts in column order (``core.segmentation.OBSERVATION_PARTS``).
    means, stds : dict[str, ndarray]  per part, the pooled column statistics of the training demonstrations.
    channels : tuple of str         extra channel names, sorted (the "channels" part).
    weights : ndarray (4,)          w used for the saliency column.
    """

    parts: tuple[str, ...]
    means: dict[str, np.ndarray]
    stds: dict[str, np.ndarray]
    channels: tuple[str, ...]
    weights: np.ndarray

    @staticmethod
    def _raw_columns(part: str, demo: PreparedDemonstration, feats: Any, weights: np.ndarray,
                     channels: Sequence[str]) -> np.ndarray | None:
        from core.segmentation import observation_columns

        return observation_columns(part, demo, feats, weights=weights, channels=channels)

    @classmethod
    def from_training(
        cls, demos: Sequence[PreparedDemonstration], parts: Sequence[str], weights: np.ndarray
    ) -> ObservationModel:
        """Recompute the pooled standardisation of :func:`core.segmentation.build_inputs` for weights w."""
        from core.features import kinematic_features

        feats = [kinematic_features(d.positions, d.dt) for d in demos]
        channels = tuple(sorted(demos[0].channels))
        means, stds = {}, {}
        for part in parts:
            cols = [cls._raw_columns(part, d, f, weights, channels) for d, f in zip(demos, feats)]
            if cols[0] is None:
                continue
            means[part], stds[part] = _pooled_stats(cols)  # type: ignore[arg-type]
        return cls(tuple(parts), means, stds, channels, np.asarray(weights, dtype=float).copy())

    def observe(self, demo: PreparedDemonstration) -> np.ndarray:
        """o_t (T, k) of one prepared demonstration under the training standardisation."""
        from core.features import kinematic_features

        if tuple(sorted(demo.channels)) != self.channels and "channels" in self.means:
            raise DemonstrationError(
                f"{demo.name}: the skill was learned with extra channels {list(self.channels)}, the demonstration "
                f"has {sorted(demo.channels)}; record the same channels"
            )
        feats = kinematic_features(demo.positions, demo.dt)
        blocks = []
        for part in self.parts:
            if part not in self.means:
                continue
            col = self._raw_columns(part, demo, feats, self.weights, self.channels)
            if col is None:  # pragma: no cover - parts without columns are not in ``means``
                continue
            blocks.append((col - self.means[part]) / self.stds[part])
        return np.concatenate(blocks, axis=1)

    def to_dict(self) -> dict[str, Any]:
        return {"parts": list(self.parts), "means": {k: v.tolist() for k, v in self.means.items()},
                "stds": {k: v.tolist() for k, v in self.stds.items()}, "channels": list(self.channels),
                "weights": self.weights.tolist()}

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> ObservationModel:
        return cls(tuple(data["parts"]), {k: np.asarray(v, dtype=float) for k, v in data["means"].items()},
                   {k: np.asarray(v, dtype=float) for k, v in data["stds"].items()}, tuple(data["channels"]),
                   np.asarray(data["weights"], dtype=float))


