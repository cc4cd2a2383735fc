from jaxdem.neighbors.pairs import PairFinder, PairList, remap_history, brute_force_pairs

__all__ = ["PairFinder", "PairList", "remap_history", "brute_force_pairs"]
