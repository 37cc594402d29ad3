"""Generators that are not datasets themselves: shape primitives and families, the satellite model, the ToF
camera simulation and mesh sampling."""
