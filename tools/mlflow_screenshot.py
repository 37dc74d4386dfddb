"""The picture docs/mlflow-compare.png: MLflow's compare view of a sweep's runs, one metric's curves
overlaid, taken by headless Chromium. A docs tool, not part of the `luseg` package.

    python tools/mlflow_screenshot.py [RUNS_OR_SWEEP] [--metric val/mIoU] [--out docs/mlflow-compare.png]

RUNS_OR_SWEEP (default: the suite's fixture sweep tests/fixtures/runs/main) is exported with
`luseg track` into a fresh sqlite store in a temporary folder; `mlflow server` serves it; Chromium
(`apt-get install chromium`) opens the compare view of the sweep's runs on METRIC and saves the PNG.
Needs the `track` extra (`pip install -c constraints.txt -e '.[track]'`).

The server listens on 127.0.0.2, a loopback address the MLflow UI does not take for "this machine":
on localhost / 127.0.0.1 it opens its assistant side panel on the first visit, which would cover a
quarter of the picture, and a fresh headless browser is always on its first visit.
"""

from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
import tempfile
import urllib.parse
from pathlib import Path

from servers import free_port, get_json, server

ROOT = Path(__file__).resolve().parent.parent
PAGE_HOST = "127.0.0.2"


def compare_url(base: str, run_ids: list[str], experiment_ids: list[str], metric: str) -> str:
    """MLflow's metric compare page (the route its UI builds in `getMetricPageRoute`)."""

    def q(value: object) -> str:
        return urllib.parse.quote(json.dumps(value, separators=(",", ":")))

    query = (
        f"runs={q(run_ids)}&metric={q(metric)}&experiments={q(experiment_ids)}&plot_metric_keys={q([metric])}"
        "&plot_layout=%7B%7D&x_axis=step&y_axis_scale=linear&line_smoothness=1&show_point=true"
        "&deselected_curves=%5B%5D&last_linear_y_axis_range=%5B%5D"
    )
    return f"{base}/#/metric?{query}"


def screenshot(runs: Path, metric: str, out: Path, size: str) -> None:
    chromium = shutil.which("chromium") or shutil.which("chromium-browser")
    if chromium is None:
        raise SystemExit("chromium not found: apt-get install chromium")
    bins = Path(sys.executable).parent
    with tempfile.TemporaryDirectory() as tmp:
        store = f"sqlite:///{Path(tmp) / 'mlflow.db'}"
        subprocess.run([sys.executable, "-m", "luseg.cli", "track", str(runs), "--mlflow", store], check=True)
        port = free_port(PAGE_HOST)
        base = f"http://{PAGE_HOST}:{port}"
        cmd = [str(bins / "mlflow"), "server", "--backend-store-uri", store, "--host", PAGE_HOST,
               "--port", str(port), "--workers", "1", "--allowed-hosts", f"{PAGE_HOST}:{port},{PAGE_HOST}"]  # fmt: skip
        with server(cmd, f"{base}/health", Path(tmp) / "mlflow-server.log"):
            api = f"{base}/api/2.0/mlflow"
            experiments = get_json(f"{api}/experiments/search", {"max_results": 1000})["experiments"]
            ids = [e["experiment_id"] for e in experiments if e["name"].startswith("luseg/")]
            found = get_json(f"{api}/runs/search", {"experiment_ids": ids, "max_results": 1000})["runs"]
            run_ids = [
                r["info"]["run_id"] for r in found if metric in {m["key"] for m in r["data"]["metrics"]}
            ]
            width, height = size.split("x")
            out.parent.mkdir(parents=True, exist_ok=True)
            subprocess.run(
                [chromium, "--headless", "--no-sandbox", "--disable-gpu", "--hide-scrollbars",
                 f"--window-size={width},{height}", "--virtual-time-budget=30000", f"--screenshot={out}",
                 compare_url(base, run_ids, ids, metric)],
                check=True, capture_output=True,
            )  # fmt: skip
    print(f"wrote {out} ({len(run_ids)} runs, {metric})")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("runs", nargs="?", type=Path, default=ROOT / "tests" / "fixtures" / "runs" / "main")
    parser.add_argument("--metric", default="val/mIoU")
    parser.add_argument("--out", type=Path, default=ROOT / "docs" / "mlflow-compare.png")
    parser.add_argument("--size", default="1600x1000", help="window WIDTHxHEIGHT in pixels")
    args = parser.parse_args()
    screenshot(args.runs, args.metric, args.out.resolve(), args.size)


if __name__ == "__main__":
    main()
