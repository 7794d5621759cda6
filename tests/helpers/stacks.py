"""Settings for the test stacks (API and workers as child processes)."""

from __future__ import annotations

from pathlib import Path

# Signs the webhooks of the stacks' keyless jobs.
WEBHOOK_SECRET = "whsec_test-stack-secret"


def stack_env(root: Path, name: str, redis_url: str) -> dict[str, str]:
    """Settings for one test stack: short heartbeats so a lost worker shows quickly."""
    d = root / name
    return {
        "DOPPEL_REDIS_URL": redis_url,
        "DOPPEL_STORAGE_DIR": str(d / "store"),
        "DOPPEL_SPOOL_DIR": str(d / "spool"),
        "DOPPEL_WORK_DIR": str(d / "work"),
        "DOPPEL_MAX_UPLOAD_BYTES": str(40 * 2**20),
        "DOPPEL_HEARTBEAT_S": "1",
        "DOPPEL_HEARTBEAT_TTL_S": "4",
        "DOPPEL_REAPER_S": "1",
        "DOPPEL_RETRY_INTERVALS_S": "[1, 1, 1]",
        "DOPPEL_TORCH_THREADS": "1",
        "DOPPEL_WEBHOOK_SECRET": WEBHOOK_SECRET,
        "DOPPEL_WEBHOOK_BACKOFF_S": "0.3",
        "DOPPEL_WEBHOOK_POLL_S": "0.1",
    }
