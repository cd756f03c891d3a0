"""The run folder every run writes (`swarm sim`, `swarm run`, `swarm world`, `swarm report`).

``config.json`` (resolved config + link events) before the run; ``metrics.json`` and the figures
from the RunLog after it; ``run.mcap`` is written step by step by ``deploy.runs.recorder``.
"""

from __future__ import annotations

import json
from pathlib import Path

from deploy.runs.metrics import write_metrics
from deploy.runs.write_error import writing


def default_run_dir(prefix: str, config) -> Path:
    """``runs/<prefix>_<fusion>_seed<S>``."""
    return Path("runs") / f"{prefix}_{config.agent.fusion.mode}_seed{config.seed}"


def write_run_config(out_dir: Path, config, events: list) -> Path:
    """Create ``out_dir`` and write ``config.json`` there (OSError if it cannot)."""
    out_dir.mkdir(parents=True, exist_ok=True)
    path = out_dir / "config.json"
    path.write_text(
        json.dumps(
            {"config": config.to_dict(), "link_events": [e.to_dict() for e in events]},
            sort_keys=True,
            indent=2,
        )
        + "\n",
        encoding="utf-8",
    )
    return path


def write_run_outputs(log, out_dir: Path, figures: bool = True) -> dict:
    """metrics.json, the figures (unless ``figures`` is False: RunConfig.figures) and the Foxglove
    layout of a RunLog in ``out_dir``; returns the metrics. WriteError (deploy.runs.write_error)
    names the first file that cannot be written."""
    # lazy imports: matplotlib (about a second) only when the figures are drawn
    from deploy.viewer.layout import write_layout

    metrics = write_metrics(log, out_dir / "metrics.json")
    if figures:
        from deploy.runs.figures import write_figures

        write_figures(log, out_dir)
    with writing(out_dir / "foxglove_layout.json"):
        write_layout(out_dir / "foxglove_layout.json", log.n_robots)
    return metrics
