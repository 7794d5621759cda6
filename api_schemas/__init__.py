"""Pydantic models shared by the API (`service`) and the workers (`worker`)."""
