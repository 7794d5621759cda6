#!/bin/sh
# Shared by docker/*.Dockerfile: installs Doppel into the image's Python the way
# scripts/setup.sh does on a machine, in the same order.
#
#   install.sh deps        torch (pinned in pyproject.toml, from $TORCH_INDEX_URL if set),
#                          mediapipe --no-deps (its opencv-contrib would overwrite
#                          opencv-python-headless), then the rest of pyproject.toml's
#                          dependencies. Needs only pyproject.toml in the current folder, so
#                          this heavy layer stays cached while the code changes.
#   install.sh project     the project itself (its dependencies are already there).
#   install.sh anny-cache  builds anny's model cache (default and mixamo rigs) into
#                          $ANNY_CACHE_DIR and makes it readable to every user (anny writes
#                          its files with mode 0600).
set -eu

PYTHON=${PYTHON:-python}
PIP="$PYTHON -m pip install --no-cache-dir --disable-pip-version-check"
MEDIAPIPE=${MEDIAPIPE:-mediapipe==0.10.14}

# One dependency per line, as pyproject.toml lists them.
project_deps() {
    "$PYTHON" -c '
import tomllib
with open("pyproject.toml", "rb") as f:
    print("\n".join(tomllib.load(f)["project"]["dependencies"]))
'
}

case "${1:-}" in
deps)
    torch=$(project_deps | grep '^torch')
    if [ -n "${TORCH_INDEX_URL:-}" ]; then
        $PIP --index-url "$TORCH_INDEX_URL" "$torch"
    else
        $PIP "$torch"
    fi
    $PIP --no-deps "$MEDIAPIPE"
    project_deps > /tmp/requirements.txt
    $PIP -r /tmp/requirements.txt
    rm /tmp/requirements.txt
    ;;
project)
    $PIP --no-deps .
    ;;
anny-cache)
    : "${ANNY_CACHE_DIR:?set ANNY_CACHE_DIR}"
    # the default rig, and the mixamo rig the `skeleton: "mixamo"` export re-rigs onto
    "$PYTHON" -c "import anny; anny.Anny(skinning_method='lbs'); anny.Anny(rig='mixamo', skinning_method='lbs')"
    # the parts job's facial actions (worker.body.expressions): a cache of its own
    "$PYTHON" -c "import anny; anny.Anny(skinning_method='lbs', facial_actions='all')"
    chmod -R a+rX "$ANNY_CACHE_DIR"
    ;;
*)
    echo "usage: $0 deps|project|anny-cache" >&2
    exit 2
    ;;
esac
