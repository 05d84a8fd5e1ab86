"""The web dashboard of ``uwb-monitor --web``: `model` (what is shown, pure), `server` (Starlette + uvicorn),
``static/`` (the page, its script and the vendored uPlot plotting library with its licence)."""
