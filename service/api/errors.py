"""Exception handlers: every error a client can cause becomes a 4xx with a message saying what to change."""

from __future__ import annotations

import logging

from fastapi import FastAPI, Request, status
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse

from core.errors import CadenceError, InfeasibleRequestError, NotFittedError
from service.compute import ComputeUnavailable
from service.schemas import ErrorPublic, FieldError
from service.store import IdempotencyConflict, UnknownSkillError

__all__ = ["install_error_handlers", "field_error", "FieldProblem", "Infeasible"]

log = logging.getLogger(__name__)

_MAX_LISTED = 10


class FieldProblem(Exception):
    """A request field that does not fit the skill (answered with 422 naming the field)."""

    def __init__(self, field: str, message: str) -> None:
        super().__init__(f"{field}: {message}")
        self.field = field
        self.message = message


class Infeasible(Exception):
    """The planner returned a trajectory marked infeasible (answered with 422 and its reasons)."""

    def __init__(self, reasons: list[str]) -> None:
        super().__init__("; ".join(reasons))
        self.reasons = reasons


def _loc(loc: tuple | list) -> str:
    return ".".join(str(p) for p in loc)


def field_error(field: str, message: str, status_code: int = status.HTTP_422_UNPROCESSABLE_CONTENT) -> JSONResponse:
    """A 4xx naming one field."""
    body = ErrorPublic(detail=f"{field}: {message}", errors=[FieldError(field=field, message=message)])
    return JSONResponse(body.model_dump(exclude_none=True), status_code=status_code)


async def _validation(_request: Request, exc: RequestValidationError) -> JSONResponse:
    errors = []
    for err in exc.errors():
        message = str(err.get("msg", "invalid value"))
        if err.get("type") == "finite_number":
            message += " (NaN and infinity are not accepted; use null for a missing demonstration sample)"
        elif err.get("type") == "json_invalid":
            message = "the body is not valid JSON (" + str(err.get("ctx", {}).get("error", "parse error")) + ")"
        errors.append(FieldError(field=_loc(err.get("loc", ())), message=message))
    listed = "; ".join(f"{e.field}: {e.message}" for e in errors[:_MAX_LISTED])
    more = f" (and {len(errors) - _MAX_LISTED} more)" if len(errors) > _MAX_LISTED else ""
    body = ErrorPublic(detail=f"invalid request: {listed}{more}", errors=errors[:100])
    return JSONResponse(body.model_dump(exclude_none=True), status_code=status.HTTP_422_UNPROCESSABLE_CONTENT)


async def _cadence(_request: Request, exc: CadenceError) -> JSONResponse:
    if isinstance(exc, InfeasibleRequestError):
        body = ErrorPublic(detail=f"infeasible request: {exc}", reasons=list(exc.reasons))
        return JSONResponse(body.model_dump(exclude_none=True), status_code=status.HTTP_422_UNPROCESSABLE_CONTENT)
    if isinstance(exc, NotFittedError):
        return JSONResponse({"detail": str(exc)}, status_code=status.HTTP_409_CONFLICT)
    return JSONResponse({"detail": str(exc)}, status_code=status.HTTP_422_UNPROCESSABLE_CONTENT)


async def _field_problem(_request: Request, exc: FieldProblem) -> JSONResponse:
    return field_error(exc.field, exc.message)


async def _infeasible(_request: Request, exc: Infeasible) -> JSONResponse:
    body = ErrorPublic(detail="no feasible trajectory: " + "; ".join(exc.reasons), reasons=exc.reasons)
    return JSONResponse(body.model_dump(exclude_none=True), status_code=status.HTTP_422_UNPROCESSABLE_CONTENT)


async def _unavailable(_request: Request, exc: ComputeUnavailable) -> JSONResponse:
    return JSONResponse(
        {"detail": str(exc)}, status_code=status.HTTP_503_SERVICE_UNAVAILABLE, headers={"Retry-After": "1"}
    )


async def _unknown_skill(_request: Request, exc: UnknownSkillError) -> JSONResponse:
    return JSONResponse({"detail": str(exc)}, status_code=status.HTTP_404_NOT_FOUND)


async def _idempotency(_request: Request, exc: IdempotencyConflict) -> JSONResponse:
    return field_error("header.Idempotency-Key", str(exc))


async def _internal(request: Request, exc: Exception) -> JSONResponse:
    log.exception("unhandled error on %s %s", request.method, request.url.path, exc_info=exc)
    return JSONResponse({"detail": "internal error; this is a bug in Cadence"}, status_code=500)


def install_error_handlers(app: FastAPI) -> None:
    app.add_exception_handler(RequestValidationError, _validation)  # type: ignore[arg-type]
    app.add_exception_handler(CadenceError, _cadence)  # type: ignore[arg-type]
    app.add_exception_handler(FieldProblem, _field_problem)  # type: ignore[arg-type]
    app.add_exception_handler(Infeasible, _infeasible)  # type: ignore[arg-type]
    app.add_exception_handler(ComputeUnavailable, _unavailable)  # type: ignore[arg-type]
    app.add_exception_handler(UnknownSkillError, _unknown_skill)  # type: ignore[arg-type]
    app.add_exception_handler(IdempotencyConflict, _idempotency)  # type: ignore[arg-type]
    app.add_exception_handler(Exception, _internal)
