"""VINN on the state vector: the lookup the state policy could be."""
