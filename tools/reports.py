"""Evaluation reports: the JSON rows, the Markdown table and the PNG plots."""

from __future__ import annotations

import json
from collections import Counter, defaultdict
from pathlib import Path
from typing import Any

import numpy as np

from tabow.streamer.file_writes import replace_text

from .evaluation import MethodRun, timing_note


def aggregate(runs: list[MethodRun]) -> list[dict[str, Any]]:
    """One row per (method, subset): accuracy mean/std over runs, the other figures averaged.

    The std is the population standard deviation over the runs (``np.std``, ddof 0: divided by their number,
    not by one less), as the README's "mean ± std" figures were made.  ``map_chi2_unguided`` (:class:`MethodRun`)
    is in the rows of the methods whose runs have it.
    """
    groups: dict[tuple[str, str], list[MethodRun]] = defaultdict(list)
    for run in runs:
        groups[(run.method, run.subset)].append(run)
    rows = []
    for (method, subset), group in groups.items():
        accuracy = np.asarray([r.accuracy for r in group])
        rows.append({
            "method": method,
            "subset": subset,
            "accuracy": {"mean": float(accuracy.mean()), "std": float(accuracy.std()),
                         "runs": [float(a) for a in accuracy]},
            "map": float(np.mean([r.map for r in group])),
            "precision_at_10": float(np.mean([r.precision_at_10 for r in group])),
            **({"map_chi2_unguided": float(np.mean([r.map_chi2_unguided for r in group]))}
               if all(r.map_chi2_unguided is not None for r in group) else {}),
            "fit_s": float(np.mean([r.fit_s for r in group])),
            "predict_s": float(np.mean([r.predict_s for r in group])),
            "timing": timing_note(method),
            "params": [r.params for r in group],
        })
    return rows


def write_json(path: str | Path, dataset: str, protocol: str, rows: list[dict], config: dict) -> None:
    """The evaluation JSON: dataset, protocol, config and result rows."""
    payload = {"dataset": dataset, "protocol": protocol, "config": config, "results": rows}
    replace_text(path, json.dumps(finite(payload), indent=2, default=_jsonable, allow_nan=False))


def finite(value: Any) -> Any:
    """``value`` with every NaN or infinity (a measurement of nothing: no validation fold, no detection) as
    None, in its dicts, lists and tuples, so the JSON written of it is standard JSON, which has no NaN."""
    if isinstance(value, dict):
        return {k: finite(v) for k, v in value.items()}
    if isinstance(value, np.ndarray):
        return finite(value.tolist())
    if isinstance(value, (list, tuple)):
        return [finite(v) for v in value]
    if isinstance(value, (float, np.floating)) and not np.isfinite(value):
        return None
    return value


def _jsonable(value):
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    raise TypeError(f"not JSON serialisable: {type(value).__name__}")


def markdown_table(rows: list[dict]) -> str:
    """Methods down, subsets across: accuracy % mean ± std (and mAP)."""
    subsets = list(dict.fromkeys(r["subset"] for r in rows))
    methods = list(dict.fromkeys(r["method"] for r in rows))
    cell = {(r["method"], r["subset"]): r for r in rows}
    header = "| method | " + " | ".join(f"{s} acc % | {s} mAP" for s in subsets) + " |"
    lines = [header, "|" + "---|" * (1 + 2 * len(subsets))]
    for method in methods:
        parts = []
        for subset in subsets:
            r = cell.get((method, subset))
            if r is None:
                parts += ["", ""]
                continue
            acc = r["accuracy"]
            spread = f" ± {100 * acc['std']:.1f}" if len(acc["runs"]) > 1 else ""
            parts += [f"{100 * acc['mean']:.1f}{spread}", f"{r['map']:.3f}"]
        lines.append(f"| {method} | " + " | ".join(parts) + " |")
    return "\n".join(lines)


def pyplot():
    """matplotlib.pyplot on the Agg backend (plots are files; no display needed), imported when first plotted."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def save_figure(fig: Any, path: Path) -> Path:
    """Lay out, write (100 dpi) and close ``fig``."""
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    pyplot().close(fig)
    return path


def write_plots(directory: str | Path, runs: list[MethodRun], prefix: str) -> list[Path]:
    """Confusion matrices (first run of each method × subset, its seed named in title and file when the
    subset ran at several) and mean precision-recall curves."""
    plt = pyplot()
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    written = []
    seen = set()
    n_runs = Counter((run.method, run.subset) for run in runs)
    for run in runs:
        key = (run.method, run.subset)
        if key in seen:
            continue
        seen.add(key)
        which, stem = "", ""
        if n_runs[key] > 1:  # e.g. hdm05 --protocol random: one split per seed, this plot of the first
            which, stem = f" seed {run.seed} (1 of {n_runs[key]} runs)", f"-seed{run.seed}"
        classes = sorted(set(run.y_true) | set(run.y_pred))
        index = {c: i for i, c in enumerate(classes)}
        matrix = np.zeros((len(classes), len(classes)), dtype=int)
        for t, p in zip(run.y_true, run.y_pred):
            matrix[index[t], index[p]] += 1
        fig, ax = plt.subplots(figsize=(6, 5))
        ax.imshow(matrix, cmap="Blues")
        if len(classes) <= 20:  # counts stay legible
            for (i, j), count in np.ndenumerate(matrix):
                if count:
                    ax.text(j, i, str(count), ha="center", va="center", fontsize=6,
                            color="white" if count > matrix.max() / 2 else "black")
        ax.set_xticks(range(len(classes)), classes, rotation=90, fontsize=6)
        ax.set_yticks(range(len(classes)), classes, fontsize=6)
        ax.set_xlabel("predicted")
        ax.set_ylabel("true")
        ax.set_title(f"{run.method} {run.subset}{which}: {100 * run.accuracy:.1f} %")
        name = f"{_plot_stem(prefix, run.subset)}-{run.method}{stem}-confusion.png"
        written.append(save_figure(fig, directory / name))
    curves: dict[str, list] = defaultdict(list)
    for run in runs:
        if run.pr_curve is not None:
            curves[run.subset].append(run)
    for subset, subset_runs in curves.items():
        fig, ax = plt.subplots(figsize=(6, 5))
        by_method: dict[str, list] = defaultdict(list)
        for run in subset_runs:
            by_method[run.method].append(run.pr_curve[1])
        for method, precisions in by_method.items():
            ax.plot(subset_runs[0].pr_curve[0], np.mean(precisions, axis=0), label=method)
        ax.set_xlabel("recall")
        ax.set_ylabel("precision")
        most = max(len(p) for p in by_method.values())
        ax.set_title(f"{prefix} {subset}: retrieval precision-recall" + (f", mean of {most} runs" if most > 1 else ""))
        ax.legend(fontsize=6)
        written.append(save_figure(fig, directory / f"{_plot_stem(prefix, subset)}-precision-recall.png"))
    return written


def _plot_stem(prefix: str, subset: str) -> str:
    """``prefix-subset``, or ``prefix`` where it ends with the subset already (a folder of clips' one split is
    named as its protocol, which gave clips-cross-subject-cross-subject-…); a fraction's ``/`` (subset
    ``2/5``) becomes ``_``, not a folder."""
    stem = prefix if prefix.endswith(f"-{subset}") else f"{prefix}-{subset}"
    return stem.replace("/", "_")
