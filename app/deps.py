"""Dependencies shared by the routers: resources from the app state, the optional API token,
and the documented error responses."""

from __future__ import annotations

from typing import Annotated

from fastapi import Depends, HTTPException, Path, Request, status
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer

from app.jobs.store import JobStore
from app.models import ErrorResponse
from app.security import throttled_detail, token_ok
from app.settings import Settings

__all__ = ["get_settings", "get_store", "require_token", "errors", "ResourceId", "api_error"]

_ERROR_TEXT = {
    400: "Malformed request (a body that is not JSON, a bad Last-Event-ID header, a broken multipart body).",
    401: "Missing or wrong API token (only when the server has one configured).",
    404: "No such resource.",
    409: "The resource is not in a state that allows this (e.g. the plan has not succeeded).",
    413: "The request body or upload exceeds the size limit.",
    415: "Unsupported file type or content type.",
    422: "Invalid input; the message names the field.",
    429: "Too many queued jobs, or too many failed token attempts; retry later (see Retry-After).",
    507: "The server's data disk is full; retry after space is freed.",
}


def errors(*codes: int) -> dict[int | str, dict]:
    """OpenAPI ``responses`` entries for the given error codes (401 always included)."""
    return {code: {"model": ErrorResponse, "description": _ERROR_TEXT[code]} for code in sorted({401, 429, *codes})}


def api_error(code: int, detail: str) -> HTTPException:
    return HTTPException(status_code=code, detail=detail)


def get_settings(request: Request) -> Settings:
    return request.app.state.settings


def get_store(request: Request) -> JobStore:
    return request.app.state.store


_bearer = HTTPBearer(auto_error=False, description="Only when the server has INSPECTION_PLANNER_API_TOKEN set.")


def require_token(
    request: Request, credentials: Annotated[HTTPAuthorizationCredentials | None, Depends(_bearer)]
) -> None:
    """Reject the request unless it carries the configured bearer token (if any)."""
    token = request.app.state.settings.api_token
    if not token:
        return
    throttle = request.app.state.auth_throttle
    client = request.client.host if request.client else "?"
    wait = throttle.retry_after(client)
    if wait:  # refused unseen: a correct guess is not told apart during the lock-out
        raise HTTPException(429, detail=throttled_detail(wait), headers={"Retry-After": str(wait)})
    if credentials is None or not token_ok(credentials.credentials, token):
        throttle.failed(client)
        raise HTTPException(
            status.HTTP_401_UNAUTHORIZED, detail="missing or invalid API token", headers={"WWW-Authenticate": "Bearer"}
        )


ResourceId = Annotated[str, Path(pattern=r"^[A-Za-z0-9_-][A-Za-z0-9_.-]{0,63}$", description="Resource id.")]
"""Path parameter for plan and structure ids (a restricted alphabet: ids are file names)."""
