"""Search logs as a table and as a score-vs-depth plot (like the thesis's Fig. 5.2)."""

from __future__ import annotations

from pathlib import Path

from gg.io import commit_tmp, unique_tmp
from gg.search.beam import SearchResult


def _fmt(x) -> str:
    return "" if x is None else f"{x:.4f}" if isinstance(x, float) else str(x)


def search_table(result: SearchResult, *, chosen_only: bool = False) -> str:
    """A Markdown table of the nodes (creation order), chosen path marked with ★.

    Columns: node id, depth, operator, epochs, parameters, score, val/iou, val/loss, architecture.
    """
    on_path = set(result.path)
    rows = ["| | node | depth | op | epochs | params | score | val/iou | val/loss | architecture |",
            "|---|---|---|---|---|---|---|---|---|---|"]
    for n in result.nodes.values():
        if chosen_only and n.id not in on_path:
            continue
        op = n.op.code if n.op is not None else n.kind
        rows.append(f"| {'★' if n.id in on_path else ''} | `{n.id}` | {n.depth} | {op} | {n.epochs} | {n.n_params:,} "
                    f"| {_fmt(n.score)} | {_fmt(n.metrics.get('val/iou'))} | {_fmt(n.metrics.get('val/loss'))} "
                    f"| {n.arch} |")
    return "\n".join(rows) + "\n"


def plot_search(result: SearchResult, path: str | Path, *, title: str | None = None) -> Path:
    """Score against depth: every node (grey dots) and the chosen path (line), as a PNG.

    Args:
      result: a finished search.
      path: output file (.png).
      title: plot title; default names the settings.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    cfg = result.config
    fig, ax = plt.subplots(figsize=(6, 4), dpi=120)
    pts = [(n.depth, n.score) for n in result.nodes.values() if n.score is not None and n.kind != "retrain"]
    if pts:
        ax.scatter(*zip(*pts), s=12, c="0.6", label=f"candidates (e={cfg.epochs})", zorder=2)
    chosen = [result.nodes[i] for i in result.path if result.nodes[i].score is not None]
    if chosen:
        ax.plot([n.depth for n in chosen], [n.score for n in chosen], "o-", c="C3", zorder=3,
                label="chosen path" + (f" (+{cfg.retrain} retrain)" if cfg.retrain else ""))
        for n in chosen[1:]:
            op = result.nodes[n.parent].op if n.kind == "retrain" else n.op
            if op is not None:
                ax.annotate(op.code, (n.depth, n.score), textcoords="offset points", xytext=(4, 4), fontsize=8)
    ax.set_xlabel("depth (operators from the start model)")
    ax.set_ylabel({"iou": "validation IoU accuracy", "loss": "− validation loss"}.get(cfg.heuristic, "score"))
    ax.set_xticks(range(cfg.depth + 1))
    ax.set_title(title or f"beam search{' with lookahead' if cfg.lookahead else ''}: k={cfg.k}, depth={cfg.depth}")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    return _save(fig, path)


def plot_tree(result: SearchResult, path: str | Path, *, title: str | None = None) -> Path:
    """The search tree as a PNG: every node at (depth, score), an edge from each node to its parent,
    the chosen path in red and each node's operator code beside it; retrained nodes are squares.

    Args:
      result: a search (finished or not; unscored nodes are left out).
      path: output file (.png).
      title: plot title; default names the settings.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    cfg = result.config
    nodes = {i: n for i, n in result.nodes.items() if n.score is not None}
    on_path = set(result.path)
    # a retrained node sits a third of a step right of the node it retrains, so both stay visible
    x = {i: n.depth + (0.33 if n.kind == "retrain" else 0.0) for i, n in nodes.items()}
    fig, ax = plt.subplots(figsize=(7, 4.5), dpi=120)
    for i, n in nodes.items():
        if n.parent in nodes:
            chosen = i in on_path and n.parent in on_path
            ax.plot([x[n.parent], x[i]], [nodes[n.parent].score, n.score], "-", c="C3" if chosen else "0.75",
                    lw=1.6 if chosen else 0.7, zorder=3 if chosen else 1)
    for i, n in nodes.items():
        ax.scatter([x[i]], [n.score], s=22, marker="s" if n.kind == "retrain" else "o",
                   c="C3" if i in on_path else "C0", zorder=4)
        label = n.op.code if n.op is not None else ("r" if n.kind == "retrain" else "start")
        ax.annotate(label, (x[i], n.score), textcoords="offset points", xytext=(3, 2), fontsize=6)
    ax.set_xlabel("depth (operators from the start model; squares: retrained)")
    ax.set_ylabel({"iou": "validation IoU accuracy", "loss": "− validation loss",
                   "sim": "validation simulated success"}.get(cfg.heuristic, "score"))
    ax.set_xticks(range(cfg.depth + 1))
    ax.set_title(title or f"search tree: k={cfg.k}, depth={cfg.depth}", fontsize=9)
    ax.grid(alpha=0.3)
    return _save(fig, path)


def _save(fig, path) -> Path:
    """Write the figure atomically (a temporary file, then a rename) and close it."""
    import matplotlib.pyplot as plt  # pylint: disable=import-outside-toplevel

    fig.tight_layout()
    path = Path(path)
    tmp = unique_tmp(path)
    fig.savefig(tmp)
    plt.close(fig)
    commit_tmp(tmp, path)
    return path
