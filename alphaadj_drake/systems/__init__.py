"""LeafSystems of the AlphaAdj stack, one per file; the math is in pure functions beside each."""
