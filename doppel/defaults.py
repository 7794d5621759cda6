"""Every default of Doppel in one place, each with the reason for its value.

`doppel.settings.Settings` reads these as its defaults; environment variables
(prefix ``DOPPEL_``) override them.
"""

# --- Network -----------------------------------------------------------------
# The embedded default binds to loopback only: without API keys nothing else may listen.
HOST = "127.0.0.1"
PORT = 8000

# --- Redis and RQ ------------------------------------------------------------
# Empty means "embedded": `doppel serve` starts its own redis-server on a free port.
REDIS_URL = ""
QUEUE_NAME = "doppel"
# RQ's own default of 180 s is far too short for a reconstruction.
JOB_TIMEOUT_S = 4 * 3600
# RQ's default result_ttl of 500 s would drop the RQ job soon after it ends; our own job
# record is the source of truth, but keep RQ's for a week for debugging.
RESULT_TTL_S = 7 * 24 * 3600
FAILURE_TTL_S = 30 * 24 * 3600
# Our job records live this long after the job ends (the storage sweeper deletes the
# job's objects with it; the record is what the API lists).
RECORD_TTL_S = 90 * 24 * 3600
# Transient failures (storage or Redis hiccups) are retried this many times, after these
# waits in seconds. Bad input is never retried.
RETRY_MAX = 3
RETRY_INTERVALS_S = (5, 30, 120)
# A running job writes a liveness key every HEARTBEAT_S; the key expires after
# HEARTBEAT_TTL_S. The reaper (in every API process and worker) checks every REAPER_S, so a
# job whose worker died shows `failed` (worker_lost) at most HEARTBEAT_TTL_S + REAPER_S
# after the last beat.
HEARTBEAT_S = 2.0
HEARTBEAT_TTL_S = 10
REAPER_S = 3.0
# A worker's Redis commands (its own and its job's) retry through an outage this long
# before they fail: a Redis restart or network blip of a few seconds then only pauses the
# job. Longer outages end RQ's loop, which the worker restarts once Redis is back.
REDIS_RIDE_OUT_S = 60.0
# The API's Redis commands give up after this long (then 503): its hot routes call Redis
# from the event loop, so a stalled Redis must not hold every request for ever. Workers
# have no such limit (RQ blocks on the queue for longer on purpose).
API_SOCKET_TIMEOUT_S = 5.0
# Due retries are moved to the queue by one worker at a time, under a lock of this TTL:
# when that worker dies, another takes over scheduling within this many seconds (RQ's
# own lock lasts 61 s and is only re-tried every 10 minutes).
SCHEDULER_LOCK_TTL_S = 10

# --- Storage -----------------------------------------------------------------
# "local" (a directory) or "s3".
STORAGE_BACKEND = "local"
STORAGE_DIR = "var/store"
S3_ENDPOINT_URL = ""
# Presigned URLs name the endpoint clients can reach, which inside a cluster may differ
# from the one workers use (http://s3:8333 vs https://s3.example.com); empty: the same.
S3_PUBLIC_ENDPOINT_URL = ""
S3_BUCKET = "doppel"
S3_REGION = "us-east-1"
S3_ACCESS_KEY = ""
S3_SECRET_KEY = ""
# Presigned download URLs expire after this many seconds.
PRESIGN_TTL_S = 900
# Uploads are spooled here while they are probed, then moved to the store.
SPOOL_DIR = "var/spool"
# Workers keep a job's local working copy here while it runs.
WORK_DIR = "var/work"

# --- Retention (doppel/sweeper.py) ---------------------------------------------
# Every worker runs a sweeper; one of them sweeps the store this often (0: never).
SWEEP_S = 3600
# A finished job's inputs (footage of a person) are deleted this long after it ended:
# long enough to download the results and look at a failure, no longer.
INPUT_RETENTION_S = 30 * 24 * 3600
# All of a finished job's objects and its record go this long after it ended: as long as
# the record lives (RECORD_TTL_S), so no object outlives the job the API shows.
ARTIFACT_RETENTION_S = 90 * 24 * 3600
# Objects under a job prefix with no record are deleted once their newest is this old.
# The API stores a job's files just before it writes the record, and a large multi-file
# upload to S3 takes minutes: a day leaves room for that and for clock skew.
ORPHAN_GRACE_S = 24 * 3600

# --- Limits ------------------------------------------------------------------
# One upload (all files of one job together).
MAX_UPLOAD_BYTES = 2 * 1024**3
# Per API key: jobs queued or running at once, and input bytes stored over all its jobs.
MAX_JOBS_IN_FLIGHT = 8
MAX_STORED_UPLOAD_BYTES = 20 * 1024**3
MAX_FILES_PER_JOB = 64
# Idempotency keys are remembered this long.
IDEMPOTENCY_TTL_S = 24 * 3600
# Clients are told to poll again after this many seconds (202, and 503 while Redis or
# the object store is unreachable).
RETRY_AFTER_S = 2

# --- Hardening: access and archives -------------------------------------------
# Keys are required for the life of the API process once any key exists at start-up or
# appears later; True requires them from start-up even when none exists yet (a keyring
# that is restored after the start), so an empty keyring can never open the API.
REQUIRE_KEYS = False
# Zip uploads (frames, multi-view captures) are checked by their declared sizes before a
# byte is inflated, and every read is bounded by them. A 2 GiB upload of video or
# PNG/JPEG frames (which do not deflate) stays well under 4 GiB inflated; a 1 MB zip
# declaring 1 GiB of zeros is refused at once.
ZIP_MAX_TOTAL_BYTES = 4 * 1024**3
# 8 cameras x 3000 frames is 24000 members; 50000 leaves room, and bounds the central
# directory a probe walks.
ZIP_MAX_MEMBERS = 50_000
# A frame member is read whole into memory to decode it: an 8K PNG is under 64 MiB.
ZIP_MAX_IMAGE_BYTES = 64 * 1024**2

# --- Video ingest ------------------------------------------------------------
# Videos shorter than this are refused: too little to fit a body over time.
MIN_VIDEO_S = 1.0
# Photos around a person (a zip of stills, or several images) are refused when fewer than
# this: 6 views 60 degrees apart still show every side once.
MIN_STILLS = 6
# At most this many frames are sampled from a video for perception.
MAX_FRAMES = 120
# Frames are scaled so their longer side is at most this, for perception and fitting.
MAX_FRAME_SIDE = 1280
# A multi-view job's frames (every view's images, copies and masks: about 8 bytes a pixel)
# are kept under this many MiB; beyond it each view is sampled more sparsely, with a warning.
MULTIVIEW_FRAMES_MIB = 6144
# Re-aiming a multi-view capture's fit cameras from its own detections
# (`worker.multiview.refinement`) makes the real Pose2Sim capture's views agree (leave-one-
# camera-out keypoint disagreement 25.5 -> 16.9 px at 1088x1920), but its silhouettes do not
# follow (held-out IoU 0.581 -> 0.568, 6 frames): the shifts are reported, not applied.
MULTIVIEW_REAIM_CAMERAS = False
# A photo (image job) whose shorter side is under this many pixels is refused: the person
# in it is too small for MediaPipe's landmarks and mask to shape a body.
MIN_IMAGE_SIDE = 256
# A frame whose variance of the Laplacian (on the 512 px downscale) is under this is blurred.
BLUR_THRESHOLD = 12.0
# A person is "found" in a frame if at least this share of the 33 landmarks is visible.
MIN_VISIBLE_LANDMARKS = 0.5
# The job fails when the person is found in fewer than this share of the sampled frames.
MIN_DETECTION_RATE = 0.3

# --- Compute -----------------------------------------------------------------
# "auto" uses CUDA when present, CPU otherwise.
DEVICE = "auto"
# Torch threads per job. 0 means all cores: on a quiet 2-core box the 720p loop's body
# fit took 12.6 s wall on two, 20.0 on one. On a machine shared with other work set 1: with
# a busy process on the other core the GIF's body fit took 214.8 s wall on two threads,
# 40.0 on one (session 10, README "Speed").
TORCH_THREADS = 0
# Worker processes for the monocular clothing stages' and texture's per-frame work (fits,
# matches, IoUs, views; `worker/parallel.py`). 0 means one per idle core (the cores less
# the load average). 1 (in this process) is the default: on the quiet 2-core box the real
# GIF's job took 29.6 s wall with 1 and 41.5 s with 2 (its refinement 4.2 vs 12.3 s: each
# process's numpy and torch threads then contend for the same two cores); on a loaded
# box extra processes only cost CPU time.
STAGE_WORKERS = 1

# --- Export formats ----------------------------------------------------------
# Blender (Debian's `blender`, run headless) converts the .glb to FBX; found on PATH.
BLENDER = "blender"
# One Blender run (start ~3 s, a 104-bone avatar's import and FBX export ~10 s on the
# shared 2-core box) is stopped after this many seconds: ten times what it takes.
BLENDER_TIMEOUT_S = 300.0

# --- Output ------------------------------------------------------------------
# "info" keeps the command's output to Doppel's own lines; "debug" lets the native logs of
# MediaPipe, absl and TF Lite and protobuf's warnings through (they say nothing to a user).
LOG_LEVEL = "info"

# --- Webhooks ----------------------------------------------------------------
# No server-wide secret by default: a job that asks for a webhook needs a key of the
# keyring (whose own secret signs it) or an operator-chosen DOPPEL_WEBHOOK_SECRET.
WEBHOOK_SECRET = ""
# 5 tries 2, 4, 8, 16 s apart ride out a receiver's restart of about half a minute.
WEBHOOK_ATTEMPTS = 5
WEBHOOK_BACKOFF_S = 2.0
# Receivers should answer at once and do their work later; 10 s is generous.
WEBHOOK_TIMEOUT_S = 10.0
# A due delivery waits at most this long for a sender to see it.
WEBHOOK_POLL_S = 0.5
