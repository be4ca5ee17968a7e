"""Search logs as a table and as a score-vs-depth plot (like the thesis's Fig. 5.2)."""

from __future__ import annotations

from pathlib import Path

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
    fig.tight_layout()
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp.png")
    fig.savefig(tmp)
    plt.close(fig)
    tmp.replace(path)
    return path
