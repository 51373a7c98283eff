"""History mechanisms: the MH accumulators (Eqs 5–7) and the ED Prony filters (Eq 8)."""
