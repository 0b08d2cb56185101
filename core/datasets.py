"""The real demonstrations bundled with Cadence (``core/data``), as :class:`~core.demos.Demonstration` lists.

- ``hammer``: 6 demonstrations of a person hammering with a Kinova j2s6s300 arm, end-effector pose at ~10 Hz
  (PUMA repository of R. Pérez-Dattari, MIT licence, ``core/data/LICENSE-puma``).  Positions are x, y, z in metres;
  the quaternion (qx, qy, qz, qw) is the demonstration's ``orientations`` (``orientation="pose"``, the default)
  or the extra channel ``orientation``.
- ``letters``: 2-D handwritten letters A–Z, 10–16 demonstrations each, 200 samples (pbdlib-python by E. Pignat and
  S. Calinon, MIT, ``core/data/LICENSE-pbdlib``).  The recordings carry no time base; we use dt = 0.01 s.
"""

from __future__ import annotations

from importlib import resources
from typing import Any

import numpy as np

from core.demos import Demonstration
from core.errors import ConfigurationError

__all__ = ["load_hammer", "load_letters", "LETTERS_DT"]

LETTERS_DT = 0.01


def _open(name: str) -> Any:
    with resources.as_file(resources.files("core").joinpath("data", name)) as path:
        return np.load(path, allow_pickle=False)


def load_hammer(*, orientation: str = "pose") -> list[Demonstration]:
    """The six hammering demonstrations (timestamped, ~10 Hz, positions in metres).

    Parameters
    ----------
    orientation : {"pose", "channel", "none"}
        Where the recorded quaternions go: ``Demonstration.orientations`` (``"pose"``, the default: the full
        tool pose, modelled by the skill in the tangent space of each phase's mean rotation), the extra channel
        ``"orientation"`` (raw components standardised one by one, as before orientation was part of a
        demonstration — q and −q then differ), or nowhere.
    """
    if orientation not in ("channel", "pose", "none"):
        raise ConfigurationError(f'orientation must be "channel", "pose" or "none", got {orientation!r}')
    demos = []
    with _open("hammer.npz") as data:
        i = 0
        while f"demo{i}__pose" in data.files:
            pose = data[f"demo{i}__pose"]
            quat = pose[:, 3:7]
            demos.append(
                Demonstration(
                    pose[:, :3],
                    timestamps=data[f"demo{i}__t"],
                    channels={"orientation": quat} if orientation == "channel" else None,
                    orientations=quat if orientation == "pose" else None,
                    name=f"hammer[{i}]",
                )
            )
            i += 1
    return demos


def load_letters(letter: str = "S") -> list[Demonstration]:
    """All demonstrations of one handwritten letter (2-D, 200 samples, dt = 0.01 s)."""
    with _open("letters2d.npz") as data:
        letters = [str(x) for x in data["letters"]]
        if letter.upper() not in letters:
            raise ConfigurationError(f"letter must be one of {''.join(letters)}, got {letter!r}")
        k = letters.index(letter.upper())
        rows = np.flatnonzero(data["letter_id"] == k)
        pos = data["pos"][rows]  # (n, 2, 200)
    return [
        Demonstration(pos[i].T, dt=LETTERS_DT, name=f"letter-{letter.upper()}[{i}]") for i in range(pos.shape[0])
    ]
