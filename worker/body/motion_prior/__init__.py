"""A pose prior learned from real motion (CMU ASF/AMC retargeted to anny's bones)."""
