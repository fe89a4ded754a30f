"""The MLflow UI in a real browser: a small store written through vggtdp.tracking (two stage runs with params,
a metric history and the eval run's episode table), served by `mlflow ui`, read by headless Chromium at the
URLs vggtdp.tracking.ui_url gives. The experiment opens on its runs (not MLflow 3's GenAI overview), charts
the metric and shows the table. Needs Debian's chromium (scripts/bootstrap.sh installs it)."""

import os
import re
import shutil
import signal
import socket
import subprocess
import sys
import time
import urllib.request

import pytest

from vggtdp.tracking import ui_url

pytestmark = [pytest.mark.browser,
              pytest.mark.skipif(shutil.which("chromium") is None,
                                 reason="needs Chromium: apt-get install chromium (scripts/bootstrap.sh does)")]

STAGES = ("train@state-reach-v3", "eval@state-reach-v3")
STORE = """import sys
import mlflow
from vggtdp.config import TrackingConfig
from vggtdp.tracking import log_rows, stage_run
for stage in sys.argv[2:]:
    with stage_run(stage, TrackingConfig(uri=sys.argv[1]), params={"method": "state", "task": "reach-v3"},
                   inputs=[]) as run:
        for step in range(5):
            mlflow.log_metric("loss", 1 / (step + 1), step=step)
        if stage.startswith("eval@"):
            log_rows([{"seed": 1000, "success": True, "success_step": 40}, {"seed": 1001, "success": False}],
                     "episodes.json")
            print(run.info.experiment_id, run.info.run_id)
"""


@pytest.fixture(scope="module")
def served(tmp_path_factory):
    """(server URL, experiment id, the eval run's id) of `mlflow ui` on a free port over a new store."""
    root = tmp_path_factory.mktemp("mlflow_ui")
    uri = f"sqlite:///{root / 'mlflow.db'}"
    # a child process, so the store's artifacts land in its cwd and MLflow's exported URI stays out of the tests
    env = {k: v for k, v in os.environ.items() if k != "MLFLOW_TRACKING_URI"} | {"MLFLOW_DISABLE_TELEMETRY": "true",
        "MLFLOW_SERVER_ENABLE_JOB_EXECUTION": "false"}  # its GenAI job runner: 8 more processes, slow to stop
    written = subprocess.run([sys.executable, "-c", STORE, uri, *STAGES], cwd=root, env=env, capture_output=True,
                             text=True, timeout=300)
    assert written.returncode == 0, written.stderr
    experiment_id, run_id = written.stdout.split()
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    server = subprocess.Popen([os.path.join(os.path.dirname(sys.executable), "mlflow"), "ui", "--backend-store-uri",
                               uri, "--host", "127.0.0.1", "--port", str(port), "--workers", "1"], cwd=root, env=env,
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    url = f"http://127.0.0.1:{port}"
    try:
        deadline = time.monotonic() + 180
        while True:
            try:
                urllib.request.urlopen(f"{url}/health", timeout=5)
                break
            except OSError:
                assert server.poll() is None and time.monotonic() < deadline, "mlflow ui did not come up"
                time.sleep(1)
        yield url, experiment_id, run_id
    finally:
        os.killpg(server.pid, signal.SIGTERM)  # the server and the workers it started
        server.wait(timeout=60)


def page(url: str, profile, until: str, tries: int = 3) -> tuple[str, str]:
    """(DOM, visible text) of `url` once headless Chromium has run its scripts, each time with a fresh profile:
    nothing remembered from an earlier visit decides what opens. Under a virtual time budget Chromium draws no
    frames unless told to run every compositor stage first, and the charts view plots a chart only once it has
    been drawn on screen (measured: without the flag 9 of 12 visits plotted nothing, with it 18 of 18 plotted).
    A visit can still end early on a loaded machine, so it loads again until `until` shows, `tries` times."""
    for attempt in range(tries):
        dom = subprocess.run(["chromium", "--headless", "--no-sandbox", "--disable-gpu",
                              f"--user-data-dir={profile}/{attempt}", "--window-size=1600,1200",
                              "--run-all-compositor-stages-before-draw", "--virtual-time-budget=30000", "--dump-dom",
                              url],
                             capture_output=True, text=True, timeout=180).stdout
        text = re.sub(r"\s+", " ", re.sub(r"<[^>]+>", " ", re.sub(r"<(script|style)\b.*?</\1>", " ", dom, flags=re.S)))
        if until in text:
            break
    return dom, text


def test_the_experiment_opens_on_its_runs_with_a_metric_chart_and_the_episode_table(served, tmp_path):
    url, experiment_id, run_id = served
    _, runs = page(ui_url(experiment_id, url), tmp_path / "runs", until="2 matching runs")
    assert runs.startswith(" Runs - Experiment") and "Send your first trace" not in runs, runs[:500]
    assert all(stage in runs for stage in STAGES), runs[:1000]

    dom, charts = page(ui_url(experiment_id, url) + "&compareRunsMode=CHART", tmp_path / "charts", until="(loss)")
    assert "Model metrics (1)" in charts and "train@state-reach-v3 (loss)" in charts, charts[:1000]
    assert 'class="main-svg"' in dom  # the plotted chart

    _, artifact = page(ui_url(experiment_id, url, page=f"runs/{run_id}/artifacts/episodes.json"), tmp_path / "run",
                       until="1000 true 40")
    assert "eval@state-reach-v3" in artifact and "View as table" in artifact, artifact[:1000]
    assert "seed success success_step 1000 true 40 1001 false" in artifact, artifact[:1000]
