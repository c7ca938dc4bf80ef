"""Errors raised from the service's problem documents (RFC 9457)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Mapping, Optional


@dataclass(frozen=True)
class FieldError:
    """One wrong field: its JSON Pointer into what was sent, and what is wrong."""

    pointer: str
    detail: str

    def __str__(self) -> str:
        return f"{self.pointer or '(the document)'}: {self.detail}"


class TorqueLabError(Exception):
    """The service refused a request; ``errors`` names every wrong field.

    Attributes: ``status`` (HTTP status), ``title``, ``detail``, ``type`` (the
    problem's URN), ``errors`` (a list of :class:`FieldError`), ``retry_after``
    (seconds, when the service said when to retry) and ``request_id``.
    """

    def __init__(
        self,
        status: int,
        title: str,
        detail: str,
        type: str = "about:blank",
        errors: Optional[list[FieldError]] = None,
        retry_after: Optional[float] = None,
        request_id: Optional[str] = None,
    ) -> None:
        self.status = status
        self.title = title
        self.detail = detail
        self.type = type
        self.errors = list(errors or [])
        self.retry_after = retry_after
        self.request_id = request_id
        lines = [f"{status} {title}: {detail}"] + [f"  {e}" for e in self.errors]
        super().__init__("\n".join(lines))

    @property
    def pointers(self) -> list[str]:
        """The JSON Pointers of every wrong field."""
        return [e.pointer for e in self.errors]


class InvalidRequest(TorqueLabError):
    """400, 413, 415 or 422: what was sent is wrong (see ``errors``)."""


class Unauthorized(TorqueLabError):
    """401: a bearer token is missing or unknown."""


class NotFound(TorqueLabError):
    """404: no such job, run, preset or model."""


class Conflict(TorqueLabError):
    """409: not now (a run without a result, a job already ended)."""


class TooManyRequests(TorqueLabError):
    """429: over a quota; ``retry_after`` says when to try again."""


class Unavailable(TorqueLabError):
    """503: the service is busy or shutting down; ``retry_after`` when known."""


_BY_STATUS = {
    400: InvalidRequest,
    401: Unauthorized,
    404: NotFound,
    409: Conflict,
    413: InvalidRequest,
    415: InvalidRequest,
    422: InvalidRequest,
    429: TooManyRequests,
    503: Unavailable,
}


def from_response(status: int, body: Any, headers: Mapping[str, str]) -> TorqueLabError:
    """The error for a non-2xx answer, from its problem document when it has one."""
    problem = body if isinstance(body, dict) else {}
    retry = headers.get("retry-after")
    kind = _BY_STATUS.get(status, TorqueLabError)
    return kind(
        status=int(problem.get("status", status)),
        title=str(problem.get("title", "HTTP error")),
        detail=str(problem.get("detail", body if isinstance(body, str) else "")),
        type=str(problem.get("type", "about:blank")),
        errors=[FieldError(str(e.get("pointer", "")), str(e.get("detail", ""))) for e in problem.get("errors", [])],
        retry_after=float(retry) if retry and retry.replace(".", "", 1).isdigit() else None,
        request_id=problem.get("request_id"),
    )
