#!/bin/sh
# The runner of every stage in dvc.yaml (`cmd: scripts/stage.sh python stages/<stage>.py ...`).
#   VGGTDP_RUNNER unset or "host": the command runs as it is (exec: nothing else changes).
#   VGGTDP_RUNNER=container: it runs in the project's image through `scripts/container.sh run`
#   (build the image first: scripts/container.sh build), e.g. `VGGTDP_RUNNER=container dvc repro`.
# An environment variable, not a ${...} in dvc.yaml: DVC interpolates those itself, and the runner must not change
# the stages' lock entries. Inside the image (VGGTDP_IN_CONTAINER, set by the Dockerfile) commands always run as they are.
case "${VGGTDP_RUNNER:-host}" in
  host) exec "$@" ;;
  container)
    [ -z "${VGGTDP_IN_CONTAINER:-}" ] || exec "$@"
    exec "$(dirname "$0")/container.sh" run "$@" ;;
  *) echo "stage.sh: VGGTDP_RUNNER=$VGGTDP_RUNNER is not a runner (host or container)" >&2; exit 2 ;;
esac
