"""Risk envelopes of a skill, and scoring of a submitted trajectory against them."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Query

from service.api.deps import ComputeDep, SkillDep, StoreDep
from service.api.errors import FieldProblem
from service.api.routes.common import check_sample_count, require_ready, skill_ref
from service.compute import envelope_task, score_task
from service.schemas import ErrorPublic, RiskEnvelopePublic, RiskScorePublic, RiskScoreRequest

router = APIRouter(prefix="/skills/{skill_id}/risk", tags=["risk"])

_ERRORS = {
    404: {"model": ErrorPublic, "description": "no such skill"},
    409: {"model": ErrorPublic, "description": "the skill is not trained yet (or failed)"},
    422: {"model": ErrorPublic, "description": "invalid query"},
}


@router.get("", response_model=RiskEnvelopePublic, responses=_ERRORS, summary="envelopes per sample and per phase")
def get_envelope(
    record: SkillDep,
    store: StoreDep,
    compute: ComputeDep,
    confidence: Annotated[float, Query(gt=0.0, lt=1.0, allow_inf_nan=False, description="mass inside")] = 0.95,
    dt: Annotated[float | None, Query(ge=0.001, le=1.0, allow_inf_nan=False)] = None,
    t_start: Annotated[float | None, Query(ge=0.0, le=1e6, allow_inf_nan=False)] = None,
    t_end: Annotated[float | None, Query(ge=0.0, le=1e6, allow_inf_nan=False)] = None,
    include_covariance: Annotated[bool, Query(description="add the (T, d, d) covariances")] = False,
) -> RiskEnvelopePublic:
    """Mean, std and ``confidence`` bounds of the learned distribution, per sample and summarised per phase."""
    require_ready(record)
    if t_start is not None and t_end is not None and t_end < t_start:
        raise FieldProblem("query.t_end", f"is {t_end}, before t_start = {t_start}; give t_end >= t_start")
    check_sample_count(record, dt, 1.0, "query.dt")
    query = {
        "confidence": confidence,
        "dt": dt,
        "t_start": t_start,
        "t_end": t_end,
        "include_covariance": include_covariance,
    }
    result = compute.run(envelope_task, skill_ref(store.url, record), query)
    return RiskEnvelopePublic(skill_id=record.id, **result)


@router.post("", response_model=RiskScorePublic, responses=_ERRORS, summary="score a submitted trajectory")
def score_trajectory(record: SkillDep, body: RiskScoreRequest, store: StoreDep, compute: ComputeDep) -> RiskScorePublic:
    """Mahalanobis deviation from the skill, probability of leaving the envelope, constraints it would violate."""
    require_ready(record)
    d = len(body.position[0])
    if d != record.n_dims:
        raise FieldProblem("body.position", f"rows have {d} values but the skill has {record.n_dims} dimensions")
    for i, ob in enumerate(body.obstacles):
        if len(ob.center) != record.n_dims:
            raise FieldProblem(f"body.obstacles.{i}.center", f"needs {record.n_dims} values")
    result = compute.run(score_task, skill_ref(store.url, record), body.model_dump(mode="json"))
    return RiskScorePublic(skill_id=record.id, **result)
