"""A learned scorer of how much each view's detection of each joint should count."""
