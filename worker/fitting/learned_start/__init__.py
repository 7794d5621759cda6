"""The learned start of the body fit: one frame's MediaPipe evidence -> anny pose and root."""
