"""The operator's HTTP API (FastAPI; the OpenAPI schema at /openapi.json, docs at /docs).

Reading (state, camera, plan, sessions, config) needs a login; commanding needs control (one operator
at a time, `backend.app.logins.control`). The e-stop needs only a login: anyone watching may stop the robot.
Waking the robot (it stands up) and putting it to rest are commands too: nothing wakes it unasked.
Errors are JSON `{"detail": message}`: 401 not logged in, 403 someone else controls, 409 not now
(a phase is running, no session...), 422 a malformed or out-of-range request, 429 too many wrong tokens
from this address (with Retry-After), 503 the robot is not answering. A rejected command changes nothing.
"""

# No `from __future__ import annotations` here: FastAPI reads these annotations at run time.
import inspect
import math
import re
from collections.abc import Callable
from typing import Annotated, Any

from fastapi import APIRouter, Depends, FastAPI, Request, Response
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from pydantic import BaseModel, ValidationError
from starlette.exceptions import HTTPException as StarletteHTTPException

from backend.app.commands import COMMANDS, Access, Call, Command, Empty
from backend.app.logins.control import SESSION_COOKIE, ControlDesk, Operator
from backend.app.logins.routes import bearer_token, build_login_router
from backend.app.statuses import ERROR_STATUS
from backend.app.stored_files import FileReply
from backend.util.bounded_text import MAX_ERROR_DETAIL_CHARS, MAX_ERROR_ITEMS, bounded_detail

_PATH_PARAM = re.compile(r"\{(\w+)\}")


def build_router(runtime_of, desk_of) -> APIRouter:
    """Every command of the table as a route, over the app's runtime and control desk (looked up per request:
    they live in app.state), with the login routes and the health check."""
    router = APIRouter(prefix="/api")

    # The login checks are async: they only look up memory, and a sync dependency costs every request a hop
    # to the thread pool and back, which on a busy 2-core host is most of a cheap request's latency.
    async def login(request: Request, token: Annotated[str | None, Depends(bearer_token)]) -> Operator:
        return desk_of(request).who(token or request.cookies.get(SESSION_COOKIE))

    async def control(request: Request, token: Annotated[str | None, Depends(bearer_token)]) -> Operator:
        return desk_of(request).require_control(token or request.cookies.get(SESSION_COOKIE))

    caller = {Access.LOGIN: login, Access.ANYONE: login, Access.CONTROL: control}

    @router.get("/health")
    def health(request: Request) -> dict:
        runtime = runtime_of(request)
        return {"ok": True, "robot": runtime.robot if "://" not in runtime.robot else "naoqi", "fault": runtime.fault}

    router.include_router(build_login_router(desk_of))
    for command in COMMANDS.values():
        _add_route(router, command, Annotated[Operator, Depends(caller[command.access])], runtime_of, desk_of)
    return router


def _add_route(router: APIRouter, command: Command, caller: Any, runtime_of: Callable, desk_of: Callable) -> None:
    """One command as a route: a POST's JSON body, or a GET's path and query parameters, checked with the
    command's request model (422 as FastAPI's own), then its handler; a file reply goes out as its bytes."""
    takes_body = command.method in ("POST", "PATCH") and command.request is not Empty
    path_params = _PATH_PARAM.findall(command.path)

    def call_of(request: Request, you: Operator, body: BaseModel | None) -> Call:
        if body is None:
            fields = command.request.model_fields  # a query parameter of no meaning here is ignored, as HTTP has it
            given = {**{k: v for k, v in request.query_params.items() if k in fields}, **request.path_params}
            try:
                body = command.request.model_validate(given)
            except ValidationError as error:
                raise RequestValidationError(error.errors()) from None
        return Call(runtime_of(request), desk_of(request), you, body)

    def reply(result: Any) -> Any:
        if isinstance(result, FileReply):
            headers = {"Cache-Control": "no-store"} if result.no_store else None
            return Response(result.content, media_type=result.media_type, headers=headers)
        return result

    if command.is_async:

        async def endpoint(request: Request, you: caller, body: command.request = None, **_path: str) -> Any:
            return reply(await command.run(call_of(request, you, body)))

    else:

        def endpoint(request: Request, you: caller, body: command.request = None, **_path: str) -> Any:
            return reply(command.run(call_of(request, you, body)))

    own = inspect.signature(endpoint).parameters.items()
    parameters = [p for name, p in own if (name != "body" or takes_body) and p.kind != p.VAR_KEYWORD]
    parameters += [inspect.Parameter(n, inspect.Parameter.KEYWORD_ONLY, annotation=str) for n in path_params]
    if takes_body:  # required, as the model says; no longer optional
        parameters = [p.replace(default=inspect.Parameter.empty) if p.name == "body" else p for p in parameters]
    endpoint.__signature__ = inspect.Signature(parameters)
    endpoint.__name__ = command.name
    endpoint.__doc__ = command.doc or None
    router.add_api_route(
        f"/{command.path}",
        endpoint,
        methods=[command.method],
        response_model=command.reply,
        name=command.name,
        summary=command.name.replace("_", " "),
    )


def install_error_handlers(app: FastAPI) -> None:
    """Typed errors to status codes, with the message as the detail."""

    def reply(status: int):
        async def handler(_request: Request, error: Exception) -> JSONResponse:
            retry_after_s = getattr(error, "retry_after_s", None)  # a throttled login: when to try again
            headers = None if retry_after_s is None else {"Retry-After": str(math.ceil(retry_after_s))}
            return JSONResponse({"detail": str(error)[:MAX_ERROR_DETAIL_CHARS]}, status_code=status, headers=headers)

        return handler

    async def invalid_request(_request: Request, error: RequestValidationError) -> JSONResponse:
        # Not the default handler: it echoes the input, which may hold NaN (and fails to encode), a secret, or
        # megabytes of bad keys. The first few problems, each cut short, are enough to mend a request.
        errors = error.errors()
        problems = [
            {
                "loc": [str(p)[:100] for p in e.get("loc", ())][:8],
                "msg": str(e.get("msg", ""))[:200],
                "type": str(e.get("type", ""))[:60],
            }
            for e in errors[:MAX_ERROR_ITEMS]
        ]
        message = bounded_detail([f"{'.'.join(p['loc'])}: {p['msg']}" for p in problems])
        if len(errors) > MAX_ERROR_ITEMS:
            message = f"{message}; and {len(errors) - MAX_ERROR_ITEMS} more"[:MAX_ERROR_DETAIL_CHARS]
        return JSONResponse({"detail": message or "malformed request", "errors": problems}, status_code=422)

    async def http_error(_request: Request, error: StarletteHTTPException) -> JSONResponse:
        detail = error.detail if not isinstance(error.detail, str) else error.detail[:MAX_ERROR_DETAIL_CHARS]
        return JSONResponse({"detail": detail}, status_code=error.status_code, headers=error.headers)

    app.add_exception_handler(RequestValidationError, invalid_request)
    app.add_exception_handler(StarletteHTTPException, http_error)
    for error_class, status in ERROR_STATUS.items():
        app.add_exception_handler(error_class, reply(status))


__all__ = ["ControlDesk", "MAX_ERROR_DETAIL_CHARS", "bounded_detail", "build_router", "install_error_handlers"]
