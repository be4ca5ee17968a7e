"""Net2Net operators and beam search over GG-CNN architectures (thesis §3.3, §4.2)."""

from gg.search.beam import (NodeInfo, SearchConfig, SearchResult, Trainer, beam_search, load_node, load_search,
                            make_trainer, node_key)
from gg.search.net2net import (Op, WidenMap, apply_op, child_arch, deepen, expansion_ops, map_opt_state, widen,
                               widen_map)
from gg.search.report import plot_search, plot_tree, search_table

__all__ = ["NodeInfo", "Op", "SearchConfig", "SearchResult", "Trainer", "WidenMap", "apply_op", "beam_search",
           "child_arch", "deepen", "expansion_ops", "load_node", "load_search", "make_trainer", "map_opt_state",
           "node_key", "plot_search", "plot_tree", "search_table", "widen", "widen_map"]
