#!/usr/bin/env bash
# Build the Dockerfile's image for real and start the service from it, where no Docker engine
# runs and no public base image can be pulled (as on CI's machine):
#
#   1. podman and debootstrap from apt, if missing;
#   2. a Debian bookworm base (debootstrap minbase + python3-venv + ca-certificates, from the
#      mirror apt already uses), `podman import`ed;
#   3. `podman build --isolation chroot --network host --build-arg BASE_IMAGE=<that base>`,
#      with this machine's pip settings and CA certificates as build volumes (never copied
#      into a layer);
#   4. containers cannot be run here (setrlimit is refused), so the image's own files are
#      mounted (`podman image mount`) and `auv-ppc serve` runs in them under chroot, with
#      /proc and /dev bound in, as the image's user and environment; then the image's own
#      HEALTHCHECK command must fail while the workers warm up and pass once /api/health says
#      ready, and one run through the REST API must finish.
#
# Usage: scripts/image_check.sh            (from anywhere; as root, as CI runs)
# Environment: IMAGE_CHECK_WORK (default /var/tmp/auv-ppc-image-check) keeps the debootstrap
# tree and the base image between runs on one machine: the base is rebuilt when its recipe
# changes. IMAGE_CHECK_KEEP=1 keeps the built image (default: removed at the end).
set -euo pipefail
cd "$(dirname "$0")/.."
ROOT=$PWD

WORK=${IMAGE_CHECK_WORK:-/var/tmp/auv-ppc-image-check}
SUITE=bookworm
BASE_PACKAGES=python3-venv,ca-certificates
BASE_RECIPE="debootstrap --variant=minbase --include=$BASE_PACKAGES $SUITE"
IMAGE=localhost/auv-ppc:check
T0=$(date +%s)

say() { echo "image_check: [$(($(date +%s) - T0)) s] $*" >&2; }
die() {
  echo "image_check: FAILED: $*" >&2
  exit 1
}

[ "$(id -u)" -eq 0 ] || die "needs root (debootstrap, podman's storage, chroot)"
mkdir -p "$WORK"

# --- 1. tools ------------------------------------------------------------------------------
# podman brings buildah's chroot isolation, fuse-overlayfs and uidmap with it (Recommends)
missing=()
command -v podman >/dev/null || missing+=(podman)
command -v debootstrap >/dev/null || missing+=(debootstrap)
if [ "${#missing[@]}" -gt 0 ]; then
  say "installing ${missing[*]} with apt"
  apt-get update -qq
  DEBIAN_FRONTEND=noninteractive apt-get install -y -qq "${missing[@]}" >/dev/null
fi
say "$(podman --version), storage driver $(podman info --format '{{.Store.GraphDriverName}}')"

# --- 2. the base image ---------------------------------------------------------------------
# the mirror apt uses: the first deb URI of the sources that carry $SUITE
mirror=""
for f in /etc/apt/sources.list.d/*.sources; do
  [ -e "$f" ] || continue
  if grep -Eq "^Suites:.*\b$SUITE\b" "$f"; then
    mirror=$(awk '/^URIs:/ {print $2; exit}' "$f")
    [ -n "$mirror" ] && break
  fi
done
if [ -z "$mirror" ]; then
  mirror=$(cat /etc/apt/sources.list /etc/apt/sources.list.d/*.list 2>/dev/null |
    awk -v s="$SUITE" '$1 == "deb" && $0 ~ " " s " " {for (i = 2; i <= NF; i++) if ($i ~ /^[a-z]+:\/\//) {print $i; exit}}')
fi
[ -n "$mirror" ] || die "no apt source for $SUITE in /etc/apt/sources.list{,.d}"

# the base is cached by its recipe and mirror: the same inputs give the same base, so a
# second run on one machine skips debootstrap and the import (~1.5 min)
base_tag=$(printf '%s\n' "$BASE_RECIPE" "$mirror" | sha256sum | cut -c1-12)
BASE=localhost/auv-ppc-base:$SUITE-$base_tag
if podman image exists "$BASE"; then
  say "base $BASE is there (cached)"
else
  say "debootstrap $SUITE (minbase + $BASE_PACKAGES) from $mirror"
  rm -rf "$WORK/rootfs"
  if ! debootstrap --variant=minbase --include="$BASE_PACKAGES" "$SUITE" "$WORK/rootfs" "$mirror" \
    >"$WORK/debootstrap.log" 2>&1; then
    tail -20 "$WORK/debootstrap.log" >&2
    die "debootstrap failed (log: $WORK/debootstrap.log)"
  fi
  rm -rf "$WORK/rootfs/var/cache/apt/archives/"*.deb "$WORK/rootfs/var/lib/apt/lists/"*
  say "podman import -> $BASE"
  tar -C "$WORK/rootfs" -c . | podman import --quiet - "$BASE" >/dev/null
  rm -rf "$WORK/rootfs"
fi

# --- 3. the build --------------------------------------------------------------------------
# pip inside the build reads one /etc/pip.conf: this machine's settings from every source pip
# reads (its config files and PIP_* variables, as `pip config list` merges them), plus the
# files and directories they name (certificates, constraints, find-links, file:// indexes),
# bound in read-only at the same paths. The CA bundle (the machine's own roots) replaces the
# base's for the build only.
BUILD_CTX=$(mktemp -d "$WORK/build.XXXXXX")
IMAGE_ROOT=""
MOUNT=""
SERVER_PID=""
cleanup() {
  set +e
  if [ -n "$SERVER_PID" ] && kill -0 "$SERVER_PID" 2>/dev/null; then
    kill -TERM "$SERVER_PID"
    for _ in $(seq 50); do kill -0 "$SERVER_PID" 2>/dev/null || break; sleep 0.2; done
    kill -KILL "$SERVER_PID" 2>/dev/null
  fi
  if [ -n "$MOUNT" ]; then
    # whatever the service left running in the chroot (its workers), then the mounts
    for pid in $(ls /proc | grep -E '^[0-9]+$'); do
      [ "$(readlink "/proc/$pid/root" 2>/dev/null)" = "$MOUNT" ] && kill -KILL "$pid" 2>/dev/null
    done
    sleep 0.5
    umount -R "$MOUNT/dev" 2>/dev/null || umount -lR "$MOUNT/dev"
    umount "$MOUNT/proc" 2>/dev/null || umount -l "$MOUNT/proc"
    umount "$MOUNT" 2>/dev/null || umount -l "$MOUNT"
    rm -rf "$WORK/run"
  fi
  [ -n "$IMAGE_ROOT" ] && podman image unmount "$IMAGE" >/dev/null
  [ "${IMAGE_CHECK_KEEP:-0}" = 1 ] || podman rmi -f "$IMAGE" >/dev/null 2>&1
  rm -rf "$BUILD_CTX"
}
trap cleanup EXIT

python3 - "$BUILD_CTX/pip.conf" "$BUILD_CTX/mounts" <<'PY'
import configparser, os, subprocess, sys

out = subprocess.run(
    [sys.executable, "-m", "pip", "config", "list"], capture_output=True, text=True, check=True
).stdout
conf = configparser.ConfigParser(interpolation=None)
paths = set()
# PIP_* variables (":env:") override the files, as in pip: they are applied last
for line in sorted(out.splitlines(), key=lambda line: line.startswith(":env:")):
    key, _, value = line.partition("=")
    section, _, name = key.rpartition(".")
    section = "global" if section in (":env:", "") else section
    value = value.strip().strip("'\"")
    if not conf.has_section(section):
        conf.add_section(section)
    conf.set(section, name, value)
    for item in value.split():
        path = item[len("file://"):] if item.startswith("file://") else item
        if path.startswith("/") and os.path.exists(path):
            path = os.path.realpath(path)
            # a local index's pages link to files beside its simple/ tree: bind its parent
            if name.endswith("index-url") and os.path.basename(path) == "simple":
                path = os.path.dirname(path)
            paths.add(path)
with open(sys.argv[1], "w") as f:
    conf.write(f)
with open(sys.argv[2], "w") as f:
    f.writelines(p + "\n" for p in sorted(paths))
PY
# pip's download cache: this machine's own, where .ci/run's install has just put every wheel
# the image needs, so the build downloads none of them again (the build stage that uses it
# is not part of the image); a cache of this script's own where pip has none
pip_cache=$(python3 -m pip cache dir 2>/dev/null) || pip_cache=$WORK/pip-cache
mkdir -p "$pip_cache"
volumes=(-v "$BUILD_CTX/pip.conf:/etc/pip.conf:ro" -v "$pip_cache:/root/.cache/pip")
ca=/etc/ssl/certs/ca-certificates.crt
[ -f "$ca" ] && volumes+=(-v "$ca:$ca:ro")
while read -r p; do
  [ "$p" = "$ca" ] || volumes+=(-v "$p:$p:ro")
done <"$BUILD_CTX/mounts"
say "pip settings for the build: $(grep -c = "$BUILD_CTX/pip.conf") from this machine, $(wc -l <"$BUILD_CTX/mounts") paths bound in, pip's cache $pip_cache"

podman rmi -f "$IMAGE" >/dev/null 2>&1 || true # a kept one of an earlier run
say "podman build --isolation chroot --network host --build-arg BASE_IMAGE=$BASE"
stamp() { while IFS= read -r line; do printf '[%4d s] %s\n' "$(($(date +%s) - T0))" "$line"; done; }
if ! podman build --isolation chroot --network host --format docker --layers=false \
  --build-arg "BASE_IMAGE=$BASE" "${volumes[@]}" -t "$IMAGE" -f Dockerfile "$ROOT" 2>&1 |
  stamp >"$WORK/build.log"; then
  tail -30 "$WORK/build.log" >&2
  die "podman build failed (log: $WORK/build.log)"
fi
size=$(podman image inspect --format '{{.Size}}' "$IMAGE")
say "built $IMAGE ($((size / 1000000)) MB)"

# the image is a runtime one: no test packages, no source tree, and a real health check
healthcheck=$(podman image inspect --format '{{json .HealthCheck}}' "$IMAGE")
[ "$healthcheck" != "null" ] || die "the image has no HEALTHCHECK"
user=$(podman image inspect --format '{{.Config.User}}' "$IMAGE")
workdir=$(podman image inspect --format '{{.Config.WorkingDir}}' "$IMAGE")
mapfile -t envs < <(podman image inspect --format '{{range .Config.Env}}{{println .}}{{end}}' "$IMAGE" | sed '/^$/d')

# --- 4. start it: the image's files under chroot --------------------------------------------
IMAGE_ROOT=$(podman image mount "$IMAGE")
say "image mounted at $IMAGE_ROOT"
for pkg in pytest hypothesis schemathesis playwright ruff mypy setuptools; do
  if compgen -G "$IMAGE_ROOT/app/.venv/lib/python3*/site-packages/$pkg" >/dev/null; then
    die "the runtime image holds $pkg (test packages and the venv's setuptools are left out)"
  fi
done
[ ! -e "$IMAGE_ROOT/app/sim_core" ] || die "the runtime image holds the source tree (/app/sim_core)"
# the image mount is read-only; a container's writable layer is an overlay over it, so is this
rm -rf "$WORK/run" && mkdir -p "$WORK/run/upper" "$WORK/run/work" "$WORK/run/root"
mount -t overlay overlay -o "lowerdir=$IMAGE_ROOT,upperdir=$WORK/run/upper,workdir=$WORK/run/work" \
  "$WORK/run/root"
MOUNT=$WORK/run/root
mount --bind /proc "$MOUNT/proc"
mount --rbind /dev "$MOUNT/dev"
mount --make-rslave "$MOUNT/dev"
uid=$(chroot "$MOUNT" id -u "$user") && gid=$(chroot "$MOUNT" id -g "$user") ||
  die "the image has no user $user"

token=$(python3 -c 'import secrets; print(secrets.token_urlsafe(24))')
port=$(python3 -c 'import socket; s = socket.socket(); s.bind(("127.0.0.1", 0)); print(s.getsockname()[1])')
in_image() { # COMMAND...: run in the image's files, as its user, with its environment
  chroot --userspec="$uid:$gid" "$MOUNT" /usr/bin/env -i HOME=/home/"$user" "${envs[@]}" \
    AUV_PPC_PORT="$port" AUV_PPC_TOKEN="$token" sh -c "cd '$workdir' && exec \"\$@\"" sh "$@"
}
# the HEALTHCHECK's command, as the image has it (CMD form: a JSON list)
mapfile -t check < <(python3 -c 'import json, sys
hc = json.loads(sys.argv[1]); test = hc["Test"]
print(*(test[1:] if test[0] == "CMD" else ["sh", "-c", test[1]]), sep="\n")' "$healthcheck")
healthy() { in_image "${check[@]}" >/dev/null 2>&1; }
if healthy; then die "the HEALTHCHECK (${check[*]}) passes with no service running"; fi

# the image's own CMD, on a free port of this machine (the chroot shares its network)
mapfile -t cmd < <(podman image inspect --format '{{range .Config.Cmd}}{{println .}}{{end}}' "$IMAGE" | sed '/^$/d')
say "starting the image's CMD (${cmd[*]}) on port $port"
in_image "${cmd[@]}" >"$WORK/serve.log" 2>&1 &
SERVER_PID=$!

is_ready() { python3 -c 'import json, sys; sys.exit(0 if json.loads(sys.argv[1])["ready"] is True else 1)' "$1" 2>/dev/null; }
saw_unhealthy=0
for _ in $(seq 600); do
  kill -0 "$SERVER_PID" 2>/dev/null || {
    tail -30 "$WORK/serve.log" >&2
    die "auv-ppc serve exited (log: $WORK/serve.log)"
  }
  h=$(curl -sf "http://127.0.0.1:$port/api/health" || true)
  if [ -n "$h" ]; then
    if is_ready "$h"; then
      break
    fi
    # answering but not ready: the health check must fail now (unless the workers became
    # ready meanwhile, which the health asked again after it says)
    if healthy; then
      h=$(curl -sf "http://127.0.0.1:$port/api/health" || true)
      is_ready "$h" || die "the HEALTHCHECK passed while /api/health said $h"
    else
      saw_unhealthy=1
    fi
  fi
  sleep 0.5
done
[ -n "$h" ] || die "no answer on /api/health in 300 s (log: $WORK/serve.log)"
is_ready "$h" || die "the workers are not ready after 300 s: $h (log: $WORK/serve.log)"
healthy || die "the HEALTHCHECK fails although /api/health says $h"
say "ready: $h"
if [ "$saw_unhealthy" = 1 ]; then
  say "the HEALTHCHECK failed with no service and while the workers warmed up; passes now"
else # the compile cache makes the warm-up short: it may be over before the first poll
  say "the HEALTHCHECK failed with no service running; passes now (the warm-up ended unseen)"
fi

# the image binds every interface, so its API needs the token (AUV_PPC_TOKEN above): without
# it a 401, the health check open; the start URL printed carries it
code=$(curl -s -o /dev/null -w '%{http_code}' "http://127.0.0.1:$port/api/runs")
[ "$code" = 401 ] || die "GET /api/runs without the token answered $code, not 401"
# a token given is never written to the log (issue 25): the start URL shows a placeholder
grep -q "/?token=YOUR_TOKEN" "$WORK/serve.log" || die "the start URL in the log does not show ?token=YOUR_TOKEN"
! grep -q "$token" "$WORK/serve.log" || die "the token given is in the log"
say "without the token the API answers 401; the start URL shows a placeholder, the log no token"

# one run through the REST API, as fast as it goes, until it has finished (with the bearer
# token; state changes also need a JSON content type)
api() { # PATH [curl options...]
  local path=$1
  shift
  curl -sS --fail-with-body -H "Authorization: Bearer $token" "$@" "http://127.0.0.1:$port$path"
}
body='{"preset": "demo-sinusoid", "overrides": {"duration": 5}, "speed": "max"}'
run=$(api /api/runs -H 'Content-Type: application/json' -X POST -d "$body") || die "POST /api/runs: $run"
id=$(python3 -c 'import json, sys; print(json.loads(sys.argv[1])["id"])' "$run")
say "run $id started"
status=""
for _ in $(seq 240); do
  view=$(api "/api/runs/$id") || die "GET /api/runs/$id: $view"
  status=$(python3 -c 'import json, sys; print(json.loads(sys.argv[1])["status"])' "$view")
  case "$status" in queued | running) sleep 0.5 ;; *) break ;; esac
done
[ "$status" = finished ] || die "run $id is $status, not finished: $view (log: $WORK/serve.log)"
api "/api/runs/$id/data.csv" -o "$WORK/run.csv" || die "GET /api/runs/$id/data.csv failed"
say "run $id finished; its CSV export has $(($(grep -vc "^#" "$WORK/run.csv") - 1)) rows (and $(grep -c "^#" "$WORK/run.csv") commented metadata lines)"
control=$(python3 -c 'import json, sys; print(json.loads(sys.argv[1])["control_token"])' "$run")
code=$(api "/api/runs/$id" -X DELETE -H 'Content-Type: application/json' -H "X-Run-Token: $control" \
  -o /dev/null -w '%{http_code}') || die "DELETE /api/runs/$id failed ($code)"
[ "$code" = 204 ] || die "DELETE /api/runs/$id answered $code, not 204"
say "run $id deleted with its control token"
say "PASSED in $(($(date +%s) - T0)) s"
