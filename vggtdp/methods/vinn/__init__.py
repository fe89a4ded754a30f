"""VINN: the nearest demo frames' action chunks, no training (the memorisation reference)."""
