"""Scripts Blender runs (``blender -b --python <script> -- ARGS``), not imported by Doppel:
`worker.export.blender` passes their paths to Blender, whose own Python provides ``bpy``."""
