"""Beam search over Net2Net children, with and without lookahead (thesis §4.2, Listings 4.1, 4.2).

A search node is one trained network. Its id is the path of operators from the start model,
e.g. "s/d2/w3" (deepen after layer 2, then widen layer 3 by 2), and "…/r8" for a node
retrained for 8 more epochs. A node is a deterministic function of its parent, its operator
and its key, and every key is `fold_in(key(seed), crc32(id))`, never a call counter, so:

- the same seed gives the same tree;
- the search is resumable: every node is written (params file, then the JSON index, each by
  temporary file + `os.replace`) as soon as it is trained, and a rerun with the same out dir
  replays the algorithm, loading finished nodes instead of training them. A rerun must have the
  same `SearchConfig`, the same `settings` (what the caller's trainer depends on: the data's
  content, lr, batch size, validation split ...) and the same search code (`search_code_digest`);
  any difference is refused, naming what differs, unless the caller allows it by name;
- a node reached again (with lookahead and no retraining, each round's root was a node of the
  previous round, and its children keep their ids) is trained once.

What is batched: the training functions of gg.nets.train are compiled once per architecture
(children of one node all differ in shape, but architectures recur across the beam and across
lookahead rounds, e.g. widen-then-deepen and deepen-then-widen), and a `score_batch_fn`
heuristic (simulated grasp trials) receives all new nodes of one beam level in one call. The
children are trained one after another: different shapes cannot share one vmapped program.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import zlib
from pathlib import Path
from typing import Any, Callable, Literal, NamedTuple, Sequence

import jax
import numpy as np

from gg.io import write_bytes_atomic
from gg.nets.arch import Arch, check_params, count_params
from gg.nets.checkpoint import load_checkpoint, save_checkpoint
from gg.search.net2net import Op, apply_op, child_arch, expansion_ops, map_opt_state
from gg.types import GGError, Params, PRNGKey

INDEX = "index.json"
START = "s"
# The code that decides a search's nodes (operators, the beam, training); `search_code_digest` hashes it.
SEARCH_CODE = ("search/beam.py", "search/net2net.py", "nets/train.py")
TrainFn = Callable[[Arch, Params, Any, int, PRNGKey], tuple[Params, Any, Any]]
EvalFn = Callable[[Arch, Params], dict]


class Trainer(NamedTuple):
    """How candidates are trained and measured.

    train_fn(arch, params, opt_state, epochs, key) -> (params, opt_state, history): train for
        `epochs` epochs; `opt_state` None means a fresh optimizer state.
    eval_fn(arch, params) -> metrics dict (e.g. {"val/iou", "val/loss"}), or None.
    optimizer: the optax transformation behind `train_fn`, when optimizer states are to be
        stored with the nodes (to restore them on resume, and for `opt_state="map"`).
    """

    train_fn: TrainFn
    eval_fn: EvalFn | None = None
    optimizer: Any = None


@dataclasses.dataclass(frozen=True)
class SearchConfig:
    """Settings of one search (stored in the out dir; a resume must use the same).

    k: beam size. depth: operators from the start model (d of the thesis).
    epochs: training epochs after each operator (e). retrain: epochs for each node on the
        chosen path after it is chosen (r; 0 = none).
    lookahead: Listing 4.2 (True) or a single beam pass (Listing 4.1).
    expand_transpose: also expand transposed-conv layers (the thesis's narrow run).
    heuristic: "iou" (validation IoU), "loss" (minus validation loss), "sim" (simulated grasp
        success: `score_batch_fn` from `gg.search.sim_heuristic.make_sim_score_batch_fn`), or
        "custom" (`score_fn` / `score_batch_fn`); higher is better.
    factor: widening factor. noise: symmetry-breaking noise of `widen` (0 = the thesis).
    opt_state: "fresh" (each child and each retraining starts a new optimizer state, as the
        thesis's recompiled Keras models did) or "map" (children inherit the parent's state
        through `map_opt_state`; retraining continues a node's state; needs `Trainer.optimizer`).
    seed: root of every key.
    """

    k: int = 3
    depth: int = 5
    epochs: int = 2
    retrain: int = 0
    lookahead: bool = True
    expand_transpose: bool = False
    heuristic: Literal["iou", "loss", "sim", "custom"] = "iou"
    factor: float = 2
    noise: float = 0.0
    opt_state: Literal["fresh", "map"] = "fresh"
    seed: int = 0


class NodeInfo(NamedTuple):
    """One node of the search tree (params live in `file`, a gg checkpoint).

    id: path of operator codes from the start ("s/d2/w3", "…/r8" for a retraining).
    parent: parent id (None for the start). op: the operator (None for start and retraining).
    kind: "start" | "child" | "retrain". arch: the architecture. depth: operators from the start.
    epochs: epochs trained for this node. n_params: parameter count.
    score: heuristic value (higher is better; None until scored). metrics: eval_fn output.
    history: train_fn's history (JSON-able). file: checkpoint file name inside the out dir.
    """

    id: str
    parent: str | None
    op: Op | None
    kind: str
    arch: Arch
    depth: int
    epochs: int
    n_params: int
    score: float | None
    metrics: dict
    history: Any
    file: str

    def to_json(self) -> dict:
        d = self._asdict()
        d["op"] = None if self.op is None else self.op.code
        d["arch"] = self.arch.to_dict()
        return d

    @staticmethod
    def from_json(d: dict) -> "NodeInfo":
        d = dict(d)
        d["op"] = None if d["op"] is None else Op.from_code(d["op"])
        d["arch"] = Arch.from_dict(d["arch"])
        return NodeInfo(**d)


class SearchResult(NamedTuple):
    """A finished (or loaded) search.

    path: node ids of the chosen models, start first; path[i] is the model chosen at depth i
        (its retrained version when `retrain` > 0).
    levels: for each lookahead round (one round without lookahead), the beam kept at each
        level, best first.
    nodes: every node by id, in creation order.
    config: the settings. out_dir: where the nodes are stored.
    """

    path: tuple[str, ...]
    levels: tuple[tuple[tuple[str, ...], ...], ...]
    nodes: dict[str, NodeInfo]
    config: SearchConfig
    out_dir: Path

    @property
    def best(self) -> NodeInfo:
        return self.nodes[self.path[-1]]


def search_code_digest() -> str:
    """The first 16 hex digits of the sha256 of `SEARCH_CODE` (gg/ paths), docstrings and comments left
    out (`gg.provenance.code_fingerprint`): a resume under other code is refused."""
    from gg.provenance import code_fingerprint  # pylint: disable=import-outside-toplevel

    root = Path(__file__).resolve().parents[1]
    h = hashlib.sha256()
    for name in SEARCH_CODE:
        h.update(code_fingerprint((root / name).read_text()).encode())
    return h.hexdigest()[:16]


def changed_settings(old: dict, new: dict, *, prefix: str = "") -> list[str]:
    """Names (`prefix` + key) of the entries that differ between two settings dicts, a missing entry included."""
    return sorted(prefix + k for k in set(old) | set(new) if k not in old or k not in new or old[k] != new[k])


def node_key(seed: int, node_id: str) -> PRNGKey:
    """The key of a node: a function of the seed and the node's id only."""
    return jax.random.fold_in(jax.random.key(seed), zlib.crc32(node_id.encode()) & 0x7FFFFFFF)


def _jsonable(x: Any) -> Any:
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, (bool, str)) or x is None:
        return x
    if isinstance(x, (int, np.integer)):
        return int(x)
    arr = np.asarray(x)
    if arr.size == 1:
        return float(arr)
    return arr.tolist()


def _fingerprint(params: Params) -> list[float]:
    leaves = [np.asarray(x, np.float64) for x in jax.tree.leaves(params)]
    return [float(sum(x.sum() for x in leaves)), float(sum(np.abs(x).sum() for x in leaves))]


def _sort_key(score: float | None) -> float:
    return -math.inf if score is None or not math.isfinite(score) else score


class _Search:
    """The host loop's state: the out dir, the trainer and the loaded nodes."""

    def __init__(self, out_dir: Path, config: SearchConfig, trainer: Trainer, score_fn, score_batch_fn,
                 callback, settings: dict, allow_changed: frozenset):
        self.out = out_dir
        self.cfg = config
        self.settings = settings
        self.allow_changed = allow_changed
        self.trainer = trainer
        self.score_fn = score_fn
        self.score_batch_fn = score_batch_fn
        self.callback = callback
        self.nodes: dict[str, NodeInfo] = {}
        self.meta: dict = {}
        self._cache: dict[str, tuple] = {}

    # -- storage
    def load_index(self) -> bool:
        path = self.out / INDEX
        if not path.is_file():
            return False
        try:
            idx = json.loads(path.read_text())
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
            raise GGError(f"{path} is not a readable search index ({e}); use a new --out") from None
        if not isinstance(idx, dict):
            raise GGError(f"{path} is not a search index (a JSON object); use a new --out")
        diff = changed_settings(idx.get("config") or {}, dataclasses.asdict(self.cfg))
        diff += changed_settings(idx.get("settings") or {}, self.settings)
        refused = [d for d in diff if d not in self.allow_changed]
        if refused:
            old = {**(idx.get("config") or {}), **(idx.get("settings") or {})}
            raise GGError(f"{self.out} holds a search with other settings: "
                          + ", ".join(f"{d} ({old.get(d, 'not stored')!r} there)" for d in refused)
                          + "; use a new --out, the same settings, or allow the change by name (--allow-changed "
                          + ",".join(refused) + ")")
        self.meta = idx.get("meta", {})
        if diff:  # allowed by name: the index takes the new values and remembers the change
            self.meta["changed_on_resume"] = self.meta.get("changed_on_resume", []) + [diff]
        self.nodes = {n["id"]: NodeInfo.from_json(n) for n in idx["nodes"]}
        return True

    def write_index(self, extra: dict | None = None) -> None:
        self.meta.update(extra or {})
        idx = {"format": "gg-search", "version": 1, "config": dataclasses.asdict(self.cfg),
               "settings": self.settings, "meta": self.meta, "nodes": [n.to_json() for n in self.nodes.values()]}
        write_bytes_atomic(self.out / INDEX, json.dumps(_jsonable(idx), indent=1).encode())

    def put(self, info: NodeInfo, params: Params | None = None, opt_state: Any = None) -> None:
        if params is not None:
            keep = opt_state if self.trainer.optimizer is not None else None
            save_checkpoint(self.out / info.file, arch=info.arch, params=params, opt_state=keep,
                            meta={"search_node": info.id})
            self._remember(info.id, (params, opt_state))
        self.nodes[info.id] = info
        self.write_index()
        if self.callback is not None and info.score is not None:
            self.callback(info)

    def load(self, node_id: str) -> tuple[Params, Any]:
        if node_id not in self._cache:
            ck = load_checkpoint(self.out / self.nodes[node_id].file, optimizer=self.trainer.optimizer)
            opt_state = ck.opt_state if self.trainer.optimizer is not None else None
            self._remember(node_id, (ck.params, opt_state))
        return self._cache[node_id]

    def _remember(self, node_id: str, value: tuple) -> None:
        self._cache[node_id] = value
        while len(self._cache) > 16:  # enough for a beam's parents; bounded memory for big nets
            self._cache.pop(next(iter(self._cache)))

    # -- nodes
    def score_of(self, arch: Arch, params: Params, metrics: dict) -> float | None:
        h = self.cfg.heuristic
        if h in ("custom", "sim"):
            return None if self.score_fn is None else float(self.score_fn(arch, params))
        name = {"iou": "val/iou", "loss": "val/loss"}[h]
        if name not in metrics:
            raise GGError(f"heuristic {h!r} needs {name!r} from eval_fn, got metrics {sorted(metrics)}")
        return float(metrics[name]) if h == "iou" else -float(metrics[name])

    def start(self, arch: Arch, params: Params) -> None:
        check_params(arch, params)
        fp = _fingerprint(params)
        if START in self.nodes:
            if not np.allclose(self.meta.get("start_fingerprint", fp), fp, rtol=1e-6):
                raise GGError(f"{self.out} holds a search from other start weights; use a new out dir")
            return
        self.meta["start_fingerprint"] = fp
        metrics = _jsonable(self.trainer.eval_fn(arch, params)) if self.trainer.eval_fn else {}
        info = NodeInfo(START, None, None, "start", arch, 0, 0, count_params(params),
                        self.score_of(arch, params, metrics), metrics, [], "s.msgpack")
        self.put(info, params, None)
        self._score_pending([START])

    def _file(self, node_id: str) -> str:
        return node_id.replace("/", "__") + ".msgpack"

    def _train(self, node_id: str, parent: str, op: Op | None, epochs: int) -> None:
        pinfo = self.nodes[parent]
        params, opt_state = self.load(parent)
        key_op, key_train = jax.random.split(node_key(self.cfg.seed, node_id))
        if op is None:  # retraining a chosen node
            arch = pinfo.arch
            opt_state = opt_state if self.cfg.opt_state == "map" else None
            kind, depth = "retrain", pinfo.depth
        else:
            arch, params = apply_op(pinfo.arch, params, op, key_op, noise=self.cfg.noise)
            if self.cfg.opt_state == "map" and opt_state is not None:
                opt_state = map_opt_state(pinfo.arch, opt_state, op, key_op)
            else:
                opt_state = None
            kind, depth = "child", pinfo.depth + 1
        params, opt_state, history = self.trainer.train_fn(arch, params, opt_state, epochs, key_train)
        metrics = _jsonable(self.trainer.eval_fn(arch, params)) if self.trainer.eval_fn else {}
        info = NodeInfo(node_id, parent, op, kind, arch, depth, epochs, count_params(params),
                        self.score_of(arch, params, metrics), metrics, _jsonable(history), self._file(node_id))
        self.put(info, params, opt_state)

    def _score_pending(self, ids: Sequence[str]) -> None:
        pending = [i for i in ids if self.nodes[i].score is None]
        if not pending:
            return
        if self.score_batch_fn is None:
            raise GGError(f"heuristic {self.cfg.heuristic!r} needs score_fn or score_batch_fn")
        models = [(self.nodes[i].arch, self.load(i)[0]) for i in pending]
        scores = list(self.score_batch_fn(models))
        if len(scores) != len(pending):
            raise GGError(f"score_batch_fn returned {len(scores)} scores for {len(pending)} models")
        for i, s in zip(pending, scores):
            self.put(self.nodes[i]._replace(score=float(s)))

    def ensure(self, specs: Sequence[tuple[str, str, Op | None, int]]) -> list[str]:
        """Train (or find already trained) nodes (id, parent, op, epochs), then score them in one batch."""
        for node_id, parent, op, epochs in specs:
            if node_id not in self.nodes:
                self._train(node_id, parent, op, epochs)
        ids = [s[0] for s in specs]
        self._score_pending(ids)
        return ids

    def children(self, parents: Sequence[str]) -> list[str]:
        specs = []
        for p in parents:
            arch = self.nodes[p].arch
            for op in expansion_ops(arch, transpose=self.cfg.expand_transpose, factor=self.cfg.factor):
                child_arch(arch, op)  # validates before any training
                specs.append((f"{p}/{op.code}", p, op, self.cfg.epochs))
        if not specs:
            raise GGError(f"no expandable layers in {self.nodes[parents[0]].arch}")
        return self.ensure(specs)

    def retrained(self, node_id: str) -> str:
        if self.cfg.retrain <= 0 or node_id == START:
            return node_id
        return self.ensure([(f"{node_id}/r{self.cfg.retrain}", node_id, None, self.cfg.retrain)])[0]

    def rank(self, ids: Sequence[str]) -> list[str]:
        order = {i: n for n, i in enumerate(ids)}  # ties keep expansion order: deterministic
        return sorted(ids, key=lambda i: (-_sort_key(self.nodes[i].score), order[i]))

    def beam(self, root: str, horizon: int) -> tuple[tuple[str, ...], ...]:
        """Listing 4.1 from `root` for `horizon` levels: the kept beam per level, best first."""
        queue, levels = [root], []
        for _ in range(horizon):
            queue = self.rank(self.children(queue))[: self.cfg.k]
            levels.append(tuple(queue))
        return tuple(levels)

    def child_towards(self, root: str, leaf: str) -> str:
        """The child of `root` on the path to `leaf` (the fixed trace-back, docs/original_code.md §5.3)."""
        node = leaf
        while self.nodes[node].parent != root:
            node = self.nodes[node].parent
            if node is None:
                raise GGError(f"{leaf} does not descend from {root}")
        return node


def beam_search(start_arch: Arch, start_params: Params, trainer: Trainer, out_dir: str | Path, *,
                config: SearchConfig = SearchConfig(), score_fn: Callable[[Arch, Params], float] | None = None,
                score_batch_fn: Callable[[list[tuple[Arch, Params]]], Sequence[float]] | None = None,
                callback: Callable[[NodeInfo], None] | None = None, settings: dict | None = None,
                allow_changed: Sequence[str] = ()) -> SearchResult:
    """Grow `start_arch` by Net2Net operators, guided by a beam search (thesis §4.2).

    Without lookahead (Listing 4.1): one beam pass of `depth` levels; each level expands every
    kept node into a widen and a deepen child per expandable layer, trains each for `epochs`
    epochs, and keeps the best k. The chosen path leads to the best node of the last level.

    With lookahead (Listing 4.2): for round r = 1..depth, a beam pass of depth - r + 1 levels
    from the current model; the best node of its last level is traced back to the current
    model's child on its path (the child itself when the pass has one level -- the thesis code
    returned the k-th best child there), which, retrained for `retrain` epochs, becomes the next
    current model.

    Args:
      start_arch, start_params: the start model (e.g. the published GG-CNN weights).
      trainer: `Trainer` (see `make_trainer` for the gg.nets.train one).
      out_dir: folder for the search state; rerunning with the same folder resumes.
      config: `SearchConfig`.
      score_fn: heuristic "custom" / "sim": (arch, params) -> score, higher is better.
      score_batch_fn: heuristic "custom" / "sim": list of (arch, params) -> scores, called once
        per beam level with every new node of the level (for "sim", one batched MJX run of grasp
        trials: `gg.search.sim_heuristic.make_sim_score_batch_fn`).
      callback: called with each node once it is scored (progress output).
      settings: JSON-able facts outside `config` that change the result (the trainer's data
        content digest, lr, batch size, validation split ...). Stored in the index with the
        search code's digest (key "code", `search_code_digest`).
      allow_changed: names of config fields or settings keys that a resume may change (an
        explicit override; the index then takes the new values and records the change).

    Returns:
      SearchResult (path of chosen node ids, per-round beams, every node).

    Raises:
      GGError: bad settings, or an out dir holding a search whose config, settings or code differ
        in a name not in `allow_changed` (the message names each).
    """
    cfg = config
    if cfg.k < 1 or cfg.depth < 1 or cfg.epochs < 0 or cfg.retrain < 0:
        raise GGError(f"need k >= 1, depth >= 1, epochs >= 0, retrain >= 0; got {cfg}")
    if cfg.heuristic not in ("iou", "loss", "sim", "custom"):
        raise GGError(f"unknown heuristic {cfg.heuristic!r} (iou, loss, sim, custom)")
    if cfg.heuristic in ("custom", "sim") and score_fn is None and score_batch_fn is None:
        raise GGError(f"heuristic {cfg.heuristic!r} needs score_fn or score_batch_fn")
    if cfg.opt_state not in ("fresh", "map"):
        raise GGError(f"opt_state must be 'fresh' or 'map', got {cfg.opt_state!r}")
    if cfg.opt_state == "map" and trainer.optimizer is None:
        raise GGError("opt_state='map' needs Trainer.optimizer (to store and restore optimizer states)")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    run_settings = json.loads(json.dumps(_jsonable({**(settings or {}), "code": search_code_digest()})))
    s = _Search(out, cfg, trainer, score_fn, score_batch_fn, callback, run_settings, frozenset(allow_changed))
    s.load_index()
    s.start(start_arch, start_params)

    path, rounds = [START], []
    if cfg.lookahead:
        current = START
        for r in range(1, cfg.depth + 1):
            levels = s.beam(current, cfg.depth - r + 1)
            rounds.append(levels)
            current = s.retrained(s.child_towards(current, levels[-1][0]))
            path.append(current)
    else:
        levels = s.beam(START, cfg.depth)
        rounds.append(levels)
        chain, node = [], levels[-1][0]
        while node != START:
            chain.append(node)
            node = s.nodes[node].parent
        path += [s.retrained(n) for n in reversed(chain)]
    s.write_index({"path": path, "levels": [[list(lv) for lv in rd] for rd in rounds], "done": True})
    return SearchResult(tuple(path), tuple(rounds), dict(s.nodes), cfg, out)


def load_search(out_dir: str | Path) -> SearchResult:
    """Read a search's tree from its out dir (finished or not; `path` is empty if unfinished)."""
    path = Path(out_dir) / INDEX
    if not path.is_file():
        raise GGError(f"no search index at {path}")
    idx = json.loads(path.read_text())
    cfg = SearchConfig(**idx["config"])
    nodes = {n["id"]: NodeInfo.from_json(n) for n in idx["nodes"]}
    meta = idx.get("meta", {})
    levels = tuple(tuple(tuple(lv) for lv in rd) for rd in meta.get("levels", []))
    return SearchResult(tuple(meta.get("path", ())), levels, nodes, cfg, Path(out_dir))


def load_node(result: SearchResult, node_id: str, *, optimizer: Any = None):
    """The checkpoint (arch, params, opt_state, ...) of one node."""
    if node_id not in result.nodes:
        raise GGError(f"no node {node_id!r} in the search at {result.out_dir}")
    return load_checkpoint(result.out_dir / result.nodes[node_id].file, optimizer=optimizer)


def make_trainer(train_data: Any, val_data: Any, *, batch_size: int = 4, lr: float = 1e-3,
                 n_grasps: int = 1, augment: bool = False, keep_opt_state: bool = False) -> Trainer:
    """A `Trainer` over gg.nets.train: `fit` for training, `evaluate` (val IoU and loss) for metrics.

    Args:
      train_data, val_data: `gg.nets.train.Data` (or a `gg.data.h5.Dataset`): depth (N, H, W)
        metres, rects (N, R, 4, 2) px, rect_valid (N, R). Put on the device once here.
      batch_size, lr, augment: as `gg.nets.train.fit`.
      n_grasps: top-n grasps for the validation IoU.
      keep_opt_state: store optimizer states with the nodes (needed for `opt_state="map"`).

    Raises:
      GGError: bad settings (`gg.nets.train.check_settings`) or data.
    """
    from gg.nets import train as T

    T.check_settings(batch_size=batch_size, lr=lr, n_grasps=n_grasps)  # fail now, not at the first child
    train_d, val_d = T.as_data(train_data), T.as_data(val_data)

    def train_fn(arch, params, opt_state, epochs, key):
        if epochs == 0:
            return params, opt_state, []
        return T.fit(arch, params, train_d, epochs=epochs, key=key, batch_size=batch_size, opt_state=opt_state,
                     lr=lr, augment=augment)

    def eval_fn(arch, params):
        return T.evaluate(arch, params, val_d, n_grasps=n_grasps)

    return Trainer(train_fn, eval_fn, T.make_optimizer(lr) if keep_opt_state else None)
