"""Exporters: the avatar as glTF binaries (`gltf`), previews (`preview`) and a check of the
files with the Khronos glTF validator (`validate`)."""
