"""The ground-station REST service (FastAPI), versioned under ``/api/v1``.

Build it with :func:`gcs.api.main.create_app`; ``gcs serve`` runs it with uvicorn.
"""
