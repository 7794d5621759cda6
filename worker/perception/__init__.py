"""Detecting the person in the frames: MediaPipe pose and mask, tracking, previews."""
