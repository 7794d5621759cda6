"""Synthetic benchmark: procedural clothed anny subjects, rendered cases, and scoring."""
