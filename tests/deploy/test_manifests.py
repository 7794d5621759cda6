"""The deployment files (docker/, deploy/) agree with the code and with each other.

Static checks only: every file is parsed, nothing is built or started. They catch a
renamed setting or CLI flag, a COPY of a moved file, a Service that selects nothing, a
reference to a ConfigMap that is not there.
"""

from __future__ import annotations

import fnmatch
import json
import os
import re
import shlex
import tomllib
from pathlib import Path
from unittest import mock

import pytest
import yaml

from cli.main import build_parser
from doppel.settings import Settings

ROOT = Path(__file__).resolve().parents[2]
DEPLOY = ROOT / "deploy"
COMPOSE_FILE = DEPLOY / "compose.yaml"
SEAWEED_CONFIG = DEPLOY / "seaweedfs-s3.json"
K8S_DIR = DEPLOY / "k8s"
K8S_FILES = sorted(K8S_DIR.rglob("*.yaml")) + sorted(K8S_DIR.rglob("*.yml"))
DOCKERFILES = sorted((ROOT / "docker").glob("*.Dockerfile"))
PREFIX = "DOPPEL_"
FIELDS = set(Settings.model_fields)
GPU = "nvidia.com/gpu"
CUDA_DOCKERFILE = "docker/worker-cuda.Dockerfile"
SHELLS = {"sh", "bash", "/bin/sh", "/bin/bash"}
SEPARATORS = {"&&", "||", ";", "|", "&"}
# ${VAR}, ${VAR:-default}, ${VAR-default}, ${VAR:?error}, ${VAR?error}
INTERPOLATION = re.compile(r"\$\{(?P<name>\w+)(?:(?P<op>:?[-?])(?P<arg>[^}]*))?\}")


# --- loading -------------------------------------------------------------------------


def rel(path: Path) -> str:
    return path.relative_to(ROOT).as_posix()


def load_compose() -> dict:
    with COMPOSE_FILE.open() as f:
        return yaml.safe_load(f)


def load_k8s() -> list[tuple[str, dict]]:
    docs = []
    for path in K8S_FILES:
        with path.open() as f:
            docs += [(rel(path), d) for d in yaml.safe_load_all(f) if d is not None]
    return docs


COMPOSE = load_compose()
SERVICES: dict[str, dict] = COMPOSE["services"]
K8S = load_k8s()


def k8s_kind(kind: str) -> list[tuple[str, dict]]:
    return [(f, d) for f, d in K8S if d["kind"] == kind]


def deployments() -> list[tuple[str, dict]]:
    return k8s_kind("Deployment")


def pod_specs():
    """(file, Deployment name, pod spec) of every Deployment."""
    for f, d in deployments():
        yield f, d["metadata"]["name"], d["spec"]["template"]["spec"]


def containers():
    """(file, Deployment name, container) of every container, init containers too."""
    for f, name, spec in pod_specs():
        for c in spec.get("initContainers", []) + spec["containers"]:
            yield f, name, c


def parse_dockerfile(path: Path) -> list[tuple[str, str]]:
    """(INSTRUCTION, rest) of each instruction, continuation lines joined."""
    out, cur = [], ""
    for raw in path.read_text().splitlines():
        line = raw.strip()
        if line.startswith("#") or (not line and not cur):
            continue  # comments (and parser directives); blank lines outside instructions
        if line.endswith("\\"):
            cur += line[:-1] + " "
            continue
        cur += line
        instr, _, rest = cur.partition(" ")
        out.append((instr.upper(), rest.strip()))
        cur = ""
    return out


def exec_form(rest: str) -> list[str]:
    """An ENTRYPOINT/CMD/RUN argument as argv: JSON (exec) form or shell form."""
    if rest.startswith("["):
        argv = json.loads(rest)
        assert all(isinstance(a, str) for a in argv), rest
        return argv
    return ["/bin/sh", "-c", rest]


def final_stage(instrs: list[tuple[str, str]]) -> list[tuple[str, str]]:
    last_from = max(i for i, (name, _) in enumerate(instrs) if name == "FROM")
    return instrs[last_from:]


def image_argv(path: Path) -> tuple[list[str], list[str]]:
    """The (ENTRYPOINT, CMD) of a Dockerfile's final image."""
    entrypoint: list[str] = []
    cmd: list[str] = []
    for name, rest in final_stage(parse_dockerfile(path)):
        if name == "ENTRYPOINT":
            entrypoint, cmd = exec_form(rest), []  # a new ENTRYPOINT drops the CMD
        elif name == "CMD":
            cmd = exec_form(rest)
    if entrypoint and entrypoint[0] in SHELLS and entrypoint[1:2] == ["-c"]:
        cmd = []  # a shell-form ENTRYPOINT ignores CMD
    return entrypoint, cmd


def doppel_invocations(argv: list[str]) -> list[list[str]]:
    """Every `doppel ...` command line in argv, also inside `sh -c '...'` scripts."""
    if not argv:
        return []
    if Path(argv[0]).name == "doppel":
        return [argv]
    if argv[0] in SHELLS and len(argv) >= 3 and argv[1] == "-c":
        lex = shlex.shlex(argv[2], posix=True, punctuation_chars=True)
        lex.whitespace_split = True
        found, seg = [], []
        for tok in [*lex, ";"]:
            if tok not in SEPARATORS:
                seg.append(tok)
                continue
            while seg and (seg[0] == "exec" or re.fullmatch(r"\w+=.*", seg[0])):
                seg = seg[1:]
            if seg and Path(seg[0]).name == "doppel":
                found.append(seg)
            seg = []
        return found
    return []


def as_list(cmd) -> list[str] | None:
    """A compose command/entrypoint (string or list) as argv; None when not given."""
    if cmd is None:
        return None
    return shlex.split(cmd) if isinstance(cmd, str) else [str(a) for a in cmd]


def compose_env(service: dict) -> dict[str, str]:
    env = service.get("environment") or {}
    if isinstance(env, list):
        env = dict(e.split("=", 1) if "=" in e else (e, "") for e in env)
    return {str(k): "" if v is None else str(v) for k, v in env.items()}


def resolve_interpolation(value: str) -> str | None:
    """A compose value as compose would give it with the host variables unset; None when
    compose would stop on it (`${VAR:?...}`) or leave it empty by design (`${VAR}`)."""
    out = value
    for m in INTERPOLATION.finditer(value):
        op = m["op"]
        if op in (":-", "-"):
            out = out.replace(m[0], m["arg"])
        else:
            return None
    return out


def built_images() -> dict[str, Path]:
    """image name (no tag) -> the Dockerfile compose builds it from."""
    out = {}
    for svc in SERVICES.values():
        build = svc.get("build")
        if build and svc.get("image"):
            if isinstance(build, str):
                build = {"context": build}
            context = (COMPOSE_FILE.parent / build["context"]).resolve()
            out[image_name(svc["image"])] = context / build.get("dockerfile", "Dockerfile")
    return out


def image_name(image: str) -> str:
    """`registry/name:tag` -> `registry/name` (a digest too)."""
    image = image.split("@", 1)[0]
    last = image.rsplit("/", 1)[-1]
    return image[: len(image) - len(last)] + last.split(":", 1)[0]


def k8s_argv(c: dict) -> list[str]:
    """A container's effective argv: command overrides ENTRYPOINT, args overrides CMD."""
    entrypoint, cmd = [], []
    dockerfile = built_images().get(image_name(c["image"]))
    if dockerfile is not None and dockerfile.is_file():
        entrypoint, cmd = image_argv(dockerfile)
    if "command" in c:
        entrypoint, cmd = c["command"], []
    if "args" in c:
        cmd = c["args"]
    return [str(a) for a in entrypoint + cmd]


def parses(argv: list[str]) -> str | None:
    """None when `doppel argv[1:]` parses, else the reason."""
    try:
        build_parser().parse_args(argv[1:])
    except SystemExit as e:
        return f"exit {e.code}"
    return None


# --- (a) every DOPPEL_* name is a setting ----------------------------------------------


def doppel_names() -> dict[str, set[str]]:
    """DOPPEL_* variable name -> where it is named."""
    names: dict[str, set[str]] = {}

    def add(name: str, where: str) -> None:
        if name.startswith(PREFIX):
            names.setdefault(name, set()).add(where)

    for svc_name, svc in SERVICES.items():
        for k in compose_env(svc):
            add(k, f"compose {svc_name}.environment")
    for m in INTERPOLATION.finditer(COMPOSE_FILE.read_text()):
        add(m["name"], "compose ${...}")
    for f, d in K8S:
        if d["kind"] in ("ConfigMap", "Secret"):
            for section in ("data", "stringData", "binaryData"):
                for k in d.get(section) or {}:
                    add(k, f"{f} {d['kind']} {d['metadata']['name']}.{section}")
    for f, name, c in containers():
        for e in c.get("env", []):
            add(e["name"], f"{f} {name}.env")
    for path in DOCKERFILES:
        for instr, rest in parse_dockerfile(path):
            if instr in ("ENV", "ARG"):
                toks = shlex.split(rest)
                keys = [t.split("=", 1)[0] for t in toks] if "=" in toks[0] else toks[:1]
                for k in keys:
                    add(k, f"{rel(path)} {instr}")
    return names


def test_every_doppel_variable_is_a_setting():
    names = doppel_names()
    assert len(names) >= 8, f"too few DOPPEL_* names found: {sorted(names)}"
    bad = [
        f"{n} ({', '.join(sorted(w))})"
        for n, w in sorted(names.items())
        if n[len(PREFIX) :].lower() not in FIELDS or n != n.upper()
    ]
    assert not bad, "no such field in doppel.settings.Settings:\n" + "\n".join(bad)


def env_sources() -> list[tuple[str, dict[str, str]]]:
    """(where, the DOPPEL_* environment one process gets) for each process the files run."""
    out = []
    for path in DOCKERFILES:
        env = {}
        for instr, rest in final_stage(parse_dockerfile(path)):
            if instr == "ENV":
                for tok in shlex.split(rest):
                    if "=" in tok:
                        k, v = tok.split("=", 1)
                        env[k] = v
        out.append((rel(path), env))
    for svc_name, svc in SERVICES.items():
        env = {}
        for k, v in compose_env(svc).items():
            resolved = resolve_interpolation(v)
            if resolved is not None:
                env[k] = resolved
        out.append((f"compose {svc_name}", env))
    maps = {
        (d["kind"], d["metadata"]["name"]): d
        for _, d in K8S
        if d["kind"] in ("ConfigMap", "Secret")
    }
    for f, name, c in containers():
        env = {}
        for src in c.get("envFrom", []):
            for kind, key in (("ConfigMap", "configMapRef"), ("Secret", "secretRef")):
                if key in src and (kind, src[key]["name"]) in maps:
                    d = maps[(kind, src[key]["name"])]
                    env |= {k: str(v) for k, v in (d.get("data") or {}).items()}
                    env |= {k: str(v) for k, v in (d.get("stringData") or {}).items()}
        env |= {e["name"]: str(e["value"]) for e in c.get("env", []) if "value" in e}
        out.append((f"{f} {name}/{c['name']}", env))
    out = [(w, {k: v for k, v in e.items() if k.startswith(PREFIX)}) for w, e in out]
    return [(w, e) for w, e in out if e]


ENV_SOURCES = env_sources()


@pytest.mark.parametrize("where,env", ENV_SOURCES, ids=[w for w, _ in ENV_SOURCES])
def test_settings_accept_the_values(where, env):
    """Settings reads each process's environment without a validation error (e.g. a
    DOPPEL_API_KEY_HASHES that is not a JSON list, a port that is not a number), and the
    free-text choices are ones the code knows."""
    clean = {k: v for k, v in os.environ.items() if not k.startswith(PREFIX)}
    with mock.patch.dict(os.environ, clean | env, clear=True):
        s = Settings()
    assert s.storage_backend in ("local", "s3"), where
    assert s.device in ("auto", "cpu", "cuda"), where
    if s.redis_url:
        assert s.redis_url.startswith(("redis://", "rediss://", "unix://")), where


# --- (b) every `doppel ...` command line parses ------------------------------------------


def test_dockerfile_commands_parse():
    bad, found = [], 0
    for path in DOCKERFILES:
        entrypoint, cmd = image_argv(path)
        argv = entrypoint + cmd
        invocations = doppel_invocations(argv)
        if not invocations:
            bad.append(f"{rel(path)}: its ENTRYPOINT/CMD {argv} runs no `doppel ...`")
        for inv in invocations:
            found += 1
            if why := parses(inv):
                bad.append(f"{rel(path)}: {shlex.join(inv)}: {why}")
    assert found and not bad, "\n".join(bad)


def test_compose_commands_parse():
    images = built_images()
    bad, found = [], 0
    for name, svc in SERVICES.items():
        entrypoint, cmd = [], []
        dockerfile = images.get(image_name(svc.get("image", "")))
        if svc.get("build") and dockerfile is not None and dockerfile.is_file():
            entrypoint, cmd = image_argv(dockerfile)
        if (ep := as_list(svc.get("entrypoint"))) is not None:
            entrypoint, cmd = ep, []
        if (c := as_list(svc.get("command"))) is not None:
            cmd = c
        invocations = doppel_invocations(entrypoint + cmd)
        if svc.get("build") and not invocations:
            bad.append(f"compose {name}: runs no `doppel ...` ({entrypoint + cmd})")
        for inv in invocations:
            found += 1
            if why := parses(inv):
                bad.append(f"compose {name}: {shlex.join(inv)}: {why}")
    assert found and not bad, "\n".join(bad)


def test_k8s_commands_parse():
    images = built_images()
    bad, found = [], 0
    for f, name, c in containers():
        ours = image_name(c["image"]) in images
        if image_name(c["image"]).startswith("doppel/") and not ours:
            bad.append(f"{f} {name}: image {c['image']} is built by no compose service")
        argv = k8s_argv(c)
        invocations = doppel_invocations(argv)
        if ours and not invocations:
            bad.append(f"{f} {name}: runs no `doppel ...` ({argv})")
        for inv in invocations:
            found += 1
            if why := parses(inv):
                bad.append(f"{f} {name}: {shlex.join(inv)}: {why}")
    assert found and not bad, "\n".join(bad)


def test_the_api_runs_without_an_embedded_worker():
    """API processes in compose and k8s must not start workers of their own."""
    for f, name, c in containers():
        for inv in doppel_invocations(k8s_argv(c)):
            if build_parser().parse_args(inv[1:]).command == "serve":
                assert "--no-embedded-worker" in inv, f"{f} {name}"


# --- (c) Dockerfiles copy what exists and is not .dockerignored ---------------------------


def dockerignore_patterns(context: Path) -> list[str]:
    path = context / ".dockerignore"
    if not path.is_file():
        return []
    lines = (ln.strip() for ln in path.read_text().splitlines())
    return [ln for ln in lines if ln and not ln.startswith("#")]


def dockerignored(relpath: str, patterns: list[str]) -> bool:
    """Whether the build context leaves relpath out (a parent's exclusion counts)."""
    parts = relpath.strip("/").split("/")
    candidates = ["/".join(parts[: i + 1]) for i in range(len(parts))]
    ignored = False
    for pat in patterns:
        negate = pat.startswith("!")
        pat = pat.lstrip("!").strip("/")
        pats = {pat, pat[3:]} if pat.startswith("**/") else {pat}
        if any(fnmatch.fnmatchcase(c, p) for c in candidates for p in pats):
            ignored = not negate
    return ignored


def copy_sources(rest: str) -> list[str] | None:
    """The sources of a COPY/ADD; None for `--from=` (another stage or image)."""
    if rest.startswith("["):
        args = json.loads(rest)
    else:
        args = shlex.split(rest)
    flags = [a for a in args if a.startswith("--")]
    if any(a.startswith("--from") for a in flags):
        return None
    paths = [a for a in args if not a.startswith("--")]
    assert len(paths) >= 2, f"COPY {rest}: needs a source and a destination"
    return paths[:-1]


def dockerfile_contexts() -> dict[Path, Path]:
    """Dockerfile -> the build context compose gives it."""
    out = {}
    for svc in SERVICES.values():
        build = svc.get("build")
        if isinstance(build, str):
            build = {"context": build}
        if build:
            context = (COMPOSE_FILE.parent / build["context"]).resolve()
            out[(context / build.get("dockerfile", "Dockerfile")).resolve()] = context
    return out


def test_dockerfile_copy_sources_exist():
    contexts = dockerfile_contexts()
    bad, found = [], 0
    for path in DOCKERFILES:
        context = contexts.get(path.resolve(), ROOT)
        patterns = dockerignore_patterns(context)
        for instr, rest in parse_dockerfile(path):
            if instr not in ("COPY", "ADD"):
                continue
            for src in copy_sources(rest) or []:
                found += 1
                if src.startswith(("http://", "https://", "git@")):
                    continue
                if not list(context.glob(src)) and not (context / src).exists():
                    bad.append(f"{rel(path)}: COPY {src}: no such file in the build context")
                elif dockerignored(src, patterns):
                    bad.append(f"{rel(path)}: COPY {src}: excluded by .dockerignore")
    assert found and not bad, "\n".join(bad)


def project_packages() -> set[str]:
    """The top-level packages `pip install .` takes (pyproject's packages.find)."""
    with (ROOT / "pyproject.toml").open("rb") as f:
        find = tomllib.load(f)["tool"]["setuptools"]["packages"]["find"]
    return {
        d.name
        for d in ROOT.iterdir()
        if (d / "__init__.py").is_file()
        and any(fnmatch.fnmatchcase(d.name, pat) for pat in find.get("include", ["*"]))
    }


def test_dockerfiles_copy_every_package():
    """A package the image does not COPY would be missing from `pip install .` silently.
    The API image is the exception that proves the layering: it ships no `worker/` (the
    service imports nothing from it, `tests/test_layers.py`)."""
    packages = project_packages()
    assert {"doppel", "cli", "worker"} <= packages
    for path in DOCKERFILES:
        copied = set()
        for instr, rest in parse_dockerfile(path):
            if instr in ("COPY", "ADD"):
                copied |= {src.strip("/").split("/")[0] for src in copy_sources(rest) or []}
        if "." not in copied:
            needed = packages - {"worker"} if path.name == "api.Dockerfile" else packages
            assert needed <= copied, f"{rel(path)} does not copy {sorted(needed - copied)}"
            assert "pyproject.toml" in copied, rel(path)
            if path.name == "api.Dockerfile":
                assert "worker" not in copied, "the API image ships the reconstruction code"


def test_dockerfiles_run_as_non_root():
    for path in DOCKERFILES:
        users = [rest for instr, rest in final_stage(parse_dockerfile(path)) if instr == "USER"]
        assert users and users[-1].split(":")[0] not in ("root", "0"), rel(path)


# --- (d) compose builds from Dockerfiles that exist ---------------------------------------


def test_compose_builds_existing_dockerfiles():
    bad = []
    for name, svc in SERVICES.items():
        build = svc.get("build")
        if build is None:
            continue
        if isinstance(build, str):
            build = {"context": build}
        context = (COMPOSE_FILE.parent / build["context"]).resolve()
        dockerfile = context / build.get("dockerfile", "Dockerfile")
        if not context.is_dir():
            bad.append(f"compose {name}: no build context {context}")
        if not dockerfile.is_file():
            bad.append(f"compose {name}: no Dockerfile {dockerfile}")
        if not svc.get("image"):
            bad.append(f"compose {name}: builds without an image name (k8s refers to it)")
    built = {p.resolve() for p in built_images().values()}
    bad += [
        f"{rel(p)} is built by no compose service" for p in DOCKERFILES if p.resolve() not in built
    ]
    assert not bad, "\n".join(bad)


def test_compose_references_exist():
    bad = []
    volumes = set(COMPOSE.get("volumes") or {})
    for name, svc in SERVICES.items():
        deps = svc.get("depends_on") or []
        for dep in deps if isinstance(deps, list) else deps.keys():
            if dep not in SERVICES:
                bad.append(f"compose {name}: depends on unknown service {dep}")
        for v in svc.get("volumes") or []:
            src = v.split(":")[0] if isinstance(v, str) else v.get("source", "")
            if src.startswith((".", "/")):
                if not (COMPOSE_FILE.parent / src).exists():
                    bad.append(f"compose {name}: mounts missing {src}")
            elif src and src not in volumes:
                bad.append(f"compose {name}: volume {src} not declared")
    assert not bad, "\n".join(bad)


def test_compose_s3_credentials_match_seaweedfs_identities():
    """The keys the app gets by default are ones SeaweedFS's s3.json accepts."""
    identities = json.loads(SEAWEED_CONFIG.read_text())["identities"]
    pairs = {
        (c["accessKey"], c["secretKey"])
        for i in identities
        for c in i.get("credentials", [])
        if {"Write", "Admin"} <= set(i["actions"])
    }
    checked = 0
    for name, svc in SERVICES.items():
        env = compose_env(svc)
        if env.get("DOPPEL_STORAGE_BACKEND") != "s3":
            continue
        checked += 1
        key = resolve_interpolation(env.get("DOPPEL_S3_ACCESS_KEY", ""))
        secret = resolve_interpolation(env.get("DOPPEL_S3_SECRET_KEY", ""))
        assert (key, secret) in pairs, f"compose {name}: S3 keys not in {rel(SEAWEED_CONFIG)}"
    assert checked


# --- k8s: every file is objects with names; one namespace ----------------------------------


def test_k8s_documents_are_objects():
    assert K8S_FILES, "no manifests in deploy/k8s"
    for f, d in K8S:
        assert d.get("apiVersion") and d.get("kind") and d.get("metadata", {}).get("name"), f
    kinds = {d["kind"] for _, d in K8S}
    assert {"ConfigMap", "Secret", "Deployment", "Service"} <= kinds


def test_k8s_objects_share_the_defined_namespace():
    """Every object names its namespace, one defined here (cross-namespace references
    would not resolve)."""
    namespaces = {d["metadata"]["name"] for _, d in k8s_kind("Namespace")}
    for f, d in K8S:
        if d["kind"] == "Namespace":
            continue
        ns = d["metadata"].get("namespace")
        assert ns in namespaces, (
            f"{f} {d['kind']} {d['metadata']['name']}: namespace {ns!r} not in {namespaces}"
        )


# --- (e) references to ConfigMaps, Secrets and claims resolve -----------------------------


def test_k8s_config_references_exist():
    defined = {(d["kind"], d["metadata"]["name"]): d for _, d in K8S}

    def keys(kind: str, name: str) -> set[str]:
        d = defined[(kind, name)]
        return set(d.get("data") or {}) | set(d.get("stringData") or {})

    bad, found = [], 0
    for f, name, c in containers():
        for src in c.get("envFrom", []):
            for kind, key in (("ConfigMap", "configMapRef"), ("Secret", "secretRef")):
                if key in src:
                    found += 1
                    if (kind, src[key]["name"]) not in defined:
                        bad.append(f"{f} {name}: envFrom {kind} {src[key]['name']} undefined")
        for e in c.get("env", []):
            ref = e.get("valueFrom", {})
            for kind, key in (("ConfigMap", "configMapKeyRef"), ("Secret", "secretKeyRef")):
                if key in ref:
                    found += 1
                    r = ref[key]
                    if (kind, r["name"]) not in defined:
                        bad.append(f"{f} {name}: env {e['name']}: {kind} {r['name']} undefined")
                    elif r["key"] not in keys(kind, r["name"]):
                        bad.append(f"{f} {name}: env {e['name']}: no key {r['key']}")
    for f, name, spec in pod_specs():
        for v in spec.get("volumes", []):
            for kind, key, field in (
                ("ConfigMap", "configMap", "name"),
                ("Secret", "secret", "secretName"),
                ("PersistentVolumeClaim", "persistentVolumeClaim", "claimName"),
            ):
                if key in v:
                    found += 1
                    if (kind, v[key][field]) not in defined:
                        bad.append(f"{f} {name}: volume {v['name']}: {kind} undefined")
    assert found and not bad, "\n".join(bad)


def test_doppel_containers_get_the_shared_config():
    """Every container running a Doppel image reads the ConfigMap and the Secret."""
    images = built_images()
    for f, name, c in containers():
        if image_name(c["image"]) in images:
            refs = {k for src in c.get("envFrom", []) for k in src}
            assert {"configMapRef", "secretRef"} <= refs, f"{f} {name}"


# --- (f) labels: selectors match templates, Services select Deployments --------------------


def test_deployment_selectors_match_their_templates():
    for f, d in deployments():
        selector = d["spec"]["selector"]["matchLabels"]
        labels = d["spec"]["template"]["metadata"]["labels"]
        assert selector, f"{f} {d['metadata']['name']}: empty selector"
        assert selector.items() <= labels.items(), f"{f} {d['metadata']['name']}"


def test_selectors_are_unique():
    """No two Deployments' pods match one another's selector (a Service would mix them)."""
    ds = deployments()
    for f, d in ds:
        sel = d["spec"]["selector"]["matchLabels"].items()
        for g, e in ds:
            if e is not d:
                assert not sel <= e["spec"]["template"]["metadata"]["labels"].items(), (
                    f"{f} {d['metadata']['name']} also selects {g} {e['metadata']['name']}"
                )


def test_services_select_a_deployment_and_its_ports():
    ds = deployments()
    for f, svc in k8s_kind("Service"):
        selector = svc["spec"].get("selector") or {}
        name = svc["metadata"]["name"]
        matched = [
            d
            for _, d in ds
            if selector and selector.items() <= d["spec"]["template"]["metadata"]["labels"].items()
        ]
        assert matched, f"{f} Service {name} selects no Deployment"
        ports = {
            p.get("name")
            for d in matched
            for c in d["spec"]["template"]["spec"]["containers"]
            for p in c.get("ports", [])
        }
        numbers = {
            p["containerPort"]
            for d in matched
            for c in d["spec"]["template"]["spec"]["containers"]
            for p in c.get("ports", [])
        }
        for p in svc["spec"]["ports"]:
            target = p.get("targetPort", p["port"])
            assert target in (ports if isinstance(target, str) else numbers), (
                f"{f} Service {name}: targetPort {target} is no container port"
            )


def test_probes_use_declared_ports():
    for f, name, c in containers():
        ports = {p.get("name") for p in c.get("ports", [])}
        for probe in ("readinessProbe", "livenessProbe", "startupProbe"):
            for how in ("httpGet", "tcpSocket"):
                port = c.get(probe, {}).get(how, {}).get("port")
                if isinstance(port, str):
                    assert port in ports, f"{f} {name}: {probe} port {port}"


def test_api_probes():
    """The API Deployment is ready on /readyz and alive on /healthz."""
    api = [
        c
        for _, _, c in containers()
        if any(
            build_parser().parse_args(inv[1:]).command == "serve"
            for inv in doppel_invocations(k8s_argv(c))
        )
    ]
    assert api, "no Deployment runs `doppel serve`"
    for c in api:
        assert c["readinessProbe"]["httpGet"]["path"] == "/readyz"
        assert c["livenessProbe"]["httpGet"]["path"] == "/healthz"


# --- (g) the GPU worker asks for a GPU; the workers have resources --------------------------


def test_gpu_worker_requests_a_gpu():
    images = built_images()
    cuda = {n for n, p in images.items() if p.resolve() == (ROOT / CUDA_DOCKERFILE).resolve()}
    assert cuda, f"compose builds no image from {CUDA_DOCKERFILE}"
    gpu = [(f, name, c) for f, name, c in containers() if image_name(c["image"]) in cuda]
    assert gpu, "no Deployment runs the CUDA worker image"
    for f, name, c in gpu:
        res = c.get("resources", {})
        assert int(res.get("limits", {}).get(GPU, 0)) >= 1, f"{f} {name}: no {GPU} limit"
        if GPU in res.get("requests", {}):
            assert res["requests"][GPU] == res["limits"][GPU], f"{f} {name}"


def test_workers_have_cpu_and_memory_resources():
    for f, name, c in containers():
        for inv in doppel_invocations(k8s_argv(c)):
            if build_parser().parse_args(inv[1:]).command == "worker":
                res = c.get("resources", {})
                for part in ("requests", "limits"):
                    assert {"cpu", "memory"} <= set(res.get(part, {})), f"{f} {name}: {part}"
