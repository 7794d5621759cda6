"""The FastAPI front end: uploads, job status, artifacts, health and metrics."""
