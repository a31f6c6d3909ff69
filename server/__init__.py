"""The HTTP service: FastAPI app factory, routes, WebSocket streams, auth and error model."""
