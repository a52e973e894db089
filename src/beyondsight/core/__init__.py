"""Vocabulary shared by every part of BeyondSight (NumPy only)."""
