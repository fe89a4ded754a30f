#!/usr/bin/env bash
# Build the project's image and run commands (pipeline stages) in it, with docker or podman.
#
#   scripts/container.sh build [--force] [BUILD-OPTIONS...]  build $VGGTDP_IMAGE; skipped when the image was built
#                                           from the same inputs (label vggtdp.inputs), unless --force
#   scripts/container.sh run CMD [ARGS...]  run CMD in the image, in this clone, e.g. `run dvc repro demos@disassemble-v3`
#   scripts/container.sh base               make localhost/debian:bookworm with debootstrap (root, Debian host)
#   scripts/container.sh engine             print the engine in use and its version; fails, saying why, if none works
#   scripts/container.sh inputs-hash        the hash of the build inputs that `build` labels the image with
#
# The whole pipeline in the image:   scripts/container.sh run dvc repro
# Each stage in the image, DVC on the host:   VGGTDP_RUNNER=container dvc repro
#   (every stage's cmd in dvc.yaml is `scripts/stage.sh ...`, which runs the command through `run` when
#   VGGTDP_RUNNER=container, and as it is otherwise)
#
# Choices:
# - The image holds the dependencies only (Dockerfile); the clone is mounted at its own absolute path and is the
#   working directory and PYTHONPATH, so DVC, the stages and MLflow (sqlite:///<clone>/mlflow.db and the artifact
#   folders it records) see the same absolute paths inside and outside: host and container runs mix freely.
# - Commands run as the caller's uid:gid (rootless podman: --userns=keep-id), so outputs are owned as on the host,
#   with HOME=/tmp, no network (--network none), and MLFLOW_TRACKING_URI passed through when set.
# - podman: CONTAINERS_CONF is scripts/containers.conf (no default ulimits) unless set; the global flags
#   `--runtime runc --cgroup-manager=cgroupfs` are added when runc is installed (crun fails in some nested setups).
#   podman builds run with --network host and may mount, read-only, a CA bundle (for a TLS-intercepting proxy) and
#   a folder holding the torch wheel; docker builds (no build-time mounts) use the indexes over the network.
# - The base image: BASE_IMAGE=docker.io/library/python:3.11-slim-bookworm when it is present or pullable, else
#   localhost/debian:bookworm (made by `base`: a debootstrap of bookworm, imported; no registry needed).
#
# Environment (all optional):
#   VGGTDP_ENGINE          docker or podman (default: docker when `docker info` works, else podman)
#   VGGTDP_IMAGE           image tag (default vggtdp)
#   VGGTDP_BASE_IMAGE      BASE_IMAGE build argument (default: see above)
#   TORCH_SPEC, TORCH_INDEX_URL   build arguments, passed when set (as for scripts/bootstrap.sh); CUDA torch:
#                          TORCH_INDEX_URL=https://download.pytorch.org/whl/cu126 VGGTDP_TORCH_WHEELS= ... build
#   VGGTDP_TORCH_WHEELS    folder with the torch wheel, mounted at /wheels in a podman build (default: pip's
#                          find-links, when it holds a wheel of TORCH_SPEC's version; empty: none)
#   VGGTDP_BUILD_CA        CA bundle mounted at /host-ca.crt in a podman build, PIP_CERT there (default: $PIP_CERT
#                          or pip's `cert` setting; empty: none)
#   VGGTDP_PODMAN_FLAGS    podman's global flags (default above)
#   VGGTDP_CONTAINER_ARGS  more `run` options, e.g. "--gpus all" (docker) or "--device nvidia.com/gpu=all" (podman)
#   VGGTDP_CONTAINER_ENV   names of more variables passed into the container
#   VGGTDP_CONTAINER_NETWORK  the container's network (default none)
#   VGGTDP_DEBIAN_MIRROR   for `base` (default: the host's apt mirror, else http://deb.debian.org/debian)
set -euo pipefail

ROOT=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd -P)
IMAGE=${VGGTDP_IMAGE:-vggtdp}
DEFAULT_BASE=docker.io/library/python:3.11-slim-bookworm
LOCAL_BASE=localhost/debian:bookworm

die() { echo "container.sh: $*" >&2; exit 1; }
say() { echo "container.sh: $*" >&2; }

if [ -n "${VGGTDP_ENGINE:-}" ]; then
  ENGINE=$VGGTDP_ENGINE
elif command -v docker >/dev/null 2>&1 && docker info >/dev/null 2>&1; then
  ENGINE=docker
elif command -v podman >/dev/null 2>&1; then
  ENGINE=podman
else
  ENGINE=""
fi

PODMAN_FLAGS=()
if [ "$ENGINE" = podman ]; then
  export CONTAINERS_CONF=${CONTAINERS_CONF:-$ROOT/scripts/containers.conf}
  if [ -n "${VGGTDP_PODMAN_FLAGS+x}" ]; then
    read -r -a PODMAN_FLAGS <<< "$VGGTDP_PODMAN_FLAGS"
  elif command -v runc >/dev/null 2>&1; then
    PODMAN_FLAGS=(--runtime runc --cgroup-manager=cgroupfs)
  fi
fi

eng() {
  [ -n "$ENGINE" ] || die "no container engine: neither a working docker (\`docker info\`) nor podman is installed"
  if [ "$ENGINE" = podman ]; then podman "${PODMAN_FLAGS[@]}" "$@"; else "$ENGINE" "$@"; fi
}

image_label() { eng image inspect --format '{{ index .Config.Labels "vggtdp.inputs" }}' "$IMAGE" 2>/dev/null || true; }

inputs_hash() {  # the files the build reads, and the settings above (not extra BUILD-OPTIONS)
  {
    cat "$ROOT/Dockerfile" "$ROOT/.dockerignore" "$ROOT/pyproject.toml" "$ROOT/constraints.txt"
    printf '%s\n' "base=${VGGTDP_BASE_IMAGE:-}" "spec=${TORCH_SPEC:-}" "index=${TORCH_INDEX_URL:-}"
  } | sha256sum | cut -c1-16
}

pip_setting() {  # pip's configured value of a setting (cert, find-links), if pip is here
  command -v python3 >/dev/null 2>&1 || return 0
  python3 -m pip config list 2>/dev/null | sed -n "s/^[^=]*\.$1='\(.*\)'$/\1/p" | head -n1
}

torch_wheels() {  # a folder holding a torch wheel of TORCH_SPEC's version
  local dirs version
  if [ -n "${VGGTDP_TORCH_WHEELS+x}" ]; then dirs=$VGGTDP_TORCH_WHEELS; else dirs="${PIP_FIND_LINKS:-} $(pip_setting find-links)"; fi
  version=${TORCH_SPEC:-torch==2.13.0}; version=${version#torch==}
  for dir in $dirs; do
    dir=${dir#file://}
    compgen -G "$dir/torch-${version}[-+]*.whl" >/dev/null && { echo "$dir"; return; }
  done
  return 0
}

host_mirror() {
  local uri
  uri=$(sed -n 's/^URIs:[[:space:]]*\(http[^[:space:]]*\/debian\/\?\)[[:space:]]*$/\1/p' /etc/apt/sources.list.d/*.sources 2>/dev/null | head -n1)
  [ -n "$uri" ] || uri=$(sed -n 's/^deb[[:space:]]\+\(\[[^]]*\][[:space:]]\+\)\?\(http[^[:space:]]*\)[[:space:]]\+bookworm[[:space:]].*/\2/p' /etc/apt/sources.list 2>/dev/null | head -n1)
  echo "${uri:-http://deb.debian.org/debian}"
}

cmd_base() {
  if eng image inspect "$LOCAL_BASE" >/dev/null 2>&1; then say "$LOCAL_BASE exists"; return; fi
  [ "$(id -u)" = 0 ] || die "debootstrap needs root"
  command -v debootstrap >/dev/null 2>&1 || die "no debootstrap (apt-get install debootstrap)"
  local dir mirror
  mirror=${VGGTDP_DEBIAN_MIRROR:-$(host_mirror)}
  dir=$(mktemp -d)
  say "debootstrap --variant=minbase bookworm from $mirror"
  debootstrap --variant=minbase bookworm "$dir" "$mirror" >"$dir.log" 2>&1 || { tail -n 20 "$dir.log" >&2; rm -rf "$dir"; die "debootstrap failed"; }
  tar -C "$dir" -c . | eng import - "$LOCAL_BASE" >/dev/null
  rm -rf "$dir" "$dir.log"
  say "made $LOCAL_BASE"
}

resolve_base() {
  if [ -n "${VGGTDP_BASE_IMAGE:-}" ]; then echo "$VGGTDP_BASE_IMAGE"; return; fi
  if eng image inspect "$DEFAULT_BASE" >/dev/null 2>&1 || eng pull -q "$DEFAULT_BASE" >/dev/null 2>&1; then
    echo "$DEFAULT_BASE"; return
  fi
  say "$DEFAULT_BASE is not pullable: building on $LOCAL_BASE"
  cmd_base
  echo "$LOCAL_BASE"
}

cmd_build() {
  local force=0 hash base wheels ca
  if [ "${1:-}" = --force ]; then force=1; shift; fi
  hash=$(inputs_hash)
  if [ $force = 0 ] && [ "$(image_label)" = "$hash" ]; then say "$IMAGE is up to date (inputs $hash)"; return; fi
  base=$(resolve_base)
  local args=(build -t "$IMAGE" --label "vggtdp.inputs=$hash" --build-arg "BASE_IMAGE=$base")
  [ -z "${TORCH_SPEC:-}" ] || args+=(--build-arg "TORCH_SPEC=$TORCH_SPEC")
  [ -z "${TORCH_INDEX_URL:-}" ] || args+=(--build-arg "TORCH_INDEX_URL=$TORCH_INDEX_URL")
  if [ "$ENGINE" = podman ]; then
    args+=(--network host)
    wheels=$(torch_wheels)
    [ -z "$wheels" ] || args+=(-v "$wheels:/wheels:ro" --build-arg TORCH_FIND_LINKS=/wheels)
    if [ -n "${VGGTDP_BUILD_CA+x}" ]; then ca=$VGGTDP_BUILD_CA; else ca=${PIP_CERT:-$(pip_setting cert)}; fi
    [ -z "$ca" ] || [ ! -f "$ca" ] || args+=(-v "$ca:/host-ca.crt:ro" --build-arg PIP_CERT=/host-ca.crt)
  fi
  args+=("$@" "$ROOT")
  say "$ENGINE ${args[*]}"
  eng "${args[@]}"
}

cmd_run() {
  [ $# -gt 0 ] || die "run needs a command, e.g. scripts/container.sh run dvc repro"
  local label wd
  label=$(image_label)
  eng image inspect "$IMAGE" >/dev/null 2>&1 || die "no image $IMAGE: build it with scripts/container.sh build"
  [ "$label" = "$(inputs_hash)" ] || say "warning: $IMAGE was built from other inputs (Dockerfile, pyproject.toml or constraints.txt changed): rebuild with scripts/container.sh build"
  wd=$(pwd -P)
  case "$wd" in "$ROOT" | "$ROOT"/*) ;; *) wd=$ROOT ;; esac
  local args=(run --rm --network "${VGGTDP_CONTAINER_NETWORK:-none}" --shm-size 1g
    -v "$ROOT:$ROOT" -w "$wd" -e "PYTHONPATH=$ROOT" -e HOME=/tmp --user "$(id -u):$(id -g)")
  if [ "$ENGINE" = podman ] && [ "$(id -u)" != 0 ]; then args+=(--userns=keep-id); fi
  if [ -t 0 ] && [ -t 1 ]; then args+=(-it); fi
  local name extra=()
  for name in MLFLOW_TRACKING_URI ${VGGTDP_CONTAINER_ENV:-}; do
    [ -z "${!name+x}" ] || args+=(-e "$name=${!name}")
  done
  [ -z "${VGGTDP_CONTAINER_ARGS:-}" ] || read -r -a extra <<< "$VGGTDP_CONTAINER_ARGS"
  args+=("${extra[@]}" "$IMAGE" "$@")
  if [ "$ENGINE" = podman ]; then exec podman "${PODMAN_FLAGS[@]}" "${args[@]}"; else exec "$ENGINE" "${args[@]}"; fi
}

cmd_engine() {
  [ -n "$ENGINE" ] || die "no container engine: neither a working docker (\`docker info\`) nor podman is installed"
  command -v "$ENGINE" >/dev/null 2>&1 || die "no container engine: VGGTDP_ENGINE=$ENGINE is not installed"
  local out
  out=$(eng info 2>&1 >/dev/null) || die "$ENGINE is installed but \`$ENGINE info\` fails: $(echo "$out" | tail -n1)"
  echo "$ENGINE $(eng --version | sed 's/^[^0-9]*//')"
}

command=${1:-}
[ $# -eq 0 ] || shift
case "$command" in
  build) cmd_build "$@" ;;
  run) cmd_run "$@" ;;
  base) cmd_base ;;
  engine) cmd_engine ;;
  inputs-hash) inputs_hash ;;
  *) sed -n '2,10p' "$0" | sed 's/^# \{0,1\}//' >&2; exit 2 ;;
esac
