"""Identification: the seed papers' experiments run over the bus, and their analyses."""
