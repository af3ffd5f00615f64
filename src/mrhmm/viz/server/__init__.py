"""The interactive viewer's web server (Starlette on uvicorn): the page, three.js, and the generation API."""

from .app import create_app, find_three, serve

__all__ = ["create_app", "find_three", "serve"]
