"""The RQ worker and the reconstruction stages it runs."""
