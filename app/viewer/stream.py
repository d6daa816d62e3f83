"""The viewer's side of the REST API: a small httpx client and a server-sent-events reader.

The viewer is a client of the API like any other (over loopback to the API's own port), so
it shows exactly what the event stream carries. :func:`parse_sse` implements the
text/event-stream framing (``id:``, ``event:``, multi-line ``data:``, comments, blank-line
dispatch); :meth:`ApiClient.follow` reconnects with ``Last-Event-ID`` until the plan ends.
Events are typed by :mod:`app.wire`: exactly ``state``, ``progress`` and one final ``end``.

Each browser session has its own client, carrying the token that browser's user entered
(the server's own token is never used on a browser's behalf).
"""

from __future__ import annotations

import json
import threading
import time
from dataclasses import dataclass
from typing import Callable, Iterable, Iterator

import httpx

from app.wire import FINAL_STATES, EventKind, LandmarkSet, StructureGeometry

__all__ = ["ApiClient", "ApiError", "SseEvent", "parse_sse", "is_terminal"]

TERMINAL_STATES = FINAL_STATES

EXPORT_TIMEOUT = httpx.Timeout(connect=10.0, read=600.0, write=30.0, pool=30.0)
"""An export is a child process on the server, queued behind ``export_concurrency`` others
and limited by ``export_timeout_s`` (120 s by default): the client's usual 30 s read timeout
turned exports still waiting in that queue into "the API did not answer"."""


class ApiError(RuntimeError):
    """The API answered with an error; ``str()`` is its ``detail`` message."""

    def __init__(self, status: int, detail: str):
        super().__init__(detail)
        self.status = status


@dataclass
class SseEvent:
    """One dispatched server-sent event."""

    id: str | None
    event: str
    data: object
    """Decoded JSON when the data is JSON, else the raw text."""


def parse_sse(lines: Iterable[str]) -> Iterator[SseEvent]:
    """Decode a text/event-stream given line by line (without line terminators)."""
    event_id: str | None = None
    name = ""
    data: list[str] = []
    for raw in lines:
        line = raw.rstrip("\r")
        if line == "":
            if data:
                text = "\n".join(data)
                try:
                    payload = json.loads(text)
                except ValueError:
                    payload = text
                yield SseEvent(event_id, name or "message", payload)
            name, data = "", []
            continue
        if line.startswith(":"):
            continue  # comment / keep-alive
        field, _, value = line.partition(":")
        if value.startswith(" "):
            value = value[1:]
        if field == "data":
            data.append(value)
        elif field == "event":
            name = value
        elif field == "id":
            event_id = value
    # A stream that ends without a trailing blank line does not dispatch its last event.


def is_terminal(ev: SseEvent) -> bool:
    """Whether an event is the stream's final one: the ``end`` event, nothing else."""
    return ev.event == EventKind.end.value


class ApiClient:
    """Synchronous client of the planner's REST API (``base_url`` like
    ``http://127.0.0.1:8000``; routes under ``/api``)."""

    def __init__(self, base_url: str, *, token: str | None = None, timeout: float = 30.0):
        headers = {"Authorization": f"Bearer {token}"} if token else {}
        self.base_url = base_url.rstrip("/")
        self._http = httpx.Client(base_url=self.base_url, headers=headers, timeout=timeout, trust_env=False)

    def close(self) -> None:
        self._http.close()

    def set_token(self, token: str | None) -> None:
        """Use ``token`` (the one the browser's user entered) from now on; None: no token."""
        if token:
            self._http.headers["Authorization"] = f"Bearer {token}"
        else:
            self._http.headers.pop("Authorization", None)

    def get_schema(self) -> dict:
        """``GET /api/schema``: every section's JSON schema and the planner names."""
        return self._check(self._http.get("/api/schema")).json()

    def get_scenario(self, plan_id: str) -> dict:
        """The scenario a plan was submitted with."""
        return self._check(self._http.get(f"/api/plans/{plan_id}/scenario")).json()

    def get_landmarks(self, plan_id: str) -> LandmarkSet:
        """The plan's landmarks and UAV starts (those its events refer to)."""
        return LandmarkSet.model_validate(self._check(self._http.get(f"/api/plans/{plan_id}/landmarks")).json())

    def preview(self, scenario: dict) -> LandmarkSet:
        """Landmarks and starts of a scenario that is not planned (nothing is queued)."""
        return LandmarkSet.model_validate(self._check(self._http.post("/api/scenarios/preview", json=scenario)).json())

    def structure_geometry(
        self, structure_id: str, *, scale: float = 1.0, up_axis: str = "z", recentre: bool = False
    ) -> StructureGeometry:
        params = {"scale": scale, "up_axis": up_axis, "recentre": str(bool(recentre)).lower()}
        resp = self._http.get(f"/api/structures/{structure_id}/geometry", params=params)
        return StructureGeometry.model_validate(self._check(resp).json())

    def _check(self, resp: httpx.Response) -> httpx.Response:
        if resp.status_code >= 400:
            try:
                detail = resp.json().get("detail")
            except ValueError:
                detail = None
            if not isinstance(detail, str):
                detail = json.dumps(detail) if detail is not None else resp.text[:300]
            raise ApiError(resp.status_code, f"{resp.status_code}: {detail}")
        return resp

    @staticmethod
    def _items(body) -> list[dict]:
        if isinstance(body, list):
            return body
        if isinstance(body, dict):
            for key in ("items", "structures", "plans", "results"):
                if isinstance(body.get(key), list):
                    return body[key]
        return []

    def health(self) -> bool:
        try:
            return self._http.get("/api/health").status_code < 500
        except httpx.HTTPError:
            return False

    def list_structures(self) -> list[dict]:
        return self._items(self._check(self._http.get("/api/structures")).json())

    def upload_structure(self, filename: str, content: bytes) -> dict:
        resp = self._http.post("/api/structures", files={"file": (filename, content)})
        return self._check(resp).json()

    def create_plan(self, scenario: dict) -> str:
        body = self._check(self._http.post("/api/plans", json=scenario)).json()
        return str(body.get("id") or body.get("job_id") or body.get("plan_id"))

    def list_plans(self, limit: int = 50) -> list[dict]:
        """Plans, newest first."""
        return self._items(self._check(self._http.get("/api/plans", params={"limit": limit})).json())

    def get_plan(self, plan_id: str) -> dict:
        return self._check(self._http.get(f"/api/plans/{plan_id}")).json()

    def get_result(self, plan_id: str) -> dict:
        return self._check(self._http.get(f"/api/plans/{plan_id}/result")).json()

    def get_file(self, plan_id: str, name: str) -> bytes:
        """A file of a succeeded plan's result folder (``agent_<i>.npz`` ...)."""
        return self._check(self._http.get(f"/api/plans/{plan_id}/files/{name}")).content

    def cancel(self, plan_id: str) -> dict:
        return self._check(self._http.post(f"/api/plans/{plan_id}/cancel")).json()

    def export(
        self,
        plan_id: str,
        fmt: str,
        *,
        home: tuple[float, float, float] | None = None,
        firmware: str | None = None,
        mission: dict | None = None,
    ) -> tuple[str, bytes]:
        """Download one export (``mission``: export overrides, the scenario's mission
        section fields); returns (file name, content)."""
        params = {}
        if mission:
            params["mission"] = json.dumps(mission)
        if home is not None:
            params["home"] = ",".join(f"{v:.8g}" for v in home)
        if firmware:
            params["firmware"] = firmware
        resp = self._check(self._http.get(f"/api/plans/{plan_id}/export/{fmt}", params=params, timeout=EXPORT_TIMEOUT))
        name = _filename_from_disposition(resp.headers.get("content-disposition", ""))
        return name or f"plan_{plan_id}.{fmt}", resp.content

    def get_mission(self, mission_id: str) -> dict:
        """Status and scenario of a distributed inspection (``GET /api/missions/{id}``)."""
        return self._check(self._http.get(f"/api/missions/{mission_id}")).json()

    def create_compare(self, scenario: dict, *, planners: list[str] | None = None, C_star: float | None = None) -> str:
        """Queue a comparison of planners on ``scenario`` (``POST /api/compares``); its id."""
        body: dict = {"scenario": scenario}
        if planners:
            body["planners"] = planners
        if C_star is not None:
            body["C_star"] = C_star
        return str(self._check(self._http.post("/api/compares", json=body)).json()["id"])

    def get_compare(self, compare_id: str) -> dict:
        return self._check(self._http.get(f"/api/compares/{compare_id}")).json()

    def get_compare_file(self, compare_id: str, name: str) -> bytes:
        """``compare.json``, ``report.md``, ``metrics.png`` or ``missed.png`` of a comparison."""
        return self._check(self._http.get(f"/api/compares/{compare_id}/files/{name}")).content

    def events(self, plan_id: str, *, last_event_id: str | None = None, kind: str = "plans") -> Iterator[SseEvent]:
        """Stream the events of a plan (``kind="plans"``) or of a distributed mission
        (``kind="missions"``, the observer's relay) from the start or after ``last_event_id``."""
        headers = {"Accept": "text/event-stream"}
        if last_event_id is not None:
            headers["Last-Event-ID"] = last_event_id
        timeout = httpx.Timeout(connect=10.0, read=120.0, write=10.0, pool=10.0)
        with self._http.stream("GET", f"/api/{kind}/{plan_id}/events", headers=headers, timeout=timeout) as resp:
            self._check_stream(resp)
            yield from parse_sse(resp.iter_lines())

    def _check_stream(self, resp: httpx.Response) -> None:
        if resp.status_code >= 400:
            resp.read()
            self._check(resp)

    def follow(
        self,
        plan_id: str,
        on_event: Callable[[SseEvent], None],
        *,
        stop: threading.Event | None = None,
        retries: int = 20,
        kind: str = "plans",
    ) -> str:
        """Feed every event of the plan (or mission, ``kind="missions"``) to ``on_event``
        until the final one; reconnect with Last-Event-ID when the connection drops. Returns
        the final state (or ``"stopped"`` when ``stop`` was set)."""
        stop = stop or threading.Event()
        last_id: str | None = None
        failures = 0
        while not stop.is_set():
            got = 0
            try:
                for ev in self.events(plan_id, last_event_id=last_id, kind=kind):
                    if stop.is_set():
                        return "stopped"
                    if ev.id is not None:
                        last_id = ev.id
                    failures, got = 0, got + 1
                    on_event(ev)
                    if is_terminal(ev):
                        return self._final_state(plan_id, ev, kind)
            except ApiError:
                raise
            except httpx.HTTPError:
                failures += 1
                if failures > retries:
                    raise
            if got:
                continue  # dropped mid-stream: resume at once after the last id
            # Nothing new on this connection: an ended plan whose stream has no end event.
            state = self._plan_state(plan_id, kind)
            if state in TERMINAL_STATES:
                return state
            stop.wait(min(0.2 * 2**failures, 3.0))
        return "stopped"

    def _final_state(self, plan_id: str, ev: SseEvent, kind: str = "plans") -> str:
        if isinstance(ev.data, dict) and ev.data.get("state") in TERMINAL_STATES:
            return str(ev.data["state"])
        if kind == "plans":
            return str(ev.data.get("state")) if isinstance(ev.data, dict) else "failed"
        for _ in range(50):  # the job store may lag the stream by a moment
            state = self._plan_state(plan_id, kind)
            if state in TERMINAL_STATES:
                return state
            time.sleep(0.1)
        return "succeeded"

    def _plan_state(self, plan_id: str, kind: str = "plans") -> str:
        """The plan's state (a mission: "succeeded" once the cloud lists nothing
        unfinished, else "running"), or "" when the API cannot say right now."""
        try:
            if kind == "missions":
                return "succeeded" if self.get_mission(plan_id).get("completed") else "running"
            return str(self.get_plan(plan_id).get("state", ""))
        except (httpx.HTTPError, ApiError):
            return ""


def _filename_from_disposition(header: str) -> str | None:
    for part in header.split(";"):
        key, _, value = part.strip().partition("=")
        if key.lower() == "filename" and value:
            return value.strip('"')
    return None
