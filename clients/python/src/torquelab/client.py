"""The HTTP client: every method is one or a few calls of the service's API
(``/openapi.json`` documents them); nothing of the service's logic is copied."""

from __future__ import annotations

import json
import sys
import time
from contextlib import closing
from dataclasses import dataclass, field
from typing import Any, Generator, Mapping, Optional, Union

import httpx

from . import frames as _frames
from .errors import TorqueLabError, Unavailable, from_response
from .frames import Frames, Table

PARQUET = "application/vnd.apache.parquet"
FINAL_STATES = ("completed", "failed", "cancelled")
#: Seconds between two attempts to reach the service again while :meth:`Client.wait` follows a job.
RECONNECT_S = 0.5
# The most runs the service returns in one page of a job's table.
PAGE = 10_000


@dataclass(frozen=True)
class Preset:
    """A named, ready-to-run spec (``spec`` is filled by :meth:`Client.preset`)."""

    name: str
    description: str


@dataclass
class Result:
    """One run's result.

    ``status`` is "completed", "diverged", "cancelled" or "timed_out"
    (``message`` says why); ``series`` is the recorded series (``t``, then
    ``NAME_J`` per joint from 1) and ``metrics`` one row per joint, as
    DataFrames or dicts of lists; ``raw`` is the service's JSON.
    """

    status: str
    message: str
    series: Table
    metrics: Table
    raw: dict[str, Any] = field(repr=False)

    @property
    def completed(self) -> bool:
        """True when the run reached its end time."""
        return self.status == "completed"


@dataclass
class Job:
    """A submitted job: ``state`` is "queued", "running", "completed", "failed" or "cancelled"."""

    id: str
    kind: str
    state: str
    done: int
    total: int
    estimated_cpu_s: Optional[float]
    used_cpu_s: float
    raw: dict[str, Any] = field(repr=False)

    @property
    def finished(self) -> bool:
        """True once the job is in a final state."""
        return self.state in FINAL_STATES

    @classmethod
    def _of(cls, brief: Mapping[str, Any]) -> "Job":
        progress = brief["progress"]
        return cls(
            id=brief["id"],
            kind=brief["kind"],
            state=progress["state"],
            done=progress["done"],
            total=progress["total"],
            estimated_cpu_s=brief.get("estimated_cpu_s"),
            used_cpu_s=brief.get("used_cpu_s", 0.0),
            raw=dict(brief),
        )


JobRef = Union[Job, str]
Spec = Union[Mapping[str, Any], str]


def _id(job: JobRef) -> str:
    return job.id if isinstance(job, Job) else str(job)


def study_dataset(results_url: str, job: JobRef, filesystem: Any = None) -> Any:
    """A study's table read straight from its results store, as a ``pyarrow.dataset``
    over the job's objects (one Parquet file a shard, the columns of :meth:`Client.runs`).

    ``results_url`` is the service's ``--results-url`` (``s3://BUCKET/PREFIX``,
    ``file:///DIR``; the default store is ``file://DATA_DIR/results``). For S3 the
    ``AWS_*`` environment variables configure pyarrow as they configure the service;
    pass ``filesystem`` (a ``pyarrow.fs.FileSystem``) to set it up otherwise.
    """
    import pyarrow.dataset as ds
    import pyarrow.fs as fs

    found, root = fs.FileSystem.from_uri(results_url)
    path = f"{root.rstrip('/')}/jobs/{_id(job)}"
    return ds.dataset(path, format="parquet", filesystem=filesystem or found)


def series_dataset(results_url: str, job: JobRef, filesystem: Any = None) -> Any:
    """A study's kept series (the runs its ``keep_series`` names, and each shard's worst) read
    straight from its results store, as a ``pyarrow.dataset`` in the long format of
    :meth:`Client.series` (one Parquet file a shard, under ``series/{job}``). Settings as
    :func:`study_dataset`.
    """
    import pyarrow.dataset as ds
    import pyarrow.fs as fs

    found, root = fs.FileSystem.from_uri(results_url)
    path = f"{root.rstrip('/')}/series/{_id(job)}"
    return ds.dataset(path, format="parquet", filesystem=filesystem or found)


class Client:
    """A torquelab service at ``url``.

    ``token``: a bearer token, when the service asks for one. ``frames``:
    "auto" (pandas with pyarrow, else polars, else dicts), "pandas", "polars"
    or "dict". ``timeout``: seconds per request. ``verify``: TLS verification
    (True, False or a CA bundle's path). Use it as a context manager, or call
    :meth:`close`.
    """

    def __init__(
        self,
        url: str,
        token: Optional[str] = None,
        *,
        frames: Frames = "auto",
        timeout: float = 120.0,
        verify: Union[bool, str] = True,
    ) -> None:
        headers = {"user-agent": "torquelab-python/0.1.0"}
        if token:
            headers["authorization"] = f"Bearer {token}"
        self.flavour = _frames.resolve(frames)
        self._http = httpx.Client(base_url=url.rstrip("/"), headers=headers, timeout=timeout, verify=verify)

    def __enter__(self) -> "Client":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        """Closes the connections."""
        self._http.close()

    # -- the catalogue -------------------------------------------------------

    def presets(self) -> list[Preset]:
        """The named presets (``GET /v1/presets``)."""
        return [Preset(p["name"], p["description"]) for p in self._json("GET", "/v1/presets")]

    def preset(self, name: str) -> dict[str, Any]:
        """A preset's spec, ready to change and :meth:`run` (``GET /v1/presets/{name}``)."""
        return self._json("GET", f"/v1/presets/{name}")["spec"]

    def models(self) -> list[dict[str, Any]]:
        """The library's robot models, with their arm specs (``GET /v1/models``)."""
        return self._json("GET", "/v1/models")

    def model(self, name: str) -> dict[str, Any]:
        """One library model (``GET /v1/models/{name}``)."""
        return self._json("GET", f"/v1/models/{name}")

    # -- one run now ---------------------------------------------------------

    def run(self, spec: Spec) -> Result:
        """Runs one simulation now (``POST /v1/simulations``): a spec as a dict,
        or a preset's name. A refused spec raises
        :class:`~torquelab.errors.InvalidRequest` naming every wrong field."""
        body = self.preset(spec) if isinstance(spec, str) else spec
        return self._result(self._json("POST", "/v1/simulations", body))

    # -- jobs ----------------------------------------------------------------

    def submit(self, job: Mapping[str, Any], *, idempotency_key: Optional[str] = None) -> Job:
        """Submits a batch, sweep, Monte Carlo, tune or league (``POST /v1/jobs``)."""
        headers = {"idempotency-key": idempotency_key} if idempotency_key else None
        return Job._of(self._json("POST", "/v1/jobs", job, headers=headers))

    def job(self, job: JobRef) -> Job:
        """The job's state now (``GET /v1/jobs/{id}``)."""
        view = self._json("GET", f"/v1/jobs/{_id(job)}", params={"limit": 0})
        return Job._of(view)

    def view(self, job: JobRef) -> dict[str, Any]:
        """The job's whole view as JSON: state, summary, and a tune's or a league's report."""
        return self._json("GET", f"/v1/jobs/{_id(job)}")

    def wait(self, job: JobRef, *, progress: bool = True, timeout: Optional[float] = None) -> Job:
        """Follows the job's events until it ends and returns it (its ``state``
        says how it ended). ``progress``: a progress bar (tqdm, in terminals and
        notebooks, when installed; else a line on a terminal's stderr).
        ``timeout``: seconds before :class:`TimeoutError`. A stream cut by a
        restart of the service (or a proxy) is followed again once the service
        answers: while it does not (no connection, 503), ``wait`` asks again
        every ``RECONNECT_S`` seconds until the job ends or the deadline."""
        deadline = None if timeout is None else time.monotonic() + timeout
        current = job if isinstance(job, Job) else self.job(job)
        with _Bar(current.total, progress, f"job {current.id[:8]}") as bar:
            bar.update(current.done)
            while not current.finished:
                try:
                    with closing(self._events(current.id, deadline)) as events:
                        for event, data in events:
                            bar.update(data["done"])
                            if event in FINAL_STATES:
                                break
                    # The stream ended (a final event, or the service went away): ask.
                    current = self.job(current.id)
                except (httpx.TransportError, Unavailable):
                    # Restarting, or draining before a restart: the job is still there.
                    if deadline is not None and time.monotonic() > deadline:
                        raise TimeoutError(f"job {current.id}: the service did not answer for {timeout} s") from None
                    time.sleep(RECONNECT_S)
                    continue
                bar.update(current.done)
                if not current.finished and deadline is not None and time.monotonic() > deadline:
                    raise TimeoutError(f"job {current.id} still {current.state} after {timeout} s")
        return current

    def cancel(self, job: JobRef) -> Job:
        """Cancels the job (``DELETE /v1/jobs/{id}``)."""
        return Job._of(self._json("DELETE", f"/v1/jobs/{_id(job)}"))

    def runs(self, job: JobRef) -> Table:
        """The job's run table, one row per run and joint: ``run``, ``name``, a
        column per parameter pointer, ``state``, ``message``, ``joint`` (from 1)
        and a column per metric. Read as one Parquet file into pandas or polars
        (a study's whole table is streamed from its shards), or page by page as
        JSON into dicts."""
        total = self.job(job).total
        if self.flavour != "dict":
            data = self._bytes(f"/v1/jobs/{_id(job)}", PARQUET, {"limit": max(total, 1)})
            return _frames.from_parquet(data, self.flavour)
        tables = []
        for offset in range(0, max(total, 1), PAGE):
            view = self._json("GET", f"/v1/jobs/{_id(job)}", params={"offset": offset, "limit": PAGE})
            tables.append(_frames.run_rows(view["runs"]))
        return tables[0] if len(tables) == 1 else _frames.concat(tables, "dict")

    def result(self, job: JobRef, index: int) -> Result:
        """One run's result (``GET /v1/jobs/{id}/runs/{index}``)."""
        return self._result(self._json("GET", f"/v1/jobs/{_id(job)}/runs/{index}"))

    def series(self, job: JobRef) -> Table:
        """Every finished run's recorded series in long format: ``run``,
        ``series``, ``index`` (the joint from 1; null for scalar series), ``t``
        and ``value``; for a study, the runs it keeps series for
        (``summary.kept_series``). One Parquet file (``GET /v1/jobs/{id}/series``) into
        pandas or polars; run by run from JSON into dicts (for a study: its worst, sampled
        and named runs, each computed again by the server)."""
        if self.flavour != "dict":
            return _frames.from_parquet(self._bytes(f"/v1/jobs/{_id(job)}/series", PARQUET), self.flavour)
        view = self.view(job)
        tables = []
        kept = view["summary"].get("kept_series")
        if kept is not None:
            runs = sorted({w["run"] for w in kept["worst"]} | set(kept["sampled"]) | set(kept["named"]))
            for index in runs:
                run = self._json("GET", f"/v1/jobs/{_id(job)}/runs/{index}")
                tables.append(_frames.long_series(index, run["series"]))
            return _frames.concat(tables, "dict") if tables else _frames.long_series(0, {})
        for offset in range(0, view["progress"]["total"], PAGE):
            page = self._json("GET", f"/v1/jobs/{_id(job)}", params={"offset": offset, "limit": PAGE})
            for row in page["runs"]:
                if row["state"] in ("completed", "diverged"):
                    run = self._json("GET", f"/v1/jobs/{_id(job)}/runs/{row['index']}")
                    tables.append(_frames.long_series(row["index"], run["series"]))
        return _frames.concat(tables, "dict") if tables else _frames.long_series(0, {})

    def best(self, job: JobRef) -> dict[str, Any]:
        """A tune's best spec so far, ready to :meth:`run` (``GET /v1/jobs/{id}/best``)."""
        return self._json("GET", f"/v1/jobs/{_id(job)}/best")

    # -- the wire ------------------------------------------------------------

    def _result(self, raw: dict[str, Any]) -> Result:
        return Result(
            status=raw["status"],
            message=raw["message"],
            series=_frames.from_columns(_frames.series_columns(raw["series"]), self.flavour),
            metrics=_frames.from_columns(_frames.metrics_columns(raw["metrics"]), self.flavour),
            raw=raw,
        )

    def _send(self, method: str, path: str, **kwargs: Any) -> httpx.Response:
        response = self._http.request(method, path, **kwargs)
        if response.is_success:
            return response
        try:
            body: Any = response.json()
        except ValueError:
            body = response.text
        raise from_response(response.status_code, body, response.headers)

    def _json(
        self,
        method: str,
        path: str,
        body: Any = None,
        *,
        params: Optional[Mapping[str, Any]] = None,
        headers: Optional[Mapping[str, str]] = None,
    ) -> Any:
        content = None if body is None else json.dumps(body)
        all_headers = {"accept": "application/json", **(headers or {})}
        if content is not None:
            all_headers["content-type"] = "application/json"
        return self._send(method, path, content=content, params=params, headers=all_headers).json()

    def _bytes(self, path: str, media: str, params: Optional[Mapping[str, Any]] = None) -> bytes:
        return self._send("GET", path, params=params, headers={"accept": media}).content

    def _events(self, id: str, deadline: Optional[float]) -> Generator[tuple[str, dict[str, Any]], None, None]:
        """(event, data) of the job's Server-Sent Events until the stream closes. With a
        ``deadline``, a stream silent past it raises ``httpx.ReadTimeout`` (a run can take longer
        than the deadline between two events)."""
        timeout: Any = httpx.USE_CLIENT_DEFAULT
        if deadline is not None:
            timeout = httpx.Timeout(self._http.timeout.connect, read=max(0.01, deadline - time.monotonic()))
        headers = {"accept": "text/event-stream"}
        with self._http.stream("GET", f"/v1/jobs/{id}/events", headers=headers, timeout=timeout) as s:
            if not s.is_success:
                s.read()
                raise from_response(s.status_code, _json_or_text(s), s.headers)
            event, data = "message", []
            for line in s.iter_lines():
                if deadline is not None and time.monotonic() > deadline:
                    return
                if line == "":
                    if data:
                        yield event, json.loads("\n".join(data))
                    event, data = "message", []
                elif line.startswith("event:"):
                    event = line[6:].strip()
                elif line.startswith("data:"):
                    data.append(line[5:].lstrip())


def _json_or_text(response: httpx.Response) -> Any:
    try:
        return response.json()
    except ValueError:
        return response.text


class _Bar:
    """tqdm's automatic bar (terminal or notebook) when installed and wanted;
    else a line on stderr when it is a terminal; else nothing."""

    def __init__(self, total: int, wanted: bool, label: str) -> None:
        self.total, self.label, self.done = total, label, 0
        self.tqdm: Any = None
        self.text = False
        if not wanted:
            return
        try:
            from tqdm.auto import tqdm

            self.tqdm = tqdm(total=total, desc=label, unit="run")
        except ImportError:
            self.text = sys.stderr.isatty()

    def update(self, done: int) -> None:
        if done <= self.done:
            return
        if self.tqdm is not None:
            self.tqdm.update(done - self.done)
        elif self.text:
            print(f"\r{self.label}: {done}/{self.total} runs", end="", file=sys.stderr, flush=True)
        self.done = done

    def __enter__(self) -> "_Bar":
        return self

    def __exit__(self, *exc: object) -> None:
        if self.tqdm is not None:
            self.tqdm.close()
        elif self.text:
            print(file=sys.stderr)



