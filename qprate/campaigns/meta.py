"""``DIR/campaign.json``: what a campaign's output folder holds, for the report and for restarts.

Written by :func:`~qprate.campaigns.driver.run_campaign` (atomically: a temporary file
renamed over the old one): the spec's name and description, the task (name, SHA-256,
phases, control rate), the axes with their values, the gain axes, the stability map's gain
axis, the planned run ids (the report covers exactly these rows of the results) and one
entry per session (start, wall time [s], scheduler, workers, counts). ``qprate campaign
--report-only DIR`` needs nothing else (``docs/campaigns.md``).
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

from ..errors import OutputPathError
from .spec import CampaignSpec

#: The file's name in the output folder.
CAMPAIGN_FILE = "campaign.json"


def read_meta(out: str | Path) -> dict[str, Any]:
    """The contents of ``out/campaign.json``.

    Raises:
        OutputPathError: the file is missing or is no JSON object (not a campaign's folder).
    """
    path = Path(out) / CAMPAIGN_FILE
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError) as exc:
        raise OutputPathError(f"{str(Path(out))!r} is no campaign output folder: {str(path)!r} is missing or "
                              f"unreadable ({exc}); run 'qprate campaign SPEC --out DIR' first", str(path)) from exc
    if not isinstance(data, dict):
        raise OutputPathError(f"{str(path)!r} is no campaign record (not a JSON object)", str(path))
    return data


def _write(out: Path, data: dict[str, Any]) -> None:
    tmp = out / f".{CAMPAIGN_FILE}.tmp"
    tmp.write_text(json.dumps(data, indent=1) + "\n", encoding="utf-8")
    os.replace(tmp, out / CAMPAIGN_FILE)


def write_meta(out: Path, spec: CampaignSpec, run_ids: list[str]) -> None:
    """Record the spec of the current session (earlier sessions are kept); paths as the caller gave them."""
    try:
        sessions = read_meta(out).get("sessions", [])
    except OutputPathError:
        sessions = []
    data = {
        "name": spec.name,
        "description": spec.description,
        "spec": None if spec.path is None else spec.path.as_posix(),
        "out": out.as_posix(),
        "task": spec.task_name,
        "task_ref": spec.task_label,
        "task_sha": spec.task_sha,
        "phases": [list(p) for p in spec.phases],
        "control_rate": spec.control_rate,
        "axes": {k: list(v) for k, v in spec.axes.items()},
        "gains": [{"name": g.name, "phase": g.phase, "components": list(g.components), "values": list(g.values)}
                  for g in spec.gains],
        "stability_gain": spec.stability_gain,
        "retries": spec.retries,
        "batch": spec.batch,
        "runs": len(run_ids),
        "run_ids": run_ids,
        "sessions": sessions,
    }
    _write(out, data)


def append_session(out: Path, session: dict[str, Any]) -> None:
    """Add one session's record."""
    data = read_meta(out)
    data.setdefault("sessions", []).append(session)
    _write(out, data)


__all__ = ["CAMPAIGN_FILE", "append_session", "read_meta", "write_meta"]
