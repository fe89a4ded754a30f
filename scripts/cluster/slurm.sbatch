#!/usr/bin/env bash
# A campaign on a Slurm allocation: a Ray head on the first node, a Ray worker on every node, then the campaign's
# driver on the head (vggtdp/cluster.py). The project folder must be on a filesystem every node sees at the same
# path (the stages' stores, models and DVC cache live there); MLflow goes to an `mlflow server` on the head.
#
#   sbatch --nodes 4 --cpus-per-task 16 --gpus-per-node 1 scripts/cluster/slurm.sbatch campaigns/ten-task.yaml
#
# Everything below is plain shell on SLURM_* variables, so it also runs outside Slurm with them set by hand
# (tests/test_cluster_launchers.py runs it on one machine).
#SBATCH --job-name=vggtdp-campaign
#SBATCH --ntasks-per-node=1
#SBATCH --exclusive
set -euo pipefail
CAMPAIGN=${1:?usage: slurm.sbatch campaigns/<name>.yaml [campaign.py run options]}
shift
cd "${SLURM_SUBMIT_DIR:-$(dirname "$0")/../..}"
VENV=${VGGTDP_VENV:-$PWD/.venv}
SRUN=${VGGTDP_SRUN:-srun}              # VGGTDP_SRUN=env: run the per-node commands here (no Slurm)
RAY_PORT=${VGGTDP_RAY_PORT:-6379}
MLFLOW_PORT=${VGGTDP_MLFLOW_PORT:-5000}
CPUS=${SLURM_CPUS_PER_TASK:-$(nproc)}
GPUS=${SLURM_GPUS_PER_NODE:-0}
HEAD=$(scontrol show hostnames "$SLURM_JOB_NODELIST" 2>/dev/null | head -n 1 || true)
HEAD=${HEAD:-${SLURM_JOB_NODELIST%%,*}}
HEAD_IP=${VGGTDP_HEAD_IP:-$(getent hosts "$HEAD" | awk '{print $1; exit}')}
HEAD_IP=${HEAD_IP:-127.0.0.1}
export RAY_ADDRESS="$HEAD_IP:$RAY_PORT"
export MLFLOW_TRACKING_URI=${MLFLOW_TRACKING_URI:-http://$HEAD_IP:$MLFLOW_PORT}

# Ray's token authentication (on by default) needs one token on the head, every worker and the driver: unless the
# caller gives one (RAY_AUTH_TOKEN, RAY_AUTH_TOKEN_PATH), a fresh one for this job in the project folder, which every
# node sees; srun passes the variable on
TOKEN_FILE=""
if [ -z "${RAY_AUTH_TOKEN:-}${RAY_AUTH_TOKEN_PATH:-}" ]; then
  TOKEN_FILE="$PWD/ray-auth-token.$$"
  (umask 077 && "$VENV/bin/python" -c "import secrets; print(secrets.token_hex(32))" > "$TOKEN_FILE")  # as Ray makes one
  export RAY_AUTH_TOKEN_PATH="$TOKEN_FILE"
fi

echo "campaign $CAMPAIGN: head $HEAD ($HEAD_IP), ${SLURM_JOB_NUM_NODES:-1} nodes of $CPUS CPUs and $GPUS GPUs"
"$VENV/bin/mlflow" server --backend-store-uri "sqlite:///$PWD/mlflow.db" --host "$HEAD_IP" --port "$MLFLOW_PORT" \
    --allowed-hosts "$HEAD_IP:$MLFLOW_PORT,$HEAD_IP,${HEAD}:$MLFLOW_PORT,localhost:$MLFLOW_PORT" \
    > "mlflow-server.$$.log" 2>&1 &
MLFLOW_PID=$!
"$VENV/bin/ray" start --head --node-ip-address "$HEAD_IP" --port "$RAY_PORT" --num-cpus 0 --num-gpus 0 \
    --include-dashboard false --disable-usage-stats
# one worker per node (the head node's included), each with the node's CPUs and GPUs; --block keeps it in the job
$SRUN ${VGGTDP_SRUN_ARGS:---nodes "${SLURM_JOB_NUM_NODES:-1}" --ntasks-per-node 1} \
    "$VENV/bin/ray" start --address "$RAY_ADDRESS" --num-cpus "$CPUS" --num-gpus "$GPUS" --block \
    --disable-usage-stats > "ray-workers.$$.log" 2>&1 &
WORKERS_PID=$!
cleanup() {
  "$VENV/bin/ray" stop --force > /dev/null 2>&1 || true
  kill "$WORKERS_PID" "$MLFLOW_PID" 2> /dev/null || true
  [ -z "$TOKEN_FILE" ] || rm -f "$TOKEN_FILE"
}
trap cleanup EXIT
joined=no
for _ in $(seq 60); do  # the workers register with the head
  if "$VENV/bin/python" -c "import ray, sys; ray.init(address='$RAY_ADDRESS', log_to_driver=False); \
sys.exit(0 if ray.cluster_resources().get('CPU', 0) > 0 else 1)" 2> /dev/null; then joined=yes; break; fi
  sleep 2
done
if [ "$joined" != yes ]; then
  echo "slurm.sbatch: no Ray worker joined the head at $RAY_ADDRESS in 120 s; see ray-workers.$$.log" >&2
  exit 1
fi
"$VENV/bin/python" scripts/campaign.py run "$CAMPAIGN" --ray --address "$RAY_ADDRESS" "$@"
