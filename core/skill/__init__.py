"""The learned skill, by concern.

- :mod:`core.skill.skill` — :class:`Skill` (generate with start/goal/via-points/goal orientation, sample,
  envelope, align, to_json/from_json) and its results :class:`GeneratedTrajectory`, :class:`Envelope`;
- :mod:`core.skill.learn` — :func:`learn_skill`, :func:`fit_primitive`, :func:`fit_orientation`;
- :mod:`core.skill.observation` — :class:`ObservationModel`, the HSMM observations of new demonstrations;
- :mod:`core.skill.serialise` — the versioned JSON format (:data:`FORMAT_VERSION`, older versions read);
- :mod:`core.skill.envelopes` — the envelopes' small-sample calibration on the training demonstrations
  (:class:`~core.skill.envelopes.Target`, :func:`~core.skill.envelopes.calibrate_target`);
- :mod:`core.skill.evaluation` — leave-one-out fidelity of positions (:func:`leave_one_out`, Sec 3.11) and of
  orientations (:func:`orientation_leave_one_out`).
"""

from __future__ import annotations

from core.skill.evaluation import (
    FoldResult,
    LeaveOneOutReport,
    MethodReport,
    OrientationLeaveOneOut,
    leave_one_out,
    orientation_leave_one_out,
)
from core.skill.learn import fit_orientation, fit_primitive, learn_skill
from core.skill.observation import ObservationModel
from core.skill.serialise import FORMAT_VERSION, READABLE_VERSIONS
from core.skill.skill import Envelope, GeneratedTrajectory, Skill

__all__ = [
    "FORMAT_VERSION",
    "READABLE_VERSIONS",
    "GeneratedTrajectory",
    "Envelope",
    "ObservationModel",
    "Skill",
    "learn_skill",
    "fit_primitive",
    "fit_orientation",
    "FoldResult",
    "MethodReport",
    "LeaveOneOutReport",
    "leave_one_out",
    "OrientationLeaveOneOut",
    "orientation_leave_one_out",
]
