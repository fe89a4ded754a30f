"""The tiny campaign of tests/test_campaigns.py (2 tasks x 2 methods) on a local Ray cluster of a 0-CPU head and
one, then two, 1-CPU worker nodes bound to 127.0.0.1, each in a fresh copy of the project, no faults: the wall
time of `scripts/campaign.py run --ray` on each, and their ratio -> ray_nodes.json beside this file.

    .venv/bin/python results/2026-12-23-campaigns/ray_nodes.py
"""

import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))
from ray.cluster_utils import Cluster  # noqa: E402

from tests.test_campaigns import CAMPAIGN, _copy, _env  # noqa: E402
from vggtdp.machine import describe  # noqa: E402


def run(nodes: int) -> float:
    with tempfile.TemporaryDirectory() as scratch:
        root = _copy(Path(scratch))
        cluster = Cluster(initialize_head=True, head_node_args={"num_cpus": 0, "include_dashboard": False,
                                                               "node_ip_address": "127.0.0.1"})
        for _ in range(nodes):
            cluster.add_node(num_cpus=1, node_ip_address="127.0.0.1")
        cluster.wait_for_nodes()
        env = {**_env(), "RAY_ADDRESS": cluster.address, "RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER": "0"}
        try:
            started = time.monotonic()
            subprocess.run([sys.executable, "scripts/campaign.py", "run", CAMPAIGN, "--ray"], cwd=root, env=env,
                           check=True, capture_output=True)
            return time.monotonic() - started
        finally:
            cluster.shutdown()


def main() -> int:
    one, two = run(1), run(2)
    commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=ROOT, capture_output=True, text=True).stdout.strip()
    out = {"commit": commit, "machine": describe(), "wall_s": {"one_node": round(one, 1), "two_nodes": round(two, 1)},
           "two_over_one": round(two / one, 3), "os_cpus": os.cpu_count()}
    (Path(__file__).with_name("ray_nodes.json")).write_text(json.dumps(out, indent=2) + "\n")
    print(out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
