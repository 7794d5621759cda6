"""Running Debian's Blender headless for the exports it makes (FBX).

`run_script(script, args)` runs ``blender -b --factory-startup --python-exit-code 1
--python SCRIPT -- ARGS`` with the settings' timeout and no output unless it fails (then
the tail of Blender's output is in the error). The scripts ship in
`worker.export.blender_scripts`; Blender's own Python runs them.
"""

from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

from worker.export import blender_scripts

SCRIPTS = Path(blender_scripts.__file__).resolve().parent


class BlenderUnavailable(RuntimeError):
    """No Blender executable where the settings say."""


def available(executable: str = "blender") -> bool:
    """True when the Blender executable is found."""
    return shutil.which(executable) is not None


def run_script(script: str | Path, args: list[str], executable: str = "blender",
               timeout_s: float = 300.0) -> str:
    """Run a Blender script headless; returns Blender's stdout.

    script: a name in `blender_scripts` (``"glb_to_fbx.py"``) or a path. Raises
    BlenderUnavailable when Blender is missing and RuntimeError when the script fails or
    runs past timeout_s."""
    exe = shutil.which(executable)
    if exe is None:
        raise BlenderUnavailable(f"Blender ({executable!r}) is not installed: "
                                 "apt-get install blender python3-numpy")
    path = Path(script) if Path(script).is_absolute() else SCRIPTS / script
    cmd = [exe, "-b", "--factory-startup", "--python-exit-code", "1", "--python", str(path),
           "--", *map(str, args)]
    try:
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout_s,
                              check=False, stdin=subprocess.DEVNULL)
    except subprocess.TimeoutExpired as e:
        raise RuntimeError(f"Blender ran past {timeout_s:.0f} s on {path.name}") from e
    if proc.returncode != 0:
        tail = (proc.stdout + proc.stderr).strip()[-2000:]
        raise RuntimeError(f"Blender failed on {path.name} (exit {proc.returncode}): {tail}")
    return proc.stdout


def glb_to_fbx(glb: str | Path, fbx: str | Path, fps: float, executable: str = "blender",
               timeout_s: float = 300.0) -> Path:
    """Convert our avatar .glb to FBX (texture embedded, motion baked at `fps`)."""
    run_script("glb_to_fbx.py", [str(glb), str(fbx), f"{fps:.6f}"], executable, timeout_s)
    fbx = Path(fbx)
    if not fbx.is_file() or fbx.stat().st_size == 0:
        raise RuntimeError(f"Blender wrote no FBX at {fbx}")
    return fbx
