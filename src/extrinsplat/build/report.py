"""What a build made and what it cost: BuildResult, the timing table and the peak memory."""

from __future__ import annotations

import resource
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from extrinsplat.build.manifest import _Run, write_json

# the steps of the timing table, in the order the data flows; the rest of the time is "other"
REPORT_ORDER = (
    "masks (SAM)",
    "association",
    "matching (contributions)",
    "grouping + neutral points",
    "key views",
    "VLM",
    "encoding",
    "contact sheet",
    "I/O",
)


@dataclass
class BuildResult:
    """What build_scene_index made.

    Parameters
    ----------
    out_dir : Path
        The output folder.
    index : ExtrinsicIndex
        The index (also in out_dir/index.npz).
    groups : ObjectGroups
        The objects (also in out_dir/groups.npz).
    hypotheses : dict
        {object id: [nouns]}.
    failures : list
        The objects whose VLM answer failed (with allow_missing).
    seconds : dict
        Seconds per step of the report (REPORT_ORDER).
    status : dict
        Per stage what it did, or "skipped (done)".
    peak_rss_mb : float
        Peak resident memory of the process, MiB.
    """

    out_dir: Path
    index: Any
    groups: Any
    hypotheses: dict
    failures: list
    seconds: dict
    status: dict
    peak_rss_mb: float

    @property
    def index_path(self) -> Path:
        """out_dir / "index.npz"."""
        return self.out_dir / "index.npz"


def peak_rss_mb() -> float:
    """Peak resident memory of this process so far.

    Returns
    -------
    float
        MiB (from getrusage, which gives kB on Linux and bytes on macOS).
    """
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return peak / (1024 * 1024) if sys.platform == "darwin" else peak / 1024


def write_report(run: _Run, result: BuildResult, total: float) -> None:
    """Write OUT/timings.json and log the timing table.

    Parameters
    ----------
    run : _Run
        The build.
    result : BuildResult
        Its result (seconds, status, peak memory).
    total : float
        Wall-clock seconds of the whole build; what the steps do not account for is "other".
    """
    steps = {k: result.seconds.get(k, 0.0) for k in REPORT_ORDER if k in result.seconds}
    other = total - sum(steps.values())
    report = {
        "seconds": steps,
        "other": max(0.0, other),
        "total": total,
        "peak_rss_mb": result.peak_rss_mb,
        "status": result.status,
    }
    write_json(run.path("timings.json"), report)
    for line in format_report(report):
        run.log(line)


def format_report(report: dict) -> list[str]:
    """The lines of the printed timing table.

    Parameters
    ----------
    report : dict
        timings.json's content: "seconds" {step: s}, "other", "total", "peak_rss_mb" and
        optionally "status" {stage: what it did}.

    Returns
    -------
    list of str
        A header, one line per step with its share of the total, other, total, the peak memory
        and one line per stage status.
    """
    total = report["total"] or 1e-9
    lines = [f"{'step':<28} {'seconds':>9} {'share':>6}"]
    for step, s in report["seconds"].items():
        lines.append(f"{step:<28} {s:>9.2f} {100 * s / total:>5.1f}%")
    lines.append(f"{'other':<28} {report['other']:>9.2f} {100 * report['other'] / total:>5.1f}%")
    lines.append(f"{'total':<28} {report['total']:>9.2f}")
    lines.append(f"peak memory {report['peak_rss_mb']:.0f} MiB")
    for stage, what in report.get("status", {}).items():
        lines.append(f"  {stage}: {what}")
    return lines
