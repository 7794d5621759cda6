"""The avatar's UV texture, baked from the frames that saw it."""
