"""Risk backends: the interface, the oracle, the embedded RGB model, LLaVA, HTTP."""
