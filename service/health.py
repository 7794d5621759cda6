"""Liveness, readiness and Prometheus metrics."""

from __future__ import annotations

from fastapi import APIRouter, Depends
from fastapi.responses import JSONResponse, Response
from prometheus_client import CONTENT_TYPE_LATEST, generate_latest
from prometheus_client.core import CollectorRegistry, GaugeMetricFamily, SummaryMetricFamily

from api_schemas.errors import ErrorCode, ErrorInfo, ErrorResponse
from doppel import queue as q
from service.errors import error_response
from service.keys import Principal
from service.state import AppState, app_state, principal

router = APIRouter(tags=["health"])


@router.get("/healthz", summary="The process is up")
def healthz() -> dict:
    return {"status": "ok"}


@router.get("/readyz", summary="Redis and the object store are reachable",
            responses={503: {"model": ErrorResponse, "description": "One is unreachable"}})
def readyz(st: AppState = Depends(app_state)) -> JSONResponse:
    checks = {}
    try:
        st.conn.ping()
        checks["redis"] = "ok"
    except Exception as e:
        checks["redis"] = f"error: {e}"
    try:
        st.store.ping()
        checks["storage"] = "ok"
    except Exception as e:
        checks["storage"] = f"error: {e}"
    bad = {k: v for k, v in checks.items() if v != "ok"}
    if bad:
        return error_response(ErrorInfo(code=ErrorCode.unavailable,
                                        message="; ".join(f"{k} {v}" for k, v in bad.items()),
                                        hint="check DOPPEL_REDIS_URL and the storage settings"),
                              503)
    return JSONResponse({"status": "ready", "checks": checks})


class _Collector:
    """Reads the numbers from Redis at scrape time, so every API replica reports the
    same, cluster-wide values."""

    def __init__(self, st: AppState) -> None:
        self.st = st

    def collect(self):
        jobs = GaugeMetricFamily("doppel_jobs", "Jobs by state", labels=["state"])
        for state, n in self.st.records.count_by_state().items():
            jobs.add_metric([state], n)
        yield jobs
        depth = GaugeMetricFamily("doppel_queue_depth", "Jobs waiting in the queue")
        depth.add_metric([], len(q.queue(self.st.conn, self.st.settings)))
        yield depth
        stages = SummaryMetricFamily("doppel_stage_duration_seconds",
                                     "Wall time of finished stages", labels=["stage"])
        for stage, (secs, count) in sorted(self.st.records.stage_times().items()):
            stages.add_metric([stage], count_value=count, sum_value=secs)
        yield stages


@router.get("/metrics", summary="Prometheus metrics (needs a key when keys are required)",
            response_class=Response,
            responses={200: {"content": {"text/plain": {"schema": {"type": "string"}}},
                             "description": "Counts over all keys' jobs; no ids or names"},
                       401: {"model": ErrorResponse, "description": "No valid API key"},
                       503: {"model": ErrorResponse, "description": "Redis is unreachable"}})
def metrics(st: AppState = Depends(app_state), who: Principal = Depends(principal)) -> Response:
    """Cluster-wide numbers (every key's jobs counted together, no job ids or key names),
    so they are for the operator: any valid key may read them when keys are required."""
    reg = CollectorRegistry()
    reg.register(_Collector(st))
    return Response(generate_latest(reg), media_type=CONTENT_TYPE_LATEST)
