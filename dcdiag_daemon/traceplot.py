"""``replay --plot FILE.png``: per drive, each detector's statistic against its threshold over time.

The first panel of a drive is eq. 19's value against gamma (the identifiability
detector's statistic); below it every other detector's statistic against its
``threshold()``.  Where the panel's own fault is active it is shaded red,
where another is, grey; a value far below the threshold (a stalled step's
-inf) is a cross at the panel's foot.  Needs matplotlib.
"""

from __future__ import annotations

import math

from .trace import StepTrace


def fault_spans(times: list[float], active: list[bool]) -> list[tuple[float, float]]:
    """(start, end) of each run of steps with ``active`` true."""
    spans: list[tuple[float, float]] = []
    start = None
    for t, active in zip(times, active):
        if active and start is None:
            start = t
        elif not active and start is not None:
            spans.append((start, t))
            start = None
    if start is not None:
        spans.append((start, times[-1]))
    return spans


def plot_trace(path: str, trace: StepTrace) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    assert trace.series is not None, "a StepTrace made with keep=True"
    panels = [(d, i, label, det) for d, (drive, labels) in enumerate(zip(trace.drives, trace.labels))
              for i, (label, det) in enumerate(zip(labels, drive.diagnosis.detectors))]
    fig, axes = plt.subplots(len(panels), 1, figsize=(10, 2.2 * len(panels) + 0.6), squeeze=False, sharex=True)
    first = min((s["time"][0] for s in trace.series if s["time"]), default=0.0)
    for ax, (d, i, label, detector) in zip(axes[:, 0], panels):
        series, drive = trace.series[d], trace.drives[d]
        times = [t - first for t in series["time"]]
        values = series[label]
        finite = [v if math.isfinite(v) else math.nan for v in values]
        ax.plot(times, finite, lw=0.8, color="tab:blue", label="eq. 19 value" if i == 0 else f"{label} statistic")
        threshold = detector.threshold()
        if not math.isnan(threshold):
            ax.axhline(threshold, color="tab:red", lw=1.0, ls="--",
                       label=f"gamma = {threshold:g}" if i == 0 else f"threshold {threshold:g}")
        shown = [v for v in finite if not math.isnan(v)]
        if shown and not math.isnan(threshold):
            # around the threshold: a value far below it (a stall's approach) is drawn at the foot
            top = max(max(shown), threshold)
            bottom = max(min(shown), threshold - 2.0 * max(top - threshold, abs(threshold), 1e-9))
            ax.set_ylim(bottom - 0.05 * (top - bottom), top + 0.05 * (top - bottom))
        foot = ax.get_ylim()[0]
        below = [t for t, v in zip(times, values) if v < foot]
        if below:
            ax.plot(below, [foot] * len(below), "x", color="tab:red", ms=4,
                    label="-inf (stalled) or below" if i == 0 else "below")
        kind = detector.kind.label
        own = [kind in f.split("+") for f in series["faults"]]
        other = [bool(f) and not o for f, o in zip(series["faults"], own)]
        for n, (start, end) in enumerate(fault_spans(times, own)):
            ax.axvspan(start, end, color="tab:red", alpha=0.18, lw=0, label=f"{kind} active" if n == 0 else None)
        for n, (start, end) in enumerate(fault_spans(times, other)):
            ax.axvspan(start, end, color="0.5", alpha=0.15, lw=0, label="another fault active" if n == 0 else None)
        ax.set_title(f"{drive.profile.name} (node {drive.profile.node_id}): {label}", fontsize=9, loc="left")
        ax.legend(fontsize=7, loc="upper right")
        ax.tick_params(labelsize=8)
    axes[-1, 0].set_xlabel("s from the first step")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
