"""``uwb-monitor --web``: the dashboard's ASGI app (Starlette) and its server (uvicorn), loopback by default.

Routes: ``/`` the page, ``/static/*`` its script, style and the vendored plotting library (uPlot, MIT, in
``static/`` with its licence: nothing is fetched from the network at run time), ``/api/fleet`` the JSON document
of `model.fleet_json` the page polls (4 Hz), ``/api/health`` a liveness probe. The telemetry side is a
`TelemetrySubscriber` on the fleet bus (every vehicle under the prefix, liveliness with history), so a vehicle
that comes, goes or comes back shows as such; the page itself retries when the server is unreachable.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any

from .model import Anchor, Tracks, fleet_json

__all__ = ["STATIC_DIR", "make_app", "serve"]

STATIC_DIR = Path(__file__).with_name("static")


def make_app(fleet: Any, tracks: Tracks, *, anchors: Iterable[Anchor] = (), title: str = "uwb-monitor",
             clock: Callable[[], float] = time.monotonic) -> Any:
    """The Starlette app over a `FleetState` and its `Tracks` (fed elsewhere)."""
    from starlette.applications import Starlette
    from starlette.responses import FileResponse, JSONResponse
    from starlette.routing import Mount, Route
    from starlette.staticfiles import StaticFiles

    anchor_list = tuple(anchors)

    async def index(_request: Any) -> Any:
        return FileResponse(STATIC_DIR / "index.html", headers={"Cache-Control": "no-store"})

    async def api_fleet(_request: Any) -> Any:
        doc = fleet_json(fleet, tracks, clock(), anchor_list)
        doc["title"] = title
        return JSONResponse(doc, headers={"Cache-Control": "no-store"})

    async def api_health(_request: Any) -> Any:
        return JSONResponse({"ok": True})

    return Starlette(routes=[Route("/", index), Route("/api/fleet", api_fleet), Route("/api/health", api_health),
                             Mount("/static", app=StaticFiles(directory=STATIC_DIR), name="static")])


def serve(session: Any, *, prefix: str, vehicles: list[str] | None, host: str, port: int,
          anchors: Iterable[Anchor] = (), title: str = "uwb-monitor", duration_s: float | None = None,
          on_ready: Callable[[str], None] | None = None, stop: Callable[[], bool] | None = None) -> None:
    """Subscribe to the fleet on ``session`` and serve the dashboard on ``host:port`` until interrupted,
    ``duration_s`` of wall time or ``stop()`` true (polled at 10 Hz); the subscriber is closed on every exit
    path."""
    import asyncio

    import uvicorn

    from ..subscriber import TelemetrySubscriber

    tracks = Tracks()
    sub = TelemetrySubscriber(session, prefix=prefix, vehicles=vehicles, on_message=tracks.on_decoded)
    app = make_app(sub.fleet, tracks, anchors=anchors, title=title)
    config = uvicorn.Config(app, host=host, port=port, log_level="warning", lifespan="off")
    server = uvicorn.Server(config)

    async def main() -> None:
        task = asyncio.create_task(server.serve())
        while not server.started:
            if task.done():
                task.result()
                raise OSError(f"cannot serve on {host}:{port} (address in use or not permitted)")
            await asyncio.sleep(0.05)
        if on_ready is not None:
            on_ready(f"http://{host}:{port}/")
        t0 = time.monotonic()
        next_status = t0
        try:
            while not task.done():
                now = time.monotonic()
                if (duration_s is not None and now - t0 >= duration_s) or (stop is not None and stop()):
                    break
                if now >= next_status:
                    await asyncio.to_thread(sub.query_status, 0.3)
                    next_status = now + 5.0
                await asyncio.sleep(0.1)
        finally:
            server.should_exit = True
            await task

    sub.start()
    try:
        asyncio.run(main())
    except SystemExit:  # uvicorn exits when it cannot bind
        raise OSError(f"cannot serve on {host}:{port} (address in use or not permitted)") from None
    finally:
        sub.close()
