"""Pure-numpy numerical tools below every other layer (the Newton corrector)."""
