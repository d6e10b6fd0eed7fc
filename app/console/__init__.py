"""The operator console: the live service (REST API, pose stream, dashboard, 3D view, show runner,
SQLite store). `server.create_app` builds the FastAPI app over a `console.Console`."""
