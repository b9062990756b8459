"""The experiments' results as the answers the issue asks for: summaries per method and budget, the budget each
method needs to reach the paper's error, markdown tables, and plots (matplotlib, the `report` extra)."""

from __future__ import annotations

import json
import os
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import numpy as np

from ichain_cli.experiments.grid import COVERED, PAPER_ERROR_PX

ROW_KEYS = ("method", "steps", "seed", "track", "mean_error_px", "coverage")   # every row has these (docs/cli.md)
LABELS = {"factored": "factored (ichain)", "monolithic": "monolithic inverse", "bc": "behaviour cloning"}


def finished(row: dict[str, Any]) -> bool:
    """Whether a run followed its whole track (a run that stalls near its start has a small error: it is not a win)."""
    return row.get("mean_error_px") is not None and float(row["coverage"]) >= COVERED


def methods_of(rows: list[dict[str, Any]]) -> list[str]:
    return list(dict.fromkeys(r["method"] for r in rows))


def budgets_of(rows: list[dict[str, Any]], key: str = "steps") -> list[int]:
    return sorted({int(r[key]) for r in rows})


def summarise(rows: list[dict[str, Any]], *, key: str = "steps", bundled: bool = True) -> list[dict[str, Any]]:
    """Per method and budget (`key`), over the bundled tracks (or the random ones): the median over seeds of each
    seed's mean tracking error (a run that did not finish its track counts as an infinite error, so a method
    that stalls cannot look accurate), its quartiles, and the share of runs that finished."""
    out = []
    for method in methods_of(rows):
        for budget in budgets_of(rows, key):
            mine = [r for r in rows if r["method"] == method and int(r[key]) == budget and bool(r["bundled"]) == bundled]
            if not mine:
                continue
            per_seed = []
            for seed in sorted({r["seed"] for r in mine}):
                runs = [r for r in mine if r["seed"] == seed]
                per_seed.append(float(np.mean([r["mean_error_px"] if finished(r) else np.inf for r in runs])))
            q1, median, q3 = (_quantile(per_seed, q) for q in (0.25, 0.5, 0.75))
            out.append({"method": method, key: budget, "seeds": len(per_seed), "runs": len(mine),
                        "median_error_px": median, "q1_error_px": q1, "q3_error_px": q3,
                        "finished": sum(finished(r) for r in mine) / len(mine),
                        "errors": [None if not np.isfinite(e) else e for e in per_seed]})
    return out


def _quantile(values: list[float], q: float) -> float | None:
    """The q-quantile (linear between order statistics), None where it is infinite: more than 1 - q of the
    seeds did not finish."""
    ordered = sorted(values)
    at = q * (len(ordered) - 1)
    low, high = ordered[int(np.floor(at))], ordered[int(np.ceil(at))]
    if not (np.isfinite(low) and np.isfinite(high)):
        return None
    return float(low + (high - low) * (at - np.floor(at)))


def budget_to_reach(rows: list[dict[str, Any]], method: str, *, key: str = "steps",
                    threshold: float = PAPER_ERROR_PX) -> int | None:
    """The smallest budget at which `method` reaches `threshold` px on the bundled tracks: every run finished its
    track, and on each bundled track the median over seeds of the mean error is at most `threshold`; None if no
    budget run does."""
    for budget in budgets_of([r for r in rows if r["method"] == method], key):
        mine = [r for r in rows if r["method"] == method and int(r[key]) == budget and r["bundled"]]
        if not mine or not all(finished(r) for r in mine):
            continue
        tracks = sorted({r["track"] for r in mine})
        if all(np.median([r["mean_error_px"] for r in mine if r["track"] == t]) <= threshold for t in tracks):
            return budget
    return None


def _fmt(x: float | None, digits: int = 2) -> str:
    return "-" if x is None else f"{x:.{digits}f}"


def markdown_table(summary: list[dict[str, Any]], key: str, unit: str) -> str:
    """Methods as rows, budgets as columns: median error (quartiles) and the share of runs finished."""
    budgets = sorted({s[key] for s in summary})
    lines = ["| method | " + " | ".join(_count(b, unit) for b in budgets) + " |",
             "|---|" + "---|" * len(budgets)]
    for method in dict.fromkeys(s["method"] for s in summary):
        cells = []
        for b in budgets:
            s = next((s for s in summary if s["method"] == method and s[key] == b), None)
            if s is None:
                cells.append("")
                continue
            # an upper quartile past the seeds that finished is unbounded
            spread = f" ({_fmt(s['q1_error_px'])}-{_fmt(s['q3_error_px']) if s['q3_error_px'] is not None else 'inf'})" \
                if s["seeds"] > 1 and s["median_error_px"] is not None else ""
            cells.append(f"{_fmt(s['median_error_px'])}{spread}, {100 * s['finished']:.0f}%")
        lines.append(f"| {LABELS.get(method, method)} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def plot(summary: list[dict[str, Any]], key: str, xlabel: str, title: str, path: Path, *, log_x: bool) -> Path | None:
    """Median error against budget per method (quartiles shaded; a budget where a seed did not finish shows its
    median only if that is finite) with the paper's error dashed, and the share of runs finished below.
    None where matplotlib is missing (the `report` extra)."""
    try:
        import matplotlib
        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
        from matplotlib.ticker import FuncFormatter, NullFormatter
    except ImportError:
        return None
    fig, (top, bottom) = plt.subplots(2, 1, figsize=(7, 6), sharex=True, gridspec_kw={"height_ratios": [3, 1.3]})
    for method in dict.fromkeys(s["method"] for s in summary):
        mine = [s for s in summary if s["method"] == method]
        x = np.array([s[key] for s in mine], dtype=float)
        med = np.array([np.nan if s["median_error_px"] is None else s["median_error_px"] for s in mine])
        lo = np.array([np.nan if s["q1_error_px"] is None else s["q1_error_px"] for s in mine])
        hi = np.array([np.nan if s["q3_error_px"] is None else s["q3_error_px"] for s in mine])
        line, = top.plot(x, med, marker="o", label=LABELS.get(method, method))
        top.fill_between(x, lo, hi, color=line.get_color(), alpha=0.2)
        bottom.plot(x, [100 * s["finished"] for s in mine], marker="o", color=line.get_color())
    top.axhline(PAPER_ERROR_PX, color="black", linestyle="--", linewidth=1, label=f"paper, Sect. 5.1 ({PAPER_ERROR_PX} px)")
    top.set_yscale("log")
    top.set_ylabel("mean tracking error, px\n(median over seeds)")
    top.set_title(title)
    top.legend(fontsize=8)
    top.grid(True, which="both", alpha=0.3)
    bottom.set_ylabel("runs finished, %")
    bottom.set_ylim(-5, 105)
    bottom.set_xlabel(xlabel)
    bottom.grid(True, alpha=0.3)
    plain = FuncFormatter(lambda v, _: f"{v:g}")
    top.yaxis.set_major_formatter(plain)
    low, high = top.get_ylim()
    # minor ticks labelled only where the axis spans little more than a decade, or their labels overlap
    top.yaxis.set_minor_formatter(plain if high / max(low, 1e-12) < 30 else NullFormatter())
    if log_x:
        bottom.set_xscale("log")
    budgets = sorted({s[key] for s in summary})
    bottom.set_xticks(budgets)
    bottom.xaxis.set_major_formatter(plain)
    bottom.xaxis.set_minor_formatter(NullFormatter())
    fig.tight_layout()
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp.png")
    fig.savefig(tmp, dpi=110)
    plt.close(fig)
    os.replace(tmp, path)
    return path


def write_text(path: Path, text: str) -> None:
    """Atomically: a reader never sees half a file."""
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    tmp.write_text(text, encoding="utf-8")
    os.replace(tmp, path)


def payload(experiment: str, rows: list[dict[str, Any]], **extra: Any) -> dict[str, Any]:
    """What `--json` prints and `<experiment>.json` holds (docs/cli.md)."""
    return {"experiment": experiment, **extra, "rows": rows}


def rows_of(path: Path) -> tuple[str, list[dict[str, Any]], dict[str, Any]]:
    data = json.loads(path.read_text(encoding="utf-8"))
    extra = {k: v for k, v in data.items() if k not in ("experiment", "rows")}
    return data["experiment"], data["rows"], extra


EXPERIMENTS = {
    # name: (budget key, its unit in tables, x label, log x)
    "sample-efficiency": ("steps", "steps", "demonstration steps (control steps of data)", True),
    "transfer": ("logs", "logs", "new logs on the changed game (100 steps each)", False),
}


def results_stem(experiment: str, extra: dict[str, Any]) -> str:
    """The name of an experiment's files: `sample-efficiency`, `transfer-rotated` (one set per change)."""
    return experiment + (f"-{extra['change']}" if extra.get("change") else "")


def _count(n: int, unit: str) -> str:
    return f"{n} {unit[:-1] if n == 1 and unit.endswith('s') else unit}"


def report(experiment: str, rows: list[dict[str, Any]], out: Path, extra: dict[str, Any]) -> dict[str, Any]:
    """Write `<stem>.json`, `.md` (tables and answers) and `.png` into `out` (`results_stem`); the summary and
    the answers."""
    key, unit, xlabel, log_x = EXPERIMENTS[experiment]
    stem = results_stem(experiment, extra)
    out.mkdir(parents=True, exist_ok=True)
    write_text(out / f"{stem}.json", json.dumps(payload(experiment, rows, **extra), indent=1, default=str) + "\n")
    bundled, random = summarise(rows, key=key), summarise(rows, key=key, bundled=False)
    reach = {m: budget_to_reach(rows, m, key=key) for m in methods_of(rows)}
    title = "car game: tracking error against data" if experiment == "sample-efficiency" else \
        f"car game changed ({extra.get('change')}): tracking error against new logs"
    picture = plot(bundled, key, xlabel, title + " (bundled tracks)", out / f"{stem}.png", log_x=log_x)
    lines = [f"# {stem}", "", f"Regenerate: `{extra.get('command', 'ichain experiment ' + experiment)}`", ""]
    if extra.get("partial"):
        lines += [f"**Partial**: the run was cut short; these are its first {len(rows)} rows.", ""]
    if picture is not None:
        lines += [f"![{stem}]({picture.name})", ""]
    lines += ["Median over seeds of the mean tracking error on the bundled tracks, px (quartiles), and the share of "
              "runs that finished their track; a run that did not finish counts as an infinite error.", "",
              markdown_table(bundled, key, unit), ""]
    if random:
        lines += ["Random tracks (`plan.tracks.random_track`, smooth and polyline):", "",
                  markdown_table(random, key, unit), ""]
    lines += [f"{unit.capitalize()} needed to reach the paper's {PAPER_ERROR_PX} px on every bundled track (every run "
              "finished, median over seeds per track):", ""]
    most = max(budgets_of(rows, key))
    lines += [f"- {LABELS.get(m, m)}: " + (_count(b, unit) if b is not None else f"not reached within {_count(most, unit)}")
              for m, b in reach.items()]
    write_text(out / f"{stem}.md", "\n".join(lines) + "\n")
    return {"summary": bundled, "summary_random": random, "reach": reach,
            "plot": str(picture) if picture is not None else None, "table": str(out / f"{stem}.md")}


def check_rows(rows: Iterable[dict[str, Any]], experiment: str) -> list[str]:
    """What is missing from an experiment's rows (`report` on a hand-edited file): each needs ROW_KEYS, whether
    its track is bundled, and the experiment's budget (transfer: `logs`)."""
    needed = (*ROW_KEYS, "bundled", EXPERIMENTS[experiment][0])
    return [f"row {k}: no {key}" for k, row in enumerate(rows) for key in dict.fromkeys(needed) if key not in row]


__all__ = ["EXPERIMENTS", "ROW_KEYS", "budget_to_reach", "check_rows", "finished", "markdown_table", "payload", "plot",
           "report", "results_stem", "rows_of", "summarise"]
