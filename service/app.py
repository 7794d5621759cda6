"""The FastAPI application."""

from __future__ import annotations

from contextlib import asynccontextmanager

from fastapi import FastAPI

from doppel import __version__
from doppel import queue as q
from doppel.reaper import Reaper
from doppel.settings import Settings, get_settings
from doppel.storage import open_store
from doppel.webhooks import Sender
from service import errors, health, jobs, web
from service.keys import KeyRing
from service.state import AppState


def create_app(settings: Settings | None = None) -> FastAPI:
    """The API for `settings` (default: from the environment). Needs a reachable Redis."""
    settings = settings or get_settings()

    @asynccontextmanager
    async def lifespan(app: FastAPI):
        conn = q.connect(settings)
        recs = q.records(conn, settings)
        settings.spool_dir.mkdir(parents=True, exist_ok=True)
        app.state.doppel = AppState(settings, conn, recs, open_store(settings),
                                    KeyRing(conn, settings, decide=True))
        reaper = Reaper(recs, settings.reaper_s, grace_s=settings.heartbeat_ttl_s)
        reaper.start()
        sender = Sender(recs, settings)
        sender.start()
        try:
            yield
        finally:
            sender.stop()
            reaper.stop()
            conn.close()

    app = FastAPI(
        title="Doppel",
        version=__version__,
        summary="Footage of people in, rigged and textured glTF avatars out.",
        lifespan=lifespan,
    )
    errors.install(app)
    app.include_router(health.router)
    app.include_router(jobs.router)
    web.install(app)
    return app
