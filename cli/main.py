"""The `doppel` command: serve, worker, demo, run, keys, bench."""

from __future__ import annotations

import argparse
import json
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from doppel.settings import Settings, get_settings


def default_clip() -> Path | None:
    """The real self-rotation clip in ../shared when present."""
    from doppel.footage import SELF_ROTATION, find_real

    return find_real(SELF_ROTATION)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="doppel", description=__doc__)
    p.add_argument("--verbose", action="store_true",
                   help="also show the logs of MediaPipe, absl, TF Lite and protobuf (as "
                        "DOPPEL_LOG_LEVEL=debug)")
    sub = p.add_subparsers(dest="command", required=True)

    s = sub.add_parser("serve", help="run the API (embedded Redis and worker when no "
                                     "DOPPEL_REDIS_URL is set)")
    s.add_argument("--host", help="bind address (default DOPPEL_HOST, 127.0.0.1)")
    s.add_argument("--port", type=int, help="port (default DOPPEL_PORT, 8000)")
    s.add_argument("--workers", type=int, default=1, help="embedded workers to start")
    s.add_argument("--api-workers", type=int, default=1,
                   help="API processes (uvicorn workers) sharing the port")
    s.add_argument("--no-embedded-worker", action="store_true",
                   help="start no worker (workers run elsewhere)")
    s.add_argument("--quiet", action="store_true",
                   help="no access log; embedded workers log to var/worker-N.log")

    w = sub.add_parser("worker", help="run an RQ worker for the Doppel queue")
    w.add_argument("--name", help="worker name (default host.pid.random)")
    w.add_argument("--burst", action="store_true", help="exit when the queue is empty")

    d = sub.add_parser("demo", help="run the main job end to end through the real API, queue "
                                    "and worker on embedded defaults")
    d.add_argument("file", nargs="?", help="your clip (default: the real footage in "
                                           "../shared, else a clip Doppel renders)")
    d.add_argument("--out", default="out/demo", help="where the artifacts go")
    d.add_argument("--kind", default="monocular")
    d.add_argument("--options", default="{}", help="per-kind options as JSON")

    r = sub.add_parser("run", help="run one job in this process, without a server")
    r.add_argument("files", nargs="+", help="input files")
    r.add_argument("--kind", default="monocular", help="job kind")
    r.add_argument("--options", default="{}", help="per-kind options as JSON")
    r.add_argument("--out", required=True, help="directory for the artifacts")

    u = sub.add_parser("submit", help="run one job on a Doppel server over its API: upload, "
                                      "follow, download (exit 0 succeeded, 1 failed, "
                                      "3 cancelled, 4 refused, 5 unreachable)")
    u.add_argument("files", nargs="+", type=Path, help="input files")
    u.add_argument("--server", required=True, help="the server's URL, e.g. "
                                                    "http://127.0.0.1:8000")
    u.add_argument("--key", help="API key (when the server needs one)")
    u.add_argument("--kind", default="monocular", help="job kind")
    u.add_argument("--options", default="{}", help="per-kind options as JSON")
    u.add_argument("--out", required=True, type=Path, help="directory for the artifacts")

    k = sub.add_parser("keys", help="manage API keys (stored hashed in Redis)")
    ks = k.add_subparsers(dest="keys_command", required=True)
    kc = ks.add_parser("create", help="make a key; prints the token once")
    kc.add_argument("--name", required=True)
    kc.add_argument("--max-jobs-in-flight", type=int)
    kc.add_argument("--max-stored-upload-bytes", type=int)
    kh = ks.add_parser("hash", help="print a token's digest for DOPPEL_API_KEY_HASHES")
    kh.add_argument("token")
    ks.add_parser("list", help="list keys (names and digest prefixes)")
    kr = ks.add_parser("revoke", help="remove a key")
    kr.add_argument("name")

    b = sub.add_parser("bench", help="synthetic ground-truth benchmark")
    bs = b.add_subparsers(dest="bench_command", required=True)
    bg = bs.add_parser("generate", help="render the synthetic cases")
    bg.add_argument("--out", default="var/bench")
    bg.add_argument("--preset", choices=["small", "full"], default="full")
    bg.add_argument("--seed", type=int, default=0)
    br = bs.add_parser("run", help="run every case through the pipeline and score it")
    br.add_argument("--cases", default="var/bench")
    br.add_argument("--out", default="var/bench-results")
    br.add_argument("--solvers", default="learned,classical",
                    help="body-fit solvers each monocular case and real clip runs with, "
                         "comma separated (rows side by side)")
    br.add_argument("--variants", default="full,no_refinement,naked",
                    help="monocular variants, comma separated")
    br.add_argument("--no-real", action="store_true", help="skip the real clips")
    bt = bs.add_parser("speed", help="time the monocular job stage by stage on real clips")
    bt.add_argument("files", nargs="*", type=Path,
                    help="clips to time (default: the real clips beside the checkout and a "
                         "10 s 720p clip looped from the self-rotation one)")
    bt.add_argument("--out", default="var/bench-speed", type=Path)
    bt.add_argument("--options", default="{}", help="monocular options as JSON")
    bl = bs.add_parser("load", help="the status and list routes under a steady request rate; "
                                    "prints a Markdown table")
    bl.add_argument("--url", help="a running API on loopback (default: start a private one "
                                  "with its own Redis, key and job)")
    bl.add_argument("--key", help="API key for --url")
    bl.add_argument("--job", help="job id for the status route with --url")
    bl.add_argument("--rate", type=float, default=200, help="requests per second asked")
    bl.add_argument("--clients", type=int, default=20, help="concurrent connections")
    bl.add_argument("--duration", type=float, default=10, help="seconds per route")
    bl.add_argument("--max-requests", type=int, default=5000, help="per route")
    bl.add_argument("--api-workers", type=int, default=1,
                    help="API processes of the private API")
    bl.add_argument("--routes", default="status,list", help="comma separated: status, list")
    return p


# The commands that load MediaPipe (or start processes that do): their output is filtered.
QUIET_COMMANDS = ("serve", "worker", "demo", "run", "submit", "bench")


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    settings = get_settings()
    if args.verbose:
        os.environ["DOPPEL_LOG_LEVEL"] = "debug"  # for the children too
    if args.command in QUIET_COMMANDS:
        from cli.quiet import quiet

        quiet("debug" if args.verbose else settings.log_level)
    from pydantic import ValidationError

    try:
        return {
            "serve": cmd_serve, "worker": cmd_worker, "demo": cmd_demo, "run": cmd_run,
            "submit": cmd_submit, "keys": cmd_keys, "bench": cmd_bench,
        }[args.command](args, settings) or 0
    except ValidationError as e:  # --options that are not valid: each option and why
        from api_schemas.jobs import option_path

        kind = getattr(args, "kind", None)
        print("doppel: invalid --options: " + "; ".join(
            ".".join(str(p) for p in option_path(err["loc"], kind)) + f": {err['msg']}"
            for err in e.errors()), file=sys.stderr)
        return 2
    except json.JSONDecodeError as e:
        print(f"doppel: invalid --options: not JSON: {e}", file=sys.stderr)
        return 2


def cmd_serve(args: argparse.Namespace, settings: Settings) -> int:
    import uvicorn

    from doppel.redis_server import EmbeddedRedis
    from service.keys import is_loopback

    host = args.host or settings.host
    port = args.port or settings.port
    embedded = None
    env = dict(os.environ)
    if not settings.redis_url:
        embedded = EmbeddedRedis(data_dir=Path("var/redis")).start()
        env["DOPPEL_REDIS_URL"] = embedded.url
        print(f"doppel: embedded Redis at {embedded.url}", file=sys.stderr)
    settings = Settings(**(settings.model_dump() | {"redis_url": env["DOPPEL_REDIS_URL"]
                                                    if embedded else settings.redis_url}))
    from doppel import queue as q

    conn = q.connect(settings)
    if not wait_for_redis(conn, settings.redis_url, 60):
        if embedded:
            embedded.stop()
        return 2
    if not is_loopback(host):
        from service.keys import KeyRing

        if not KeyRing(conn, settings, decide=True).required:
            print("doppel: refusing to listen on a non-loopback address without API keys; "
                  "create one with `doppel keys create --name NAME` or set "
                  "DOPPEL_API_KEY_HASHES", file=sys.stderr)
            if embedded:
                embedded.stop()
            return 2
    workers: list[subprocess.Popen] = []
    if embedded is not None and not args.no_embedded_worker:
        for n in range(args.workers):
            out = None
            if args.quiet:
                Path("var").mkdir(exist_ok=True)
                out = open(f"var/worker-{n}.log", "ab")  # kept open for the child
            workers.append(subprocess.Popen([sys.executable, "-m", "cli", "worker"], env=env,
                                            start_new_session=True, stdout=out,
                                            stderr=subprocess.STDOUT if out else None))
    os.environ["DOPPEL_REDIS_URL"] = settings.redis_url
    from service.app import create_app

    # uvicorn re-raises SIGTERM/SIGINT once it has shut down; with a Python handler in place
    # that becomes SystemExit here, so the embedded worker and Redis below are stopped too.
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(0))
    # several API processes need the app by name: each builds it from the environment
    app = create_app(settings) if args.api_workers <= 1 else "service.app:create_app"
    try:
        uvicorn.run(app, host=host, port=port, factory=args.api_workers > 1,
                    workers=args.api_workers if args.api_workers > 1 else None,
                    log_level="warning" if args.quiet else "info", access_log=not args.quiet)
    finally:
        for w in workers:
            stop_group(w)
        if embedded:
            embedded.stop()
    return 0


def wait_for_redis(conn, url: str, timeout_s: float) -> bool:
    """Wait for Redis to answer (it may start after us in a cluster); False on time-out."""
    import redis

    deadline = time.monotonic() + timeout_s
    said = False
    while True:
        try:
            conn.ping()
            return True
        except redis.RedisError as e:
            if time.monotonic() > deadline:
                print(f"doppel: Redis at {url} is unreachable: {e}", file=sys.stderr)
                return False
            if not said:
                print(f"doppel: waiting for Redis at {url} ...", file=sys.stderr)
                said = True
            time.sleep(1)


def stop_group(proc: subprocess.Popen, timeout_s: float = 20.0) -> None:
    """SIGTERM a child started in its own session and everything in its process group
    (an RQ worker forks a scheduler), then SIGKILL what is left after `timeout_s`."""
    try:
        os.killpg(proc.pid, signal.SIGTERM)
    except ProcessLookupError:
        return
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        proc.poll()
        try:
            os.killpg(proc.pid, 0)
        except ProcessLookupError:
            return
        time.sleep(0.1)
    try:
        os.killpg(proc.pid, signal.SIGKILL)
    except ProcessLookupError:
        pass


def cmd_worker(args: argparse.Namespace, settings: Settings) -> int:
    from worker.main import work

    work(settings, name=args.name, burst=args.burst)
    return 0


def resolve_input(file: str | None) -> Path:
    if file:
        return Path(file)
    clip = default_clip()
    if clip is not None:
        return clip
    from worker.bench.generate import render_demo_clip

    out = Path(tempfile.mkdtemp(prefix="doppel-clip-")) / "self_rotation.mp4"
    print(f"doppel: no real footage found; rendering a synthetic clip to {out}",
          file=sys.stderr)
    return render_demo_clip(out)


def cmd_demo(args: argparse.Namespace, settings: Settings) -> int:
    from cli.ready import wait_ready
    from cli.remote import EXIT, submit
    from doppel.redis_server import free_port

    clip = resolve_input(args.file)
    out = Path(args.out)
    options = json.loads(args.options) | {"kind": args.kind}
    port = free_port()
    env = {k: v for k, v in os.environ.items() if k != "DOPPEL_REDIS_URL"}
    env |= {"DOPPEL_HOST": "127.0.0.1", "DOPPEL_STORAGE_BACKEND": "local"}
    server = subprocess.Popen([sys.executable, "-m", "cli", "serve", "--port", str(port),
                               "--quiet"], env=env)
    base = f"http://127.0.0.1:{port}"
    t0 = time.monotonic()
    try:
        if not wait_ready(base, server, 120, every_s=0.3):
            print("doppel: the server did not come up", file=sys.stderr)
            return 1
        code, job = submit(base, [clip], options, out)
    finally:
        server.terminate()
        try:
            server.wait(20)
        except subprocess.TimeoutExpired:
            server.kill()
    if code != EXIT["succeeded"]:
        return code
    print(f"doppel: job {job['id']} succeeded in {time.monotonic() - t0:.1f} s; "
          f"artifacts in {out.resolve()}:")
    for p in sorted(out.iterdir()):
        print(f"  {p.name:<20} {p.stat().st_size:>10} bytes")
    return 0


def cmd_submit(args: argparse.Namespace, settings: Settings) -> int:
    from cli.remote import EXIT, submit

    options = json.loads(args.options)
    if not isinstance(options, dict):
        print("doppel: --options must be a JSON object", file=sys.stderr)
        return 2
    missing = [str(f) for f in args.files if not f.is_file()]
    if missing:
        print(f"doppel: no such file: {', '.join(missing)}", file=sys.stderr)
        return 2
    code, job = submit(args.server, args.files, options | {"kind": args.kind}, args.out,
                       key=args.key)
    if code == EXIT["succeeded"]:
        print(f"doppel: job {job['id']} succeeded; artifacts in {args.out.resolve()}:")
        for p in sorted(args.out.iterdir()):
            print(f"  {p.name:<20} {p.stat().st_size:>10} bytes")
    return code


def cmd_run(args: argparse.Namespace, settings: Settings) -> int:
    from api_schemas.errors import DoppelError
    from api_schemas.jobs import JOB_OPTIONS
    from api_schemas.kinds import AVAILABLE_KINDS
    from cli.console import ConsoleReporter
    from worker.context import JobContext
    from worker.pipeline import run_pipeline

    opts = json.loads(args.options) | {"kind": args.kind}
    options = JOB_OPTIONS.validate_python(opts)
    missing = [str(f) for f in args.files if not Path(f).is_file()]
    if missing:  # as `submit` says it, before anything runs
        print(f"doppel: no such file: {', '.join(missing)}", file=sys.stderr)
        return 2
    if options.kind not in AVAILABLE_KINDS:
        print(f"doppel: {options.kind} jobs are not available yet "
              f"(available: {', '.join(sorted(AVAILABLE_KINDS))})", file=sys.stderr)
        return 2
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    workdir = Path(tempfile.mkdtemp(prefix="doppel-run-"))
    try:
        inputs = []
        for i, f in enumerate(args.files):
            dst = workdir / "inputs" / f"{i:02d}" / Path(f).name  # as the worker keeps it
            dst.parent.mkdir(parents=True, exist_ok=True)
            shutil.copyfile(f, dst)
            inputs.append(dst)
        ctx = JobContext(job_id="local", options=options, inputs=inputs, workdir=workdir,
                         settings=settings, reporter=ConsoleReporter(out))
        try:
            run_pipeline(ctx)
        except DoppelError as e:
            print(f"\ndoppel: failed: {e.info.code}: {e.info.message} ({e.info.hint})",
                  file=sys.stderr)
            return 1
        print(file=sys.stderr)
    finally:
        shutil.rmtree(workdir, ignore_errors=True)
    for w in ctx.warnings:
        print(f"warning: {w}", file=sys.stderr)
    print(f"artifacts in {out.resolve()}:")
    for p in sorted(out.iterdir()):
        print(f"  {p.name:<20} {p.stat().st_size:>10} bytes")
    return 0


def cmd_keys(args: argparse.Namespace, settings: Settings) -> int:
    from service.keys import KeyRing, hash_token

    if args.keys_command == "hash":
        print(hash_token(args.token))
        return 0
    from doppel import queue as q

    ring = KeyRing(q.connect(settings), settings)
    if args.keys_command == "create":
        token, secret = ring.create_with_secret(args.name, args.max_jobs_in_flight,
                                                args.max_stored_upload_bytes)
        print(token)
        print(f"webhook secret (signs this key's webhooks; shown once): {secret}",
              file=sys.stderr)
    elif args.keys_command == "list":
        for k in ring.list():
            print(json.dumps(k))
    elif args.keys_command == "revoke":
        if not ring.revoke(args.name):
            print(f"no key named {args.name}", file=sys.stderr)
            return 1
    return 0


def cmd_bench_load(args: argparse.Namespace) -> int:
    from contextlib import nullcontext

    from cli.load import LocalStack, run_load, table

    if args.url and args.routes != "list" and not args.job:
        print("doppel: --url needs --job for the status route", file=sys.stderr)
        return 2
    with nullcontext() if args.url else LocalStack(args.api_workers) as stack:
        url = args.url or stack.url
        key = args.key if args.url else stack.token
        job = args.job if args.url else stack.job_id
        paths = {"status": "GET /v1/jobs/{id}", "list": "GET /v1/jobs"}
        urls = {"status": f"/v1/jobs/{job}", "list": "/v1/jobs"}
        wanted = [r.strip() for r in args.routes.split(",") if r.strip()]
        rows = run_load(url, {paths[r]: urls[r] for r in wanted}, args.rate, args.clients,
                        args.duration, args.max_requests,
                        {"Authorization": f"Bearer {key}"} if key else {})
    workers = "given --url" if args.url else f"{args.api_workers} uvicorn process(es)"
    print(f"API: {workers}; {args.clients} clients; {os.cpu_count()} CPUs here\n")
    print(table(rows))
    return 0


def cmd_bench(args: argparse.Namespace, settings: Settings) -> int:
    if args.bench_command == "load":
        return cmd_bench_load(args)
    if args.bench_command == "generate":
        from worker.bench.generate import generate

        generate(Path(args.out), preset=args.preset, seed=args.seed)
        return 0
    if args.bench_command == "speed":
        from worker.bench.speed import default_clips, run_speed

        clips = {f.stem: f for f in args.files} if args.files else default_clips(args.out)
        return run_speed(clips, args.out, settings, json.loads(args.options))
    from worker.bench.suite import SOLVERS, VARIANTS, run_bench

    variants = [v for v in args.variants.split(",") if v]
    solvers = [s for s in args.solvers.split(",") if s]
    for asked, known, what in ((variants, VARIANTS, "variant"), (solvers, SOLVERS, "solver")):
        if not asked or set(asked) - set(known):
            print(f"doppel: unknown {what} in {','.join(asked) or 'nothing'}; choose from "
                  f"{', '.join(known)}", file=sys.stderr)
            return 2
    return run_bench(Path(args.cases), Path(args.out), settings, variants=variants,
                     real={} if args.no_real else None, solvers=solvers)


if __name__ == "__main__":  # `python -m cli.main` as `python -m cli`
    sys.exit(main())
