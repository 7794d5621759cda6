"""The `doppel` command: on top of the service, the worker and the shared core."""
