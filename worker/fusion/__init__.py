"""Putting the part close-ups of a parts job together (seed 004's part-aware fusion): the
geometry (`geometry`) and the texture (`texture`)."""
