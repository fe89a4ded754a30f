"""The project's image: built with scripts/container.sh, one pipeline stage run in it gives the host's outputs.

Opt-in: it builds an image (minutes, network for pip), so it runs only with VGGTDP_CONTAINER_TESTS=1 and a
container engine (a docker whose `docker info` works, or podman), and skips, saying why, otherwise; the project's
test command (scripts/test.sh) and CI therefore never build images. Run it with
`VGGTDP_CONTAINER_TESTS=1 scripts/test.sh -m container`. A rerun reuses the image when its build inputs
(Dockerfile, .dockerignore, pyproject.toml, constraints.txt) are unchanged (`scripts/container.sh build` skips).
"""

import hashlib
import json
import os
import subprocess
from pathlib import Path

import pytest

from tests.test_pipeline import ROOT, _run, project  # noqa: F401  (project: the tiny-params git copy fixture)

pytestmark = pytest.mark.container


@pytest.fixture(scope="module")
def image():
    if os.environ.get("VGGTDP_CONTAINER_TESTS") != "1":
        pytest.skip("container tests are opt-in: set VGGTDP_CONTAINER_TESTS=1 to build and run the image")
    engine = subprocess.run([str(ROOT / "scripts" / "container.sh"), "engine"], capture_output=True, text=True)
    if engine.returncode != 0:
        pytest.skip(engine.stderr.strip().removeprefix("container.sh: ") or "no container engine")
    build = subprocess.run([str(ROOT / "scripts" / "container.sh"), "build"], cwd=ROOT, capture_output=True, text=True)
    assert build.returncode == 0, f"scripts/container.sh build failed:\n{build.stdout[-4000:]}\n{build.stderr[-4000:]}"
    return engine.stdout.strip()


def _timeless(value):
    """Metadata without the run's own speed and wall time, which differ between any two runs."""
    if isinstance(value, dict):
        return {k: _timeless(v) for k, v in value.items() if not (k == "wall_s" or k.endswith("_per_s"))}
    return [_timeless(v) for v in value] if isinstance(value, list) else value


def _tree_sha256(path: Path) -> dict[str, str]:
    """sha256 of every file of a zarr store: the chunks' bytes, and each zarr.json without timings."""
    def digest(f: Path) -> str:
        data = f.read_bytes()
        if f.name == "zarr.json":
            data = json.dumps(_timeless(json.loads(data)), sort_keys=True).encode()
        return hashlib.sha256(data).hexdigest()
    return {str(f.relative_to(path)): digest(f) for f in sorted(path.rglob("*")) if f.is_file()}


def test_a_stage_in_the_image_writes_what_it_writes_on_the_host(image, project):
    copy, env = project
    env = {**env, "PYTHONPATH": str(copy)}  # the copy's vggtdp on the host too (as in the image), not an editable install's
    store = copy / "data" / "demos" / "reach-v3.zarr"
    _run(["dvc", "repro", "demos@reach-v3"], copy, env)
    host = _tree_sha256(store)
    assert host and any(name.startswith("data/rgb/") for name in host)

    out = _run(["dvc", "repro", "-f", "demos@reach-v3"], copy, {**env, "VGGTDP_RUNNER": "container"})
    assert "Running stage 'demos@reach-v3'" in out
    assert _tree_sha256(store) == host, f"the store written in the image ({image}) differs from the host's"
    assert all(f.stat().st_uid == os.getuid() for f in store.rglob("*")), "outputs not owned by the caller"
    assert "up to date" in _run(["dvc", "status", "demos@reach-v3"], copy, env).lower()
