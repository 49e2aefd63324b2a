"""The hapgs ground-station service: a FastAPI app a test director drives.

Layout (after full-stack-fastapi-template): :mod:`.main` builds the app
(:func:`create_app`), :mod:`.api.routes` holds one module per topic, :mod:`.api.deps` the
dependency aliases, :mod:`.core.config` the settings factory, :mod:`.db` the SQLite store,
:mod:`.services` the domain logic (catalogue, cards, flights, runs, audit, vehicle control).

Error tree (:mod:`.core.errors`)::

    ServiceError(Exception)            -> JSON {"error", "detail", "field"}
    ├── InvalidInput(ValueError)       422 invalid
    ├── NotFound(LookupError)          404 not_found
    ├── Unauthenticated(PermissionError) 401
    ├── Forbidden(PermissionError)     403 forbidden / self_approval
    └── Conflict                       409 wrong_state, not_approved, run_active, ...
"""

from __future__ import annotations

__all__ = ["create_app", "Settings", "get_settings"]


def __getattr__(name: str):  # lazy: importing the package must not import FastAPI
    if name == "create_app":
        from .main import create_app

        return create_app
    if name in ("Settings", "get_settings"):
        from .core import config

        return getattr(config, name)
    raise AttributeError(name)
